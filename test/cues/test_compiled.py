"""The watch that says when numba compiles a loop it has not cached (a node's start says so at once)."""
from __future__ import annotations

import pytest

from place_recognition.cues import compiled


@pytest.mark.skipif(not compiled.AVAILABLE, reason='numba is not installed (or PLACE_RECOGNITION_JIT=0)')
def test_watch_compiles_announces_the_first_compile_once_and_counts_them():
    from numba import njit
    first, second = njit(cache=False)(lambda x: x + 1), njit(cache=False)(lambda x: 2 * x)
    said = []
    with compiled.watch_compiles(said.append) as compiles:
        assert first(1) == 2 and second(2) == 4 and first(3) == 4          # the third call is compiled already
    assert said == ['<lambda>'] and compiles.count == 2 and compiles.seconds > 0
    with compiled.watch_compiles(said.append) as again:
        first(5)
    assert said == ['<lambda>'] and again.count == 0 and again.seconds == 0.0


def test_watch_compiles_outside_the_block_says_nothing():
    said = []
    with compiled.watch_compiles(said.append) as compiles:
        pass
    if compiled.AVAILABLE:
        from numba import njit
        njit(cache=False)(lambda x: x)(1)
    assert said == [] and compiles.count == 0
