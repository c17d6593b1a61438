"""The cache of finished optimal cases of a `reproduce` run: an interrupted run resumes.

One file per case (plan, metrics, replay rows), written atomically, named by a digest of
everything the case depends on.
"""

from __future__ import annotations

import hashlib
import json
import os
from dataclasses import dataclass
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np

from cosim.optimal.cases import OptimalCase

__all__ = ["CACHE_DIR", "CACHE_VERSION", "StoredCase", "CaseCache"]


#: Folder of finished cases inside the report folder: a rerun with the same settings
#: loads them instead of optimising again.
CACHE_DIR = ".cache"


#: Bumped whenever what a cache entry holds changes; older entries are then recomputed.
CACHE_VERSION = 1


@dataclass
class StoredCase:
    """What the report needs of a finished case, as read back from the cache.

    Has the attributes `cosim.optimal.report.case_figure`, `write_trajectories` and
    `replay_figure` read (``scheme``, ``label``, ``q_index``, ``dense``, ``metrics``,
    ``d_bar``, ``task.target``) and the case's `OptimalCase.to_dict`.
    """

    scheme: str
    label: str
    q_index: int
    dense: dict[str, np.ndarray]
    metrics: dict[str, Any]
    d_bar: dict[str, float]
    task: SimpleNamespace
    summary: dict[str, Any]

    def to_dict(self) -> dict[str, Any]:
        """The stored `OptimalCase.to_dict`."""
        return self.summary


class CaseCache:
    """Finished cases (plan, metrics, replay rows) stored one file each, written atomically.

    The key of an entry holds everything its result depends on: the system label, the
    case, the optimiser options and the replay settings. A killed run loses at most the
    case it was computing.
    """

    def __init__(self, folder: Path, settings: dict[str, Any], enabled: bool = True) -> None:
        self.folder = folder
        self.settings = settings
        self.enabled = enabled

    def _path(self, key: str) -> Path:
        text = json.dumps([CACHE_VERSION, key, self.settings], sort_keys=True, default=str)
        digest = hashlib.sha256(text.encode()).hexdigest()[:16]
        safe = "".join(ch if ch.isalnum() or ch in "-_" else "_" for ch in key)
        return self.folder / f"{safe}-{digest}.npz"

    def load(self, key: str) -> tuple[StoredCase, list[dict[str, Any]]] | None:
        """The stored case and its replay rows, or None if absent or unreadable."""
        path = self._path(key)
        if not self.enabled or not path.exists():
            return None
        try:
            with np.load(path, allow_pickle=False) as z:
                meta = json.loads(str(z["meta"]))
                dense = {k[len("dense_") :]: z[k] for k in z.files if k.startswith("dense_")}
        except (OSError, ValueError, KeyError):
            return None  # a damaged entry is recomputed
        case = StoredCase(
            scheme=meta["scheme"],
            label=meta["label"],
            q_index=meta["q_index"],
            dense=dense,
            metrics=meta["metrics"],
            d_bar=meta["d_bar"],
            task=SimpleNamespace(target=meta["target"]),
            summary=meta["summary"],
        )
        return case, meta["replay"]

    def store(self, key: str, case: OptimalCase, replay: list[dict[str, Any]]) -> None:
        """Write one finished case (atomically: a temporary file, then a rename)."""
        if not self.enabled:
            return
        self.folder.mkdir(parents=True, exist_ok=True)
        meta = {
            "scheme": case.scheme,
            "label": case.label,
            "q_index": int(case.q_index),
            "metrics": _plain(case.metrics),
            "d_bar": _plain(case.d_bar),
            "target": float(case.task.target),
            "summary": _plain(case.to_dict()),
            "replay": _plain(replay),
        }
        path = self._path(key)
        tmp = path.with_suffix(".tmp.npz")
        np.savez(
            tmp,
            meta=np.array(json.dumps(meta)),
            **{f"dense_{k}": np.asarray(v) for k, v in case.dense.items()},
        )
        os.replace(tmp, path)


def _plain(x: Any) -> Any:
    """JSON-ready copy (NumPy scalars as Python numbers)."""
    if isinstance(x, dict):
        return {str(k): _plain(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [_plain(v) for v in x]
    if isinstance(x, np.generic):
        return x.item()
    return x
