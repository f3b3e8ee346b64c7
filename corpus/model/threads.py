"""Work spread over threads with one torch (or BLAS) thread each, as every encode and decode runs."""

from __future__ import annotations

import os
from contextlib import contextmanager
from typing import Callable, Iterator

__all__ = ["on_worker_threads", "decode_workers", "single_blas_thread"]


def on_worker_threads(work: Callable[[int], None], starts: range) -> None:
    """``work(i)`` for every ``i`` in ``starts``, spread over :func:`decode_workers` threads
    with one torch thread each (restored afterwards).

    torch's own threading splits every small op of a recurrence and waits for all threads
    at each one, which costs 10x and more as soon as another process holds a core. A batch's
    arithmetic is the same on any thread and with any thread count, so results do not
    depend on the scheduling.
    """
    import torch  # here: the numpy decoder uses this module without torch

    workers = min(len(starts), decode_workers())
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        if workers > 1:
            from concurrent.futures import ThreadPoolExecutor

            # The first item runs on the calling thread before the pool starts: torch sets up
            # kernels lazily on first use, and two fresh threads racing through that first use
            # can round the first chunk differently (which refinement's Adam steps amplify).
            work(starts[0])
            with ThreadPoolExecutor(max_workers=workers) as pool:
                list(pool.map(work, starts[1:]))
        else:
            for i in starts:
                work(i)
    finally:
        torch.set_num_threads(threads)


def decode_workers() -> int:
    """Threads :meth:`corpus.model.GrainModel.decode` spreads its batches over: the CPUs this process may
    use, at most 8."""
    try:
        cpus = len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        cpus = os.cpu_count() or 1
    return max(1, min(8, cpus))


_BLAS = []  # the threadpoolctl controller, made on first use (it scans the loaded libraries)


@contextmanager
def single_blas_thread() -> Iterator[None]:
    """numpy's BLAS on one thread inside the block (when threadpoolctl is installed), for
    work spread over :func:`decode_workers` threads: a BLAS that splits every small product
    of a recurrence over threads waits for all of them at each one, which costs many times
    over as soon as another process holds a core. Results do not depend on it (a product's
    sums are not split between threads). Process-wide while the block runs."""
    if not _BLAS:
        try:
            from threadpoolctl import ThreadpoolController
        except ImportError:
            _BLAS.append(None)
        else:
            _BLAS.append(ThreadpoolController())
    if _BLAS[0] is None:
        yield
        return
    with _BLAS[0].limit(limits=1, user_api="blas"):
        yield
