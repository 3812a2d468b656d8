"""One BLAS thread for a stretch of numerical work.

Batch workers and the style optimisation run their own processes or loops side by
side on few cores; OpenBLAS's thread pool then fights them for the cores (a 2190 x 49
QR took 30x longer on a busy 2-core machine) and sums its partial results in an order
that depends on the thread count (the same job would not give the same bytes in 1, N
or a cluster of workers)."""
from __future__ import annotations

from threadpoolctl import threadpool_limits


def one_blas_thread():
    """Context manager: BLAS limited to one thread inside it."""
    return threadpool_limits(limits=1, user_api="blas")
