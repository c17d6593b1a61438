"""Ctrl-C (SIGINT) in every long command: one line, status 130, no half-written output.

Each command is started as a user would and sent SIGINT while it computes. It must end
with exactly one ``interrupted: ...`` line on stderr (no traceback), status 130, and
leave no partial file; an output folder it created and that holds nothing to resume
from is removed.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

import pytest

#: Seconds from the start to SIGINT: past the imports (about 3 s on a loaded machine),
#: well before any of these commands finishes (each computes for tens of seconds).
STARTUP = 7.0

COMMANDS = {
    "simulate": [
        "simulate",
        "test_rig",
        "--fidelity",
        "switched",
        "--f-pwm",
        "20000",
        "--t-end",
        "60",
        "--max-rows",
        "1000",
        "--out",
        "{out}",
    ],
    "compare": ["compare", "test_rig", "--f-pwm", "490.2", "--t-end", "2000", "--out", "{out}"],
    "sweep": [
        "sweep",
        "test_rig",
        "--f-pwm",
        "100:100000:log:13",
        "--u",
        "0:1:0.02",
        "--workers",
        "1",
        "--no-progress",
        "--no-figures",
        "--out",
        "{out}",
    ],
}
SLOW_COMMANDS = {
    # Each computes for tens of seconds even on an idle machine with warm caches.
    "optimize": ["optimize", "maccepa_vd", "--scheme", "hybrid", "--replay"],
    "reproduce": ["reproduce", "--no-progress", "--out", "{out}"],
    "gate-logics": ["gate-logics", "--out", "{out}"],
    # The cycle tables at 100 kHz, built from nothing (a fresh cache), then the build.
    "export-fmu": [
        "export-fmu",
        "test_rig",
        "--fidelity",
        "cycle",
        "--param",
        "pwm.frequency=100000",
        "-o",
        "{out}/r.fmu",
    ],
}


def _interrupt(argv: list[str], cache) -> subprocess.CompletedProcess:
    # A fresh cache: nothing compiled before (an FMU build then takes tens of seconds).
    env = {**os.environ, "PYTHONUNBUFFERED": "1", "XDG_CACHE_HOME": str(cache)}
    p = subprocess.Popen(
        [sys.executable, "-m", "cosim.cli", *argv],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
    )
    time.sleep(STARTUP)
    assert p.poll() is None, f"{argv[0]} ended before SIGINT: the test must choose a longer run"
    p.send_signal(signal.SIGINT)
    out, err = p.communicate(timeout=120)
    return subprocess.CompletedProcess(argv, p.returncode, out, err)


def _check(name: str, argv: list[str], tmp_path) -> None:
    out = tmp_path / "out"
    done = _interrupt([a.replace("{out}", str(out)) for a in argv], tmp_path / "cache")
    lines = [ln for ln in done.stderr.splitlines() if ln.strip()]
    assert done.returncode == 130, done.stderr
    assert "Traceback" not in done.stderr, done.stderr
    said = [ln for ln in lines if ln.startswith("interrupted:")]
    assert len(said) == 1 and said[0] == lines[-1], done.stderr
    assert f"cosim {name}" in said[0] and "again" in said[0], said[0]
    partial = [p for p in out.rglob("*") if "partial" in p.name] if out.exists() else []
    assert not partial, partial
    if out.exists():  # kept only when there is something to resume from
        assert "stored" in said[0] or "kept" in said[0], said[0]


@pytest.mark.slow  # subprocess timing: not under make check's parallel load
@pytest.mark.parametrize("name", sorted(COMMANDS))
def test_ctrl_c_ends_in_one_line_with_status_130(name, tmp_path):
    _check(name, COMMANDS[name], tmp_path)


@pytest.mark.slow
@pytest.mark.parametrize("name", sorted(SLOW_COMMANDS))
def test_ctrl_c_in_the_long_commands(name, tmp_path):
    _check(name, SLOW_COMMANDS[name], tmp_path)


@pytest.mark.slow
def test_a_half_made_output_folder_is_removed(tmp_path):
    """The run created ``--out`` and nothing in it can be resumed: it is gone afterwards."""
    out = tmp_path / "new"
    argv = [a.replace("{out}", str(out)) for a in SLOW_COMMANDS["gate-logics"]]
    done = _interrupt(argv, tmp_path / "cache")
    assert done.returncode == 130
    assert not out.exists()
    assert "removed" in done.stderr.splitlines()[-1]
