"""Python threads for the finish's independent pieces of work (views, SDF chunks)."""

from __future__ import annotations

import os


def thread_count(threads: int) -> int:
    """``threads``, with 0 meaning one per core."""
    return threads or os.cpu_count() or 1


def thread_map(fn, items: list, threads: int) -> list:
    """``fn`` over ``items`` in up to ``threads`` Python threads (0 = one per core), results
    in order. Each torch op keeps the loop's intra-op thread count (one by default): on a
    busy machine, OpenMP threads per op spin and run many times slower, Python threads do not.
    """
    n = min(thread_count(threads), len(items))
    if n <= 1:
        return [fn(x) for x in items]
    from concurrent.futures import ThreadPoolExecutor

    with ThreadPoolExecutor(max_workers=n, thread_name_prefix="neslam-finish") as pool:
        return list(pool.map(fn, items))
