"""What every ``isojax`` command runs inside: signals that stop a run in one line, a stdout that may close early,
progress lines for slow stages, and the check that JAX can start the backend a user asked for.
"""

from __future__ import annotations

import contextlib
import io
import os
import signal
import sys
import threading
import time

__all__ = ["CliError", "Interrupted", "Signals", "active_signals", "checkpoint", "QuietPipe", "Progress",
           "PROGRESS_DELAY", "check_jax_platform", "is_jax_backend_error", "one_line"]


class CliError(Exception):
    """Bad input the command line itself finds (an output path that cannot be written)."""



def one_line(msg: str) -> str:
    return " ".join(str(msg).split())


class Interrupted(KeyboardInterrupt):
    """Raised in the main thread when SIGINT, SIGTERM or SIGHUP arrives during `main` (a KeyboardInterrupt, so code
    that cleans up on Ctrl-C cleans up on the others too)."""

    def __init__(self, signum: int):
        super().__init__(signum)
        self.signum = signum


class Signals:
    """The signal handling of one `main` call: installed first, before anything slow, and removed at the end.

    SIGINT, SIGTERM and SIGHUP each raise `Interrupted` in the main thread and are remembered, so that a signal which
    library code swallowed (an ``except BaseException`` in an import, a callback whose exceptions Python ignores)
    still stops the run at the next stage boundary and before the output file appears. A signal that was ignored when
    isojax started (SIGHUP under nohup, SIGINT in a shell's background job) stays ignored.
    """

    NAMES = ("SIGINT", "SIGTERM", "SIGHUP")

    def __init__(self):
        self.received: int | None = None
        self._raising = False  # armed at the end of __enter__: a signal before that is noted, then raised by check()
        self._old: dict = {}
        self._hook = None

    def __enter__(self) -> Signals:
        for name in self.NAMES:
            sig = getattr(signal, name, None)
            if sig is None:
                continue
            try:
                if signal.getsignal(sig) is signal.SIG_IGN:
                    continue
                self._old[sig] = signal.signal(sig, self._handler)
            except (ValueError, OSError):  # not the main thread: signals are not ours to handle
                pass
        self._hook, sys.unraisablehook = sys.unraisablehook, self._unraisable
        self._raising = True
        return self

    def _handler(self, signum, frame):
        if self.received is None:
            self.received = signum
        if self._raising:
            raise Interrupted(signum)

    def _unraisable(self, unraisable):
        # Our exception, raised where Python cannot propagate it (a gc callback): noted already, acted on at the next
        # check; printing "Exception ignored in ..." would break the one-line promise.
        if self.received is not None and isinstance(unraisable.exc_value, KeyboardInterrupt):
            return
        self._hook(unraisable)

    def check(self) -> None:
        """Raise `Interrupted` if a signal has arrived (and was perhaps swallowed)."""
        if self.received is not None and self._raising:
            raise Interrupted(self.received)

    @contextlib.contextmanager
    def deferred(self):
        """A block in which signals are only noted, then raised (`check`) once it ends: for code that Python cannot
        interrupt safely. A KeyboardInterrupt raised while jaxlib's nanobind extensions initialise aborts the process
        (SIGABRT, ``terminate called after throwing an instance of 'nanobind::python_error'``) or crashes it (SIGSEGV)
        before isojax can print its line: 2 of 60 SIGINTs swept over 0.1-0.7 s into a FAUST 5K match did."""
        raising, self._raising = self._raising, False
        try:
            yield
        finally:
            self._raising = raising
        self.check()

    def hold(self) -> None:
        """From now on signals are only noted (while cleaning up and reporting)."""
        self._raising = False

    def __exit__(self, *exc):
        for sig, old in self._old.items():
            try:
                signal.signal(sig, old)
            except (ValueError, OSError):
                pass
        sys.unraisablehook = self._hook
        return False


active_signals: list[Signals] = []


def checkpoint() -> None:
    """Stop here if a signal arrived during the current `main` call."""
    if active_signals:
        active_signals[-1].check()


class QuietPipe:
    """A text stream that goes quiet, without an error, once its reader has gone (``isojax match ... | head``).

    The file descriptor is then pointed at /dev/null, so Python's own flush at exit cannot fail either.
    """

    def __init__(self, stream):
        self._stream = stream
        self.gone = stream is None

    def write(self, text):
        if not self.gone:
            try:
                return self._stream.write(text)
            except BrokenPipeError:
                self._go()
        return len(text)

    def flush(self):
        if not self.gone:
            try:
                self._stream.flush()
            except BrokenPipeError:
                self._go()

    def _go(self):
        self.gone = True
        try:
            null = os.open(os.devnull, os.O_WRONLY)
            try:
                os.dup2(null, self._stream.fileno())
            finally:
                os.close(null)
        except (OSError, ValueError, AttributeError, io.UnsupportedOperation):
            pass

    def __getattr__(self, name):
        return getattr(self._stream, name)


#: Seconds a stage of ``isojax match`` runs before a progress line says what it is doing.
PROGRESS_DELAY = 2.0
_STAGE_LABELS = {
    "load": "loading and checking the meshes",
    "diameter": "maximum geodesic distance (Dijkstra)",
    "sampling": "sampling the base vertices",
    "base_geodesics": "geodesics between the bases (Dijkstra)",
    "spectral": "spectral embedding and sign flips",
    "assignment": "initial matching (Hungarian)",
    "greedy": "greedy refinement",
    "orientation": "orientation check",
    "hypotheses": "hypotheses at r and r/2 (spectral embedding, sign flips, Hungarian, greedy)",
    "spectra": "Laplace-Beltrami spectra",
    "vertex_refinement": "vertex-level refinement (Dijkstra)",
    "dense": "dense map (trilateration, local ZoomOut)",
    "choice": "choosing among the hypotheses",
    "exact": "exact-isometry check",
    "result": "the result",
    "ground_truth": "scoring against the ground truth",
}


class Progress:
    """Progress lines on stderr for the slow stages of a run: ``isojax: <stage>...`` once a stage has run for
    `PROGRESS_DELAY` seconds (from a timer thread, so it may come late while Dijkstra holds the GIL), then
    ``isojax: <stage>: done in T s``. Quick stages print nothing; so does a disabled one (``-q``)."""

    def __init__(self, enabled: bool):
        self.enabled = enabled
        self._lock = threading.Lock()
        self._started: dict[str, tuple[float, threading.Timer | None]] = {}
        self._announced: set[str] = set()

    def __call__(self, event: str, name: str) -> None:
        if not self.enabled:
            return
        if event == "start":
            timer = threading.Timer(PROGRESS_DELAY, self._announce, args=(name,))
            timer.daemon = True
            self._started[name] = (time.perf_counter(), timer)
            timer.start()
            return
        t0, timer = self._started.pop(name, (None, None))
        if timer is not None:
            timer.cancel()
        with self._lock:
            announced = name in self._announced
            self._announced.discard(name)
        if t0 is not None and event == "end" and (announced or time.perf_counter() - t0 >= PROGRESS_DELAY):
            print(f"isojax: {_STAGE_LABELS.get(name, name)}: done in {time.perf_counter() - t0:.1f} s",
                  file=sys.stderr, flush=True)

    def _announce(self, name: str) -> None:
        with self._lock:
            if name not in self._started:
                return
            self._announced.add(name)
        print(f"isojax: {_STAGE_LABELS.get(name, name)}...", file=sys.stderr, flush=True)

    def stop(self) -> None:
        for _, timer in self._started.values():
            if timer is not None:
                timer.cancel()
        self._started.clear()


_JAX_PLATFORM_VARS = ("JAX_PLATFORMS", "JAX_PLATFORM_NAME")


def check_jax_platform() -> None:
    chosen = [(v, os.environ[v]) for v in _JAX_PLATFORM_VARS if os.environ.get(v, "").strip()]
    if not chosen:
        return
    import jax

    try:
        jax.devices()
    except Exception as e:  # noqa: BLE001 - JAX raises RuntimeError, or a bare AssertionError for a missing plugin
        var, value = chosen[0]
        reason = one_line(e)[:160] or type(e).__name__
        raise CliError(f"{var}={value}: JAX cannot start that backend ({reason}); unset {var} or set it to cpu, or "
                       "install JAX for that device (e.g. pip install 'jax[cuda12]')") from None


def is_jax_backend_error(e: BaseException) -> bool:
    return isinstance(e, RuntimeError) and "Unable to initialize backend" in str(e)
