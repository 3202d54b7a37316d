"""keep_freed_memory: freed per-frame buffers are reused instead of page-faulted anew (glibc)."""
import ctypes.util
import subprocess
import sys

import pytest

from place_recognition.util.memory import keep_freed_memory

# A frame's worth of buffers (ten 4 MB arrays) allocated and freed, 20 frames; prints the page faults.
_FRAMES = '''
import resource, sys
import numpy as np
if sys.argv[1] == 'keep':
    from place_recognition.util.memory import keep_freed_memory
    assert keep_freed_memory()
def frame():
    buffers = [np.ones(1 << 19) for _ in range(10)]
    del buffers
frame(); frame()
before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
for _ in range(20):
    frame()
print(resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before)
'''


@pytest.mark.skipif(not sys.platform.startswith('linux') or ctypes.util.find_library('c') is None,
                    reason='glibc malloc tuning applies to Linux only')
def test_freed_frame_buffers_are_reused_without_page_faults():
    def faults(mode: str) -> int:
        return int(subprocess.run([sys.executable, '-c', _FRAMES, mode], check=True, capture_output=True,
                                  text=True).stdout)
    default, kept = faults('default'), faults('keep')
    assert default > 20 * 5000, f'glibc returned no memory by default ({default} faults): the test proves nothing'
    assert kept < 1000, f'{kept} page faults with keep_freed_memory (default: {default})'
    assert keep_freed_memory() is True and keep_freed_memory() is True     # idempotent in this process
