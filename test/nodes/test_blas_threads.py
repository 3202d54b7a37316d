"""Both nodes run with one BLAS thread: `run()` (the `main()` of both) limits it before building the node."""
from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

pytest.importorskip('rclpy', reason='ROS 2 Python (rclpy) is not installed')

SCRIPT = """
import json
from place_recognition.nodes.common import StartupError, run
from place_recognition.util.blas import blas_threads
import numpy, scipy.linalg
print(json.dumps(blas_threads()))

def factory():
    print(json.dumps(blas_threads()))       # what the node's callbacks and worker will run with
    raise StartupError('stop here')

raise SystemExit(run(factory, ['node']))
"""


def test_a_started_node_runs_with_one_blas_thread():
    env = dict(os.environ, OPENBLAS_NUM_THREADS='2', OMP_NUM_THREADS='2')
    out = subprocess.run([sys.executable, '-c', SCRIPT], capture_output=True, text=True, env=env,
                         timeout=120, check=False)
    assert out.returncode == 1, out.stderr            # the factory's StartupError
    before, inside = (json.loads(line) for line in out.stdout.splitlines()[:2])
    if not before or max(before.values()) < 2:
        pytest.skip(f'this NumPy has no multi-threaded BLAS to limit: {before}')
    assert set(inside) == set(before) and set(inside.values()) == {1}
