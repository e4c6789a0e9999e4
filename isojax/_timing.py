"""Stage timings with JAX's compilation counted apart.

JAX reports the time it spends tracing, lowering, compiling (or fetching from the persistent cache) through
`jax.monitoring`; a `StageTimer` subtracts that from the stage it happened in and books it under ``"compile"``, so a
first call's stage times are comparable with a warm call's.
"""

from __future__ import annotations

import threading
import time
from contextlib import contextmanager

__all__ = ["StageTimer", "compile_seconds"]

_COMPILE_EVENTS = (
    "/jax/core/compile/jaxpr_trace_duration",
    "/jax/core/compile/jaxpr_to_mlir_module_duration",
    "/jax/core/compile/backend_compile_duration",
    "/jax/compilation_cache/cache_retrieval_time_sec",
)
_lock = threading.Lock()
_total = [0.0]
_registered = [False]


def _listener(event: str, duration: float, **_) -> None:
    if event in _COMPILE_EVENTS:
        with _lock:
            _total[0] += duration


def compile_seconds() -> float:
    """Seconds JAX has spent compiling in this process since the first `StageTimer` was made (monotonic)."""
    if not _registered[0]:
        import jax.monitoring

        with _lock:
            if not _registered[0]:
                jax.monitoring.register_event_duration_secs_listener(_listener)
                _registered[0] = True
    return _total[0]


class StageTimer:
    """``with timer("stage"): ...`` adds the block's seconds to ``timer.t["stage"]``, less JAX compilation in it,
    which goes to ``timer.t["compile"]``. ``timer.t`` keeps the stages in the order they first ran."""

    def __init__(self):
        self.t: dict[str, float] = {}
        compile_seconds()

    @contextmanager
    def __call__(self, name: str):
        c0, t0 = compile_seconds(), time.perf_counter()
        try:
            yield
        finally:
            dt, dc = time.perf_counter() - t0, compile_seconds() - c0
            self.t[name] = self.t.get(name, 0.0) + max(dt - dc, 0.0)
            if dc > 0:
                self.t["compile"] = self.t.get("compile", 0.0) + dc

    def totals(self) -> dict:
        """The stage times and their ``"total"``."""
        return dict(self.t, total=sum(self.t.values()))
