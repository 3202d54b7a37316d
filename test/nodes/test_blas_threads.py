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


def test_the_replays_offline_cascade_computes_with_one_blas_thread_as_the_nodes_do(live_model, live_bags,
                                                                                     monkeypatch):
    """SIFT's float32 products round differently over another number of BLAS threads (scores differ in
    the 7th digit), so the offline replica of the nodes' decisions must use one thread as they do."""
    from place_recognition.nodes.replay import offline_decisions, read_bag_frames
    from place_recognition.runtime.cascade import Cascade
    from place_recognition.util.blas import blas_threads
    if max(blas_threads().values(), default=1) < 2:
        pytest.skip('this process has one BLAS thread anyway')
    seen = []
    evaluate = Cascade.evaluate

    def recording_evaluate(self, *args, **kwargs):       # every cue of every frame
        seen.append(set(blas_threads().values()))
        return evaluate(self, *args, **kwargs)
    monkeypatch.setattr(Cascade, 'evaluate', recording_evaluate)
    frames = read_bag_frames(str(live_bags[0]))
    out = offline_decisions(live_model[0], frames, 'moaa', {k: 0.5 for k in frames.stamps_ns[:3]})
    assert len(out) == 3 and len(seen) >= 3 and all(s == {1} for s in seen)
    assert max(blas_threads().values()) >= 2           # only inside: the process keeps its threads
