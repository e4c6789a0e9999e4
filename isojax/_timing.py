"""Stage timings with JAX's compilation counted apart.

JAX reports when it traces, lowers and compiles (or fetches from the persistent cache) through `jax.monitoring` time
spans; nested spans (a jitted function traced inside another) are merged, and a `StageTimer` subtracts their union
from the stage it happened in and books it under ``"compile"``, so a first call's stage times compare with a warm
call's.
"""

from __future__ import annotations

import threading
import time
from contextlib import contextmanager, nullcontext

__all__ = ["StageTimer", "compile_seconds", "stage_listener", "no_timer", "merge_timings"]

_COMPILE_EVENTS = (
    "/jax/core/compile/jaxpr_trace_duration",
    "/jax/core/compile/jaxpr_to_mlir_module_duration",
    "/jax/core/compile/backend_compile_duration",
)
_lock = threading.Lock()
_spans: list[list[float]] = []  # disjoint [start, end] spans, in order
_total = [0.0]
_registered = [False]
_listeners: list = []  # callbacks told of every stage's start and end (see `stage_listener`)


def _listener(event: str, start: float, end: float, **_) -> None:
    if event not in _COMPILE_EVENTS:
        return
    with _lock:
        # A span ends after every span nested in it, so whatever starts inside the new one is contained in it.
        while _spans and _spans[-1][0] >= start:
            s, e = _spans.pop()
            _total[0] -= e - s
        if _spans and _spans[-1][1] > start:  # overlaps the previous one: merge
            s, e = _spans.pop()
            _total[0] -= e - s
            start, end = s, max(e, end)
        _spans.append([start, end])
        _total[0] += end - start
        del _spans[:-64]  # old spans are never revisited


def compile_seconds() -> float:
    """Seconds JAX has spent tracing, lowering and compiling in this process since the first call (monotonic)."""
    if not _registered[0]:
        import jax.monitoring

        with _lock:
            if not _registered[0]:
                jax.monitoring.register_event_time_span_listener(_listener)
                _registered[0] = True
    return _total[0]


@contextmanager
def stage_listener(callback):
    """While in the block, ``callback(event, name)`` is called as each `StageTimer` stage begins (``"start"``) and ends
    (``"end"``, or ``"error"`` when the stage raised). The CLI uses it for progress lines on long runs and to stop
    between stages once a signal has arrived; an exception the callback raises on ``"start"`` or ``"end"`` propagates.
    """
    _listeners.append(callback)
    try:
        yield
    finally:
        _listeners.remove(callback)


def _notify(event: str, name: str) -> None:
    for callback in list(_listeners):
        callback(event, name)


class StageTimer:
    """``with timer("stage"): ...`` adds the block's seconds to ``timer.t["stage"]``, less JAX compilation in it,
    which goes to ``timer.t["compile"]``. ``timer.t`` keeps the stages in the order they first ran."""

    def __init__(self):
        self.t: dict[str, float] = {}
        compile_seconds()

    @contextmanager
    def __call__(self, name: str):
        _notify("start", name)
        c0, t0 = compile_seconds(), time.perf_counter()
        ok = False
        try:
            yield
            ok = True
        finally:
            dt, dc = time.perf_counter() - t0, compile_seconds() - c0
            self.t[name] = self.t.get(name, 0.0) + max(dt - dc, 0.0)
            if dc > 0:
                self.t["compile"] = self.t.get("compile", 0.0) + dc
            _notify("end" if ok else "error", name)

    def totals(self) -> dict:
        """The stage times and their ``"total"``."""
        return dict(self.t, total=sum(self.t.values()))


def no_timer(name: str):
    """A stand-in for a `StageTimer` that times nothing: ``with no_timer("stage"): ...``."""
    return nullcontext()


def merge_timings(*parts: dict) -> dict:
    """Stage times summed over ``parts`` (each part's own ``total`` left out), with their new ``total``."""
    t: dict = {}
    for part in parts:
        for k, v in part.items():
            if k != "total":
                t[k] = t.get(k, 0.0) + v
    t["total"] = sum(t.values())
    return t
