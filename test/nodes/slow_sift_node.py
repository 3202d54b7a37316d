"""A `sift_node` whose first N answers are D seconds late, for the tests only:
`python slow_sift_node.py N D --ros-args ...` (a SIFT node that answers slowly right after it starts)."""
from __future__ import annotations

import sys
import time

from place_recognition.nodes import sift_node


def main() -> int:
    late, delay = int(sys.argv[1]), float(sys.argv[2])
    answer = sift_node.SiftNode._answer
    count = [0]

    def slow_answer(self, request):
        if count[0] < late:
            count[0] += 1
            time.sleep(delay)
        return answer(self, request)
    sift_node.SiftNode._answer = slow_answer
    return sift_node.main([sys.argv[0], *sys.argv[3:]])


if __name__ == '__main__':
    raise SystemExit(main())
