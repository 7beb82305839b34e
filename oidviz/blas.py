"""One BLAS thread for oidviz's numerics.

oidviz's linear algebra runs on small matrices (4 to 24 states, 1 to 6 inputs): matrix
exponentials of a few rows, batched Kalman filters over 24-state models, LQR solves. A
multi-threaded BLAS (OpenBLAS starts one thread per core) gains nothing on such sizes and
loses to thread synchronisation, the more the busier the cores: on a 2-core machine,
``run_microquad(noise=0.01)`` took 4.5 s with OpenBLAS's two threads and 1.7 s with one at
load average 1.7, and 57 s against 9 s at load 8, where one 6 × 6 ``scipy.linalg.expm``
took 12.7 ms against 0.1 ms; the results are identical (``benchmarks/bench_blas_threads.py``
measures both in one run).
Parallelism in oidviz is across trials (``oidviz analyze --workers``), never inside one.

:func:`one_blas_thread` limits every BLAS library loaded in the process to one thread for the
duration of a block (a context manager and a decorator); :func:`limit_process` does it for
the rest of the process (what the ``oidviz`` command and the app do at start). Both act on
the whole process, as BLAS thread counts are process-wide.
"""

from __future__ import annotations

import contextlib
import functools
import threading
from collections.abc import Callable, Iterator
from typing import TYPE_CHECKING, Any, TypeVar

from threadpoolctl import ThreadpoolController

if TYPE_CHECKING:
    F = TypeVar("F", bound=Callable[..., Any])

__all__ = ["limit_process", "one_blas_thread", "single_threaded"]

_controller: ThreadpoolController | None = None
_lock = threading.Lock()


def _get() -> ThreadpoolController:
    # Built on first use, after numpy and scipy have loaded their BLAS libraries (the
    # controller knows only the libraries loaded when it is made); ~0.5 ms once, then each
    # limit costs ~10 µs.
    global _controller
    with _lock:
        if _controller is None:
            import numpy.linalg  # noqa: F401 - load the BLAS libraries the controller must see
            import scipy.linalg  # noqa: F401

            _controller = ThreadpoolController()
        return _controller


@contextlib.contextmanager
def one_blas_thread() -> Iterator[None]:
    """Run the block with one BLAS thread, then restore the previous thread counts.

    Yields
    ------
    None
        Control to the ``with`` block, with every loaded BLAS library (OpenBLAS, MKL,
        BLIS) limited to one thread.

    Examples
    --------
    >>> import numpy as np, scipy.linalg
    >>> with one_blas_thread():
    ...     E = scipy.linalg.expm(np.zeros((2, 2)))
    >>> E.tolist()
    [[1.0, 0.0], [0.0, 1.0]]
    """
    with _get().limit(limits=1, user_api="blas"):
        yield


def single_threaded(fn: F) -> F:
    """Decorator: ``fn`` runs inside :func:`one_blas_thread`.

    Parameters
    ----------
    fn : callable
        The function to wrap (e.g. a Dask task: parallel across tasks, serial inside).

    Returns
    -------
    callable
        A wrapper with ``fn``'s name, docstring and signature that calls ``fn`` with one
        BLAS thread and restores the thread counts afterwards.
    """

    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        with one_blas_thread():
            return fn(*args, **kwargs)

    return wrapper


def limit_process() -> None:
    """One BLAS thread for the rest of the process (command-line tools, the app's server)."""
    _get().limit(limits=1, user_api="blas")
