"""Worker processes for many headless runs (`isp-studio sweep`, `isp-studio check`).

Contracts:

- Workers are started with the "spawn" context: a fresh interpreter, so no thread, lock or
  pymunk space of the parent is inherited, and a run in a worker computes exactly what the same
  run computes in the parent.
- Each worker limits OpenCV to one thread (`cv2.setNumThreads(1)`): the parallelism is the
  processes, and N workers use N cores.
- Workers ignore SIGINT; on Ctrl-C the parent terminates them (`map_unordered` does), so one
  KeyboardInterrupt reaches the caller and no worker prints a traceback.
- `workers == 1` (or a single item) runs in the calling process: no start-up cost, and tests
  can monkeypatch what runs.
"""

from __future__ import annotations

import multiprocessing
import os
import signal
from collections.abc import Callable, Iterable, Iterator
from typing import TypeVar

T = TypeVar("T")
R = TypeVar("R")

__all__ = ["default_workers", "init_worker", "map_unordered"]


def default_workers() -> int:
    """The number of worker processes when none is asked for: the number of cores."""
    return os.cpu_count() or 1


def init_worker() -> None:
    """Set up a worker process: OpenCV single-threaded, SIGINT left to the parent."""
    import cv2

    cv2.setNumThreads(1)
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def map_unordered(
    fn: Callable[[T], R], items: Iterable[T], *, workers: int | None = None
) -> Iterator[R]:
    """`fn(item)` for every item, yielded as each finishes, in `workers` processes.

    Args:
        fn: a module-level function (it is pickled by name for the workers); it should catch
            its own exceptions and return them as values, since an exception raised in a
            worker ends the iteration.
        items: picklable arguments, one per call.
        workers: processes to use (None: `default_workers()`); 1, or a single item, runs in
            this process, in order.

    Raises:
        ValueError: if `workers` is < 1.
    """
    todo = list(items)
    count = default_workers() if workers is None else workers
    if count < 1:
        raise ValueError(f"workers must be >= 1, got {count}")
    count = min(count, len(todo))
    if count <= 1:
        for item in todo:
            yield fn(item)
        return
    pool = multiprocessing.get_context("spawn").Pool(count, initializer=init_worker)
    try:
        yield from pool.imap_unordered(fn, todo, chunksize=1)
        pool.close()
    finally:
        pool.terminate()  # no-op after close() once every item is done; stops them otherwise
        pool.join()
