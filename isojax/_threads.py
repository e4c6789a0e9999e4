"""Running a pair's independent JAX work (one survivor's refinement, trilateration or ZoomOut each) on two threads.

A compiled JAX computation releases the GIL while it runs, so two threads dispatching kernels keep two cores busy
where one thread keeps one: XLA on the CPU runs most of isojax's kernels (``lax.map`` loops over points) on one core.
Every survivor's work is the same computation whichever thread runs it, so the maps are the same bits as in one
thread. Where the process may use one core only (`isojax.match_many`'s pinned workers), or ``ISOJAX_THREADS=1``,
the work runs in the calling thread, in order.
"""

from __future__ import annotations

import concurrent.futures
import os
import threading

__all__ = ["each", "threads"]

ENV = "ISOJAX_THREADS"
_POOL: dict = {}
_LOCK = threading.Lock()


def threads() -> int:
    """How many threads `each` uses: ``ISOJAX_THREADS`` if set, else 2 where this process may use two cores or more."""
    raw = os.environ.get(ENV, "").strip()
    if raw.isdigit() and int(raw) >= 1:
        return int(raw)
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
    return 2 if cores >= 2 else 1


def each(fn, keys) -> dict:
    """``{key: fn(key) for key in keys}``, the calls spread over `threads` threads (the first exception is raised,
    after every call has ended)."""
    keys = list(keys)
    n = threads()
    if n <= 1 or len(keys) <= 1 or threading.current_thread().name.startswith("isojax-each"):
        return {k: fn(k) for k in keys}
    with _LOCK:
        pool = _POOL.get(n)
        if pool is None:
            pool = _POOL[n] = concurrent.futures.ThreadPoolExecutor(max_workers=n - 1, thread_name_prefix="isojax-each")
    # this thread and the pool's pull the keys one at a time, each as it frees up
    pending, out, errors, stop, lock = iter(keys), {}, [], [False], threading.Lock()

    def work() -> None:
        while not stop[0]:
            with lock:
                k = next(pending, _END)
            if k is _END:
                return
            try:
                out[k] = fn(k)
            except BaseException as e:  # noqa: BLE001 - raised in the caller once every call has ended
                errors.append(e)
                stop[0] = True

    try:
        futures = [pool.submit(work) for _ in range(n - 1)]
        work()
        for f in futures:
            f.result()
    finally:
        stop[0] = True  # a KeyboardInterrupt here: the pool's threads start nothing new
    if errors:
        raise errors[0]
    return {k: out[k] for k in keys}


_END = object()


def _after_fork_in_child() -> None:  # a forked child has the pool's objects but not its threads
    global _LOCK
    _POOL.clear()
    _LOCK = threading.Lock()


if hasattr(os, "register_at_fork"):
    os.register_at_fork(after_in_child=_after_fork_in_child)
