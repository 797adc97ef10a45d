"""Independent simulation tasks on worker processes, with progress (no ROS)."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any, TypeVar

T = TypeVar('T')


def map_tasks(run: Callable[[Any], T], tasks: Sequence[Any], workers: int,
              progress: Callable[[int], None] | None = None) -> list[T]:
    """``run`` on every task, on ``workers`` forked processes (1: here), in completion order.

    ``progress(k)`` is called after the k-th result (1-based). ``run`` must be a module-level function.
    """
    results: list[T] = []
    if workers > 1:
        import multiprocessing as mp

        with mp.get_context('fork').Pool(workers) as pool:
            for k, item in enumerate(pool.imap_unordered(run, tasks)):
                results.append(item)
                if progress:
                    progress(k + 1)
        return results
    for k, task in enumerate(tasks):
        results.append(run(task))
        if progress:
            progress(k + 1)
    return results
