"""One BLAS thread: the helper limits NumPy's and SciPy's OpenBLAS alike (in a subprocess, not this one)."""
from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

SCRIPT = """
import json
from place_recognition.util.blas import blas_threads, single_blas_thread
import numpy
before = blas_threads()              # NumPy's BLAS only: SciPy's is not loaded yet
after = single_blas_thread()
print(json.dumps([before, after]))
"""


def test_single_blas_thread_limits_numpys_and_scipys_blas():
    env = dict(os.environ, OPENBLAS_NUM_THREADS='2', OMP_NUM_THREADS='2')
    out = subprocess.run([sys.executable, '-c', SCRIPT], capture_output=True, text=True, env=env, check=True)
    before, after = json.loads(out.stdout)
    if not before or max(before.values()) < 2:
        pytest.skip(f'this NumPy has no multi-threaded BLAS to limit: {before}')
    assert len(after) >= len(before) and set(before) <= set(after)      # SciPy's own BLAS is loaded and limited too
    assert set(after.values()) == {1}
