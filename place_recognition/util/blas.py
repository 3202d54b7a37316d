"""One BLAS thread for a process whose matrices are small: the live nodes.

The nodes' per-frame arithmetic is on small arrays (a 5 x 5 transition matrix, a kernel row against
the support vectors, a matrix exponential now and then). OpenBLAS splits some of those calls over
all cores anyway, and between calls its worker threads spin, waiting for the next one: with a
matrix exponential per frame (a camera's jittered stamps, before the temporal filter computed them
once per millisecond of dt) a place node at 15 fps kept a whole core busy, and two robots' place
nodes starved their SIFT node. One thread costs nothing measurable on these sizes.

NumPy and SciPy each ship their own OpenBLAS, and SciPy's is loaded only when `scipy.linalg` is
first imported; a limit set through threadpoolctl applies to the libraries loaded at that moment,
so both are imported here first.

The thread count is not only a matter of speed: OpenBLAS splits a float32 product (SIFT matching)
differently over another number of threads, and the scores differ in their 7th digit. So whatever
must decide exactly as the nodes do (the replay's offline cascade) runs under `one_blas_thread()`."""
from __future__ import annotations


def blas_threads() -> dict[str, int]:
    """{BLAS library file name: threads it uses}, for the BLAS libraries loaded in this process."""
    from threadpoolctl import threadpool_info
    return {info['filepath'].rsplit('/', 1)[-1]: int(info['num_threads'])
            for info in threadpool_info() if info.get('user_api') == 'blas'}


def single_blas_thread() -> dict[str, int]:
    """Limit every BLAS library of the process (NumPy's and SciPy's) to one thread; returns `blas_threads()`."""
    import numpy  # noqa: F401 - loads NumPy's OpenBLAS
    import scipy.linalg  # noqa: F401 - loads SciPy's own OpenBLAS
    from threadpoolctl import threadpool_limits
    threadpool_limits(limits=1, user_api='blas')
    return blas_threads()


def one_blas_thread():
    """A context manager: one thread for every BLAS library (NumPy's and SciPy's) inside it, as in the nodes."""
    import numpy  # noqa: F401 - loads NumPy's OpenBLAS
    import scipy.linalg  # noqa: F401 - loads SciPy's own OpenBLAS
    from threadpoolctl import threadpool_limits
    return threadpool_limits(limits=1, user_api='blas')
