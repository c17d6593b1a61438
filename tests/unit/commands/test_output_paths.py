"""Output paths are checked before any computation: one line, exit status 2, nothing written."""

import subprocess
import sys
from pathlib import Path

import pytest

from cosim.cli import main

ROOT = Path(__file__).resolve().parents[3]
RIG = str(ROOT / "models" / "examples" / "test_rig.toml")

# Each command with its output option; the runs would take seconds to minutes if started.
COMMANDS = {
    "simulate": ["simulate", "test_rig", "--t-end", "0.5", "--out"],
    "compare": ["compare", "test_rig", "--out"],
    "spice": ["spice", "test_rig", "--out"],
    "sweep": ["sweep", "test_rig", "--f-pwm", "490.2", "--u", "0.5", "--out"],
    "demo": ["demo", "--quick", "--out"],
    "reproduce": ["reproduce", "--quick", "--out"],
    "export-fmu": ["export-fmu", "test_rig", "-o"],
}


def _refused(argv, capsys, needle):
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and err.count("\n") == 1, err
    assert needle in err
    return err


@pytest.mark.parametrize("command", sorted(COMMANDS))
def test_existing_file_where_a_folder_is_needed(command, tmp_path, capsys):
    target = tmp_path / "taken"
    target.write_text("keep me")
    if command == "export-fmu":
        # A file output cannot go inside a file either.
        argv = [*COMMANDS[command], str(target / "x.fmu")]
    else:
        argv = [*COMMANDS[command], str(target)]
    _refused(argv, capsys, str(target))
    assert target.read_text() == "keep me"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["taken"]


@pytest.mark.parametrize("command", sorted(COMMANDS))
def test_folder_that_cannot_be_created(command, capsys):
    target = "/proc/cosim-out/x.fmu" if command == "export-fmu" else "/proc/cosim-out"
    err = _refused([*COMMANDS[command], target], capsys, "/proc/cosim-out")
    assert "cannot" in err
    assert not Path("/proc/cosim-out").exists()


def test_export_to_a_folder_is_refused(tmp_path, capsys):
    _refused(["export-fmu", "test_rig", "-o", str(tmp_path)], capsys, "is a folder")


def test_models_into_a_closed_pipe_ends_quietly():
    p = subprocess.Popen(
        [sys.executable, "-m", "cosim.cli", "models"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        cwd=ROOT,
    )
    p.stdout.close()  # the reader leaves before anything is written, as `| head` does
    err = p.stderr.read().decode()
    p.wait(timeout=120)
    assert "Traceback" not in err and "BrokenPipeError" not in err, err
