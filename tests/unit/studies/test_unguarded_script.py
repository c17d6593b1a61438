"""A script that starts a sweep's worker processes at its top level is told how to fix it."""

import subprocess
import sys

SCRIPT = """
import cosim
import cosim.models.paper as paper

cosim.sweep(paper.test_rig(), f_pwm="1000", u="0.5", store="store", workers=2)
"""


def test_unguarded_script_gets_one_clear_error_and_no_store(tmp_path):
    (tmp_path / "s.py").write_text(SCRIPT)
    p = subprocess.run(
        [sys.executable, "s.py"], cwd=tmp_path, capture_output=True, text=True, timeout=300
    )
    assert p.returncode != 0
    last = p.stderr.strip().splitlines()[-1]
    assert 'if __name__ == "__main__":' in last and "s.py" in last
    assert not (tmp_path / "store").exists()
    # Guarded, the same sweep runs.
    guarded = SCRIPT.replace("\ncosim.sweep", '\nif __name__ == "__main__":\n    cosim.sweep')
    (tmp_path / "s.py").write_text(guarded)
    p = subprocess.run(
        [sys.executable, "s.py"], cwd=tmp_path, capture_output=True, text=True, timeout=300
    )
    assert p.returncode == 0, p.stderr[-2000:]
    assert (tmp_path / "store").exists()
