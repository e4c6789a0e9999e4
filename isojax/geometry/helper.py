"""A second process for a match's NumPy/SciPy work, so that two cores work on one pair.

scipy's Dijkstra and ARPACK hold the GIL, so threads cannot overlap them with each other or with JAX; a process can.
Where this process may use two cores or more, the first call of `get` starts one helper process for the whole session
(``python -m isojax.geometry._helper_main``, which imports NumPy and SciPy only, never JAX). It solves the pair's
Laplace-Beltrami spectra while this process finds the hypotheses (`spectra_later`), and takes half of a large batch of
Dijkstra rows when it has nothing else to do (`isojax.geometry.geodesics.MeshGeodesics`). What it returns is what this
process would have computed, bit for bit (the same SciPy calls; spectra on one BLAS thread in every process), so a
match does not depend on whether a helper ran: where it cannot start or dies, this process does the work itself.

The helper is a plain subprocess (not `multiprocessing`), so a user's script needs no ``if __name__ == "__main__":``
guard; it runs in its own session (a Ctrl-C in the terminal reaches this process only), ignores SIGINT, and leaves
when this process closes the pipe to it or exits. ``ISOJAX_HELPER=0`` turns it off; so does a process confined to one
core (`isojax.match_many`'s pinned workers).
"""

from __future__ import annotations

import atexit
import collections
import concurrent.futures
import os
import queue
import subprocess
import sys
import threading
import time
import weakref
from multiprocessing.connection import Connection
from pathlib import Path

import numpy as np

__all__ = ["Helper", "HelperError", "enabled", "get", "start", "shutdown", "spectra_later", "GRAPHS"]

ENV = "ISOJAX_HELPER"

#: Seconds a new helper has to say it runs before this process gives up on it and works alone.
READY_SECONDS = 30.0

#: Edge graphs the helper keeps (the least recently used is dropped; this process mirrors its choice).
GRAPHS = 8


class HelperError(RuntimeError):
    """The helper process is gone (or never started): the caller computes the result itself."""


def enabled() -> bool:
    """Whether this process may use a helper: ``ISOJAX_HELPER`` is not 0 and the process may run on two cores."""
    if os.environ.get(ENV, "").strip().lower() in ("0", "off", "false", "no"):
        return False
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
    return cores >= 2


class Helper:
    """One helper process and the pipes to it; `submit` returns a `concurrent.futures.Future` per task. A reader thread
    resolves the futures in the order the helper answers (the order they were sent)."""

    def __init__(self):
        to_child, from_parent = os.pipe()[::-1]  # (write end, read end)
        from_child, to_parent = os.pipe()
        root = str(Path(__file__).resolve().parents[2])  # where this isojax is imported from
        env = dict(os.environ, OPENBLAS_NUM_THREADS="1", OMP_NUM_THREADS="1", MKL_NUM_THREADS="1",
                   PYTHONPATH=os.pathsep.join([root, *filter(None, [os.environ.get("PYTHONPATH")])]))
        try:
            self.proc = subprocess.Popen(
                [sys.executable, "-m", "isojax.geometry._helper_main", str(from_parent), str(to_parent)],
                pass_fds=(from_parent, to_parent), stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                stderr=subprocess.DEVNULL, start_new_session=True, env=env)
        finally:
            os.close(from_parent)
            os.close(to_parent)
        self._started = time.monotonic()
        self._out = Connection(to_child, readable=False)
        self._in = Connection(from_child, writable=False)
        self._lock = threading.RLock()  # a graph's token and its message are sent under one hold
        self._pending: collections.deque[concurrent.futures.Future] = collections.deque()
        self._graphs: collections.OrderedDict[int, None] = collections.OrderedDict()  # what the helper holds
        self._tokens: dict[int, tuple] = {}  # id(graph) -> (weak reference to it, its token)
        self._next_token = 0
        self._outbox: queue.SimpleQueue = queue.SimpleQueue()  # sent by a thread: a caller never waits on the pipe
        self.alive = True
        self.ready = threading.Event()  # the helper said it runs (its first message)
        threading.Thread(target=self._read, name="isojax-helper-reader", daemon=True).start()
        threading.Thread(target=self._write, name="isojax-helper-writer", daemon=True).start()

    @property
    def idle(self) -> bool:
        """Alive, with no task queued or running."""
        return self.alive and not self._pending

    def submit(self, task: str, *args) -> concurrent.futures.Future:
        """Send ``task(*args)`` (a name in ``_helper_main.TASKS``); a dead helper gives a future that raises
        `HelperError`."""
        fut: concurrent.futures.Future = concurrent.futures.Future()
        with self._lock:
            if not self.alive:
                fut.set_exception(HelperError("the helper process is not running"))
                return fut
            self._pending.append(fut)
            self._outbox.put((task, args))
        return fut

    def spectrum(self, L, mass: np.ndarray, k: int, name: str) -> concurrent.futures.Future:
        """`isojax.geometry.laplacian.solve_spectrum` in the helper: a future of ``(evals, evecs)``."""
        L = L.tocsr()
        return self.submit("spectrum", L.data, L.indices, L.indptr, L.shape, mass, k, name)

    def dijkstra(self, graph, sources: np.ndarray, limit: float = np.inf) -> concurrent.futures.Future:
        """Dijkstra rows from ``sources`` on a csr edge ``graph`` (cut off at ``limit``, scipy's): a future of
        ``[s, nv]`` float64. The graph crosses the pipe once; the helper keeps the `GRAPHS` most recently used."""
        with self._lock:
            known = self._tokens.get(id(graph))  # (weak reference, token): scipy's sparse matrices are unhashable
            if known is not None and known[0]() is graph:
                token = known[1]
            else:
                token, self._next_token = self._next_token, self._next_token + 1
                for key in [key for key, (ref, _) in self._tokens.items() if ref() is None]:
                    del self._tokens[key]  # graphs collected since (their ids may come back)
                try:
                    self._tokens[id(graph)] = (weakref.ref(graph), token)
                except TypeError:  # not weakly referenceable: sent each time
                    pass
            if token in self._graphs:
                self._graphs.move_to_end(token)
                arrays = None
            else:  # the helper adds it and drops its least recently used beyond GRAPHS, as here
                self._graphs[token] = None
                while len(self._graphs) > GRAPHS:
                    self._graphs.popitem(last=False)
                arrays = (graph.indptr, graph.indices, graph.data, graph.shape[0])
            return self.submit("dijkstra", token, arrays, np.asarray(sources, dtype=np.int64), float(limit))

    def _write(self) -> None:
        while True:
            message = self._outbox.get()
            if message is None:
                return
            try:
                self._out.send(message)
            except (OSError, ValueError) as e:  # a broken pipe: the helper died (or the pipe was closed)
                with self._lock:
                    self._fail(e)
                return

    def result(self, fut: concurrent.futures.Future):
        """``fut.result()``, or `HelperError` if the helper has not said it runs within `READY_SECONDS` of its start
        (``sys.executable`` that is no Python interpreter, e.g. an application embedding one: it is stopped)."""
        if not self.ready.wait(max(READY_SECONDS - (time.monotonic() - self._started), 0.0)):
            with self._lock:
                self._fail("it did not start")
            self.close()
        return fut.result()

    def _read(self) -> None:
        while True:
            try:
                ok, value = self._in.recv()
            except (EOFError, OSError) as e:
                with self._lock:
                    self._fail(e)
                return
            if not self.ready.is_set():  # the helper's first message says it runs
                self.ready.set()
                continue
            with self._lock:
                fut = self._pending.popleft() if self._pending else None
            if fut is None:
                continue
            if ok:
                fut.set_result(value)
            else:
                fut.set_exception(HelperError(f"the helper failed: {value}"))

    def _fail(self, why) -> None:  # with the lock held
        self.alive = False
        while self._pending:
            fut = self._pending.popleft()
            if not fut.done():
                fut.set_exception(HelperError(f"the helper process stopped ({why!r})"))

    def close(self) -> None:
        """Stop the helper (a task it is running is abandoned; its future raises `HelperError`)."""
        with self._lock:
            was = self.alive
            self.alive = False
        self._outbox.put(None)
        for c in (self._out, self._in):
            try:
                c.close()
            except OSError:
                pass
        if was or self.proc.poll() is None:
            try:
                self.proc.kill()
                self.proc.wait(timeout=2.0)
            except (OSError, subprocess.TimeoutExpired):  # pragma: no cover - already gone, or unkillable
                pass


_HELPER: Helper | None = None
_FAILED = False
_START_LOCK = threading.Lock()


def start() -> None:
    """Start this process's helper now if it may have one (the CLI calls it before importing JAX, so the helper's
    own start overlaps JAX's). Never raises."""
    get()


def get() -> Helper | None:
    """This process's helper, started on first call; None where `enabled` says no or the helper cannot run."""
    global _HELPER, _FAILED
    if _FAILED or not enabled():
        return None
    h = _HELPER
    if h is not None and h.alive:
        return h
    with _START_LOCK:
        if _HELPER is not None and _HELPER.alive:
            return _HELPER
        if _HELPER is not None:  # it died: this process works alone from now on
            _HELPER.close()
            _HELPER, _FAILED = None, True
            return None
        try:
            _HELPER = Helper()
        except OSError:
            _FAILED = True
            return None
        return _HELPER


def shutdown() -> None:
    """Stop this process's helper if one runs (a later `get` starts a new one)."""
    global _HELPER
    with _START_LOCK:
        if _HELPER is not None:
            _HELPER.close()
            _HELPER = None


def _after_fork_in_child() -> None:
    """A forked child has the parent's pipes but none of its threads: it forgets the parent's helper (closing its
    copies of the pipes, so the helper still sees end-of-file when the parent leaves) and may start its own."""
    global _HELPER, _FAILED, _START_LOCK
    h, _HELPER, _FAILED, _START_LOCK = _HELPER, None, False, threading.Lock()
    if h is not None:
        h.alive = False
        for c in (h._out, h._in):
            try:
                c.close()
            except OSError:
                pass


atexit.register(shutdown)
if hasattr(os, "register_at_fork"):
    os.register_at_fork(after_in_child=_after_fork_in_child)


def spectra_later(meshes, k: int):
    """Start solving the ``k``-eigenpair spectra of ``meshes`` in the helper; returns a function that gives them
    (`isojax.geometry.laplacian.spectrum` of each, in order). Spectra this process already has are not sent; without
    a helper, or if it fails, the function solves them here. Each spectrum is remembered for its mesh."""
    from .laplacian import Spectrum, known_spectrum, remember_spectrum, spectrum, spectrum_problem

    h = get()
    futures = {}
    for m in meshes:
        if id(m) in futures or known_spectrum(m, k) is not None or h is None:
            continue
        L, mass, kk = spectrum_problem(m, k)
        futures[id(m)] = (h.spectrum(L, mass, kk, m.name), mass)

    def result() -> list[Spectrum]:
        for m in meshes:
            if id(m) in futures and known_spectrum(m, k) is None:
                fut, mass = futures[id(m)]
                try:
                    evals, evecs = h.result(fut)
                except HelperError:
                    continue  # solved here below
                remember_spectrum(m, k, Spectrum(evals, evecs, mass))
        return [spectrum(m, k) for m in meshes]

    return result
