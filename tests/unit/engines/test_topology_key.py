"""The disk cache's topology key is the same in every process, whatever its hash seed."""

import os
import subprocess
import sys


def test_topology_key_does_not_depend_on_the_string_hash_seed():
    script = (
        "import cosim.models.paper as paper\n"
        "from cosim.compiled import topology_key\n"
        "print(topology_key(paper.test_rig()))\n"
    )
    keys = {
        subprocess.run(
            [sys.executable, "-c", script],
            env={**os.environ, "PYTHONHASHSEED": str(seed)},
            capture_output=True,
            text=True,
            check=True,
        ).stdout.strip()
        for seed in range(4)
    }
    assert len(keys) == 1, keys
