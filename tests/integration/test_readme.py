"""Every code block of the README runs as written, pasted into a script or a shell.

Python blocks run as scripts (each on its own, from a scratch folder that sees the
clone's ``models/``). Every ``cosim``
line of the shell blocks is parsed by the real parser (options as documented), and the
quick ones run from a scratch folder that sees the clone's ``models/``.
"""

import re
import shlex
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from cosim.cli import build_parser

ROOT = Path(__file__).resolve().parents[2]
README = (ROOT / "README.md").read_text()
BLOCKS = re.findall(r"^```(\w*)\n(.*?)^```", README, flags=re.S | re.M)
PYTHON = [code for lang, code in BLOCKS if lang == "python"]
COMMANDS = [
    line.split("  #")[0].strip()
    for lang, code in BLOCKS
    if lang == ""
    for line in code.splitlines()
    if line.startswith("cosim ")
]
#: Commands that finish in seconds; the others (rig, sweep, optimize, reproduce, demo,
#: spice) take minutes and have their own tests.
QUICK = {"models", "simulate", "compare", "export-fmu", "replay", "calibrate"}


def test_the_readme_has_the_blocks_this_test_reads():
    assert len(PYTHON) >= 2 and len(COMMANDS) >= 10


@pytest.mark.parametrize("index", range(len(PYTHON)))
def test_python_block_runs_as_a_script(index, tmp_path):
    (tmp_path / "models").symlink_to(ROOT / "models")  # the clone's examples, as a user has
    script = tmp_path / f"block{index}.py"
    script.write_text(PYTHON[index])
    p = subprocess.run(
        [sys.executable, str(script)], cwd=tmp_path, capture_output=True, text=True, timeout=900
    )
    assert p.returncode == 0, p.stderr[-3000:]


@pytest.mark.parametrize("line", COMMANDS)
def test_command_line_is_valid_as_written(line):
    build_parser().parse_args(shlex.split(line)[1:])  # exits (status 2) on a bad option


@pytest.mark.slow
@pytest.mark.parametrize("line", [c for c in COMMANDS if shlex.split(c)[1] in QUICK])
def test_quick_command_runs_as_written(line, tmp_path):
    if "export-fmu" in line and shutil.which("gcc") is None:
        pytest.skip("gcc is needed to build an FMU")
    (tmp_path / "models").symlink_to(ROOT / "models")
    argv = shlex.split(line)
    p = subprocess.run(
        [sys.executable, "-m", "cosim.cli", *argv[1:]],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert p.returncode == 0, p.stderr[-3000:]
