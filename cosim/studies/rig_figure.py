"""The rig experiment's figure, drawn from its JSON form, optionally in a child process.

`draw` makes the paper's figure (d and P_rege/ω² against u, every run) from
`RigExperiment.to_dict`. Importing matplotlib costs about as much as a dozen periodic
steady states, so `FigureWriter` starts a child process that imports it while the
experiment computes, and draws there once the numbers are known. This module imports
nothing heavy at the top: the child pays only for Python, numpy and matplotlib.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path
from typing import Any

__all__ = ["draw", "FigureWriter"]

#: Figure size [in] and resolution [dpi] of ``rig.png``.
FIGSIZE = (6.4, 6.4)
DPI = 120


def draw(data: dict[str, Any], path: str | Path | None = None):
    """The paper's figure from ``data`` (`RigExperiment.to_dict`); saved if ``path``.

    Switched runs are markers (filled: the paper's formula ``p_rege_norm``; open: the
    true ``p_load_over_speed2``), averaged runs lines; points whose shooting did not
    converge are crossed out in red. Without ``path`` the figure is a pyplot one (shown
    in notebooks); with it, a bare Agg figure: no pyplot, the user's backend untouched.
    """
    if path is None:
        import matplotlib.pyplot as plt

        fig = plt.figure(figsize=FIGSIZE)
    else:
        from matplotlib.figure import Figure

        fig = Figure(figsize=FIGSIZE)
    a1, a2 = fig.subplots(2, 1, sharex=True)
    markers = iter("os^vD<>")
    for r in data["runs"]:
        pts = r["points"]
        u = [p["u"] for p in pts]
        d = [p["damping"] for p in pts]
        pn = [p["p_rege_norm"] for p in pts]
        pt = [p["p_load_over_speed2"] for p in pts]
        lab = f"{r['fidelity']} {r['f_pwm']:g} Hz"
        if r["fidelity"] in ("averaged", "cycle"):
            # Fast models as lines (cycle dashed, over the switched markers it matches).
            style = "-" if r["fidelity"] == "averaged" else "--"
            (ln,) = a1.plot(u, d, style, lw=1.2, label=lab)
            a2.plot(u, pn, style, lw=1.2, color=ln.get_color(), label=lab)
            a2.plot(u, pt, ":", lw=1.0, color=ln.get_color(), label=f"{lab}, true mean")
        else:
            mk = next(markers, "o")
            (ln,) = a1.plot(u, d, mk, ls="none", label=lab)
            a2.plot(u, pn, mk, ls="none", color=ln.get_color(), label=lab)
            a2.plot(
                u, pt, mk, ls="none", mfc="none", color=ln.get_color(), label=f"{lab}, true mean"
            )
        bad = [k for k, p in enumerate(pts) if not p["converged"]]
        if bad:
            kw = {"color": "red", "ls": "none", "ms": 9, "mew": 1.5}
            a1.plot([u[k] for k in bad], [d[k] for k in bad], "x", **kw, label="not converged")
            a2.plot([u[k] for k in bad], [pn[k] for k in bad], "x", **kw)
            a2.plot([u[k] for k in bad], [pt[k] for k in bad], "x", **kw)
    a1.set_ylabel("d [N·m·s/rad]")
    a2.set_ylabel("P_rege / ω² [W·s²/rad²]")
    a2.set_xlabel("u [1]")
    a1.set_title(f"{data['system']}: the paper's formulas on cycle-average currents")
    a1.legend(fontsize=7)
    a2.legend(fontsize=7)
    fig.tight_layout()
    if path is not None:
        fig.savefig(path, dpi=DPI)
    return fig


class FigureWriter:
    """A child process that imports matplotlib now and draws `draw`'s figure later.

    Use as a context manager around the computation; `write` sends the data and waits
    for the file. If the child cannot start or fails, the figure is drawn in this
    process instead, so it is always written. Leaving without `write` (an error in the
    computation) ends the child with nothing written.
    """

    def __init__(self) -> None:
        try:
            self._proc: subprocess.Popen | None = subprocess.Popen(
                [sys.executable, "-m", __name__],
                stdin=subprocess.PIPE,
                stdout=subprocess.DEVNULL,
                stderr=subprocess.PIPE,
            )
        except OSError:
            self._proc = None

    def write(self, data: dict[str, Any], path: str | Path) -> None:
        """Draw ``data`` (`RigExperiment.to_dict`) into ``path`` and wait for it."""
        proc, self._proc = self._proc, None
        if proc is not None:
            message = json.dumps({"path": str(Path(path).resolve()), "data": data})
            try:
                proc.communicate(message.encode())
            except OSError:  # the child died before reading: draw here
                proc.wait()
            if proc.returncode == 0 and Path(path).exists():
                return
        draw(data, path)

    def close(self) -> None:
        """End the child without drawing (no-op after `write`)."""
        proc, self._proc = self._proc, None
        if proc is not None:
            proc.communicate(b"")

    def __enter__(self) -> FigureWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _main() -> int:
    """The child: import matplotlib, then draw what stdin brings (nothing: exit)."""
    import matplotlib.backends.backend_agg  # noqa: F401 - the import is the point
    import matplotlib.figure  # noqa: F401

    message = sys.stdin.buffer.read()
    if not message:
        return 0
    job = json.loads(message)
    draw(job["data"], job["path"])
    return 0


if __name__ == "__main__":
    raise SystemExit(_main())
