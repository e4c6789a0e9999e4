"""Helper processes for the NumPy/SciPy side: Dijkstra rows and mesh-file parsing beside the main process.

scipy's Dijkstra and trimesh's parsers hold the GIL, so threads cannot overlap them; processes can. The helpers run
``_rowworker.py`` as a script, so they import NumPy and SciPy (and trimesh, for a file) but never JAX. Nothing waits
on a helper that is still starting, and any failure turns the pool off: results never depend on it.
"""

from __future__ import annotations

import atexit
import itertools
import os
import pickle
import select
import subprocess
import sys
import threading

import numpy as np
from scipy.sparse import csgraph

__all__ = ["POOL", "dijkstra_workers", "start_helpers"]

_WORKER_SCRIPT = os.path.join(os.path.dirname(os.path.abspath(__file__)), "_rowworker.py")


def _default_workers() -> int:
    env = os.environ.get("ISOJAX_DIJKSTRA_WORKERS")
    if env is not None:
        return max(0, int(env))
    try:
        cpus = len(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        cpus = os.cpu_count() or 1
    return max(0, min(cpus - 1, 3))


class _WorkerPool:
    """Helper processes that compute Dijkstra rows (and parse mesh files) beside the main one.

    Started lazily, shared by every `MeshGeodesics`, stopped at exit. A worker is used only once it has reported
    ready, so nothing ever waits on a starting process; any failure turns the pool off and the rows are computed
    here instead, so results never depend on it.
    """

    def __init__(self):
        self.n = _default_workers()
        self.procs: list[subprocess.Popen] = []
        self.ready: list[bool] = []
        self.graphs: list[set] = []
        self.lock = threading.Lock()
        self.broken = False
        self.ids = itertools.count()

    def start(self) -> None:
        with self.lock:
            if self.procs or self.broken or self.n == 0:
                return
            try:
                for _ in range(self.n):
                    self.procs.append(subprocess.Popen([sys.executable, "-u", _WORKER_SCRIPT], stdin=subprocess.PIPE,
                                                       stdout=subprocess.PIPE, stderr=subprocess.DEVNULL))
                    self.ready.append(False)
                    self.graphs.append(set())
            except OSError:
                self.broken = True
            atexit.register(self.stop)

    def available(self) -> list[int]:
        """Workers that are up, polling (without waiting) for the ready signal of those starting."""
        if self.broken:
            return []
        out = []
        for w, p in enumerate(self.procs):
            if not self.ready[w]:
                if p.poll() is not None or not select.select([p.stdout], [], [], 0)[0]:
                    continue
                try:
                    self.ready[w] = pickle.load(p.stdout) == "ready"
                except Exception:
                    self.ready[w] = False
            if self.ready[w]:
                out.append(w)
        return out

    def wait_ready(self, timeout: float = 10.0) -> int:
        """Start the helpers if needed and wait (at most ``timeout`` s) until they are all up; returns how many are."""
        import time

        self.start()
        deadline = time.perf_counter() + timeout
        while len(self.available()) < len(self.procs) and not self.broken and time.perf_counter() < deadline:
            time.sleep(0.02)
        return len(self.available())

    def compute(self, key, graph, chunks: list[np.ndarray]) -> list[np.ndarray]:
        """Rows for each chunk of sources: the first here, the others on workers; ``len(chunks) - 1`` workers."""
        with self.lock:
            sent = []
            try:
                for w, chunk in zip(self.available(), chunks[1:], strict=False):
                    p = self.procs[w]
                    if key not in self.graphs[w]:
                        pickle.dump(("graph", key, graph.indptr, graph.indices, graph.data, graph.shape[0]), p.stdin,
                                    protocol=pickle.HIGHEST_PROTOCOL)
                        self.graphs[w].add(key)
                    rid = next(self.ids)
                    pickle.dump(("rows", rid, key, chunk), p.stdin, protocol=pickle.HIGHEST_PROTOCOL)
                    p.stdin.flush()
                    sent.append((w, rid))
            except Exception:
                self._break()
            out = [csgraph.dijkstra(graph, directed=True, indices=chunks[0])]
            for (w, rid), chunk in zip(sent, chunks[1:], strict=False):
                reply = self._reply(w, rid)
                if not isinstance(reply, np.ndarray) or reply.shape != (len(chunk), graph.shape[0]):
                    reply = csgraph.dijkstra(graph, directed=True, indices=chunk)
                out.append(reply)
            for chunk in chunks[1 + len(sent) :]:
                out.append(csgraph.dijkstra(graph, directed=True, indices=chunk))
            return out

    def read_files(self, paths: list[str]) -> list:
        """Start parsing files on ready helpers; returns a function that gives each file's ``(V, F)`` (or None:
        not read there, a problem the caller's own loader will report). Call it before any other request."""
        with self.lock:
            sent = []
            try:
                for w, path in zip(self.available(), paths, strict=False):
                    rid = next(self.ids)
                    pickle.dump(("read", rid, os.fspath(path)), self.procs[w].stdin, protocol=pickle.HIGHEST_PROTOCOL)
                    self.procs[w].stdin.flush()
                    sent.append((w, rid))
            except Exception:
                self._break()

        def results():
            with self.lock:
                out = [self._reply(w, rid) for w, rid in sent]
                sent.clear()  # a second call reads nothing more
            return [r if isinstance(r, tuple) else None for r in out] + [None] * (len(paths) - len(out))

        return results

    def _reply(self, w: int, rid: int):
        """The reply to request ``rid`` from worker ``w``, or None (and the pool off) if it is not that."""
        if self.broken:
            return None
        try:
            got, reply = pickle.load(self.procs[w].stdout)
        except Exception:
            self._break()
            return None
        if got != rid:
            self._break()
            return None
        return reply

    def forget(self, key) -> None:
        with self.lock:
            for w, p in enumerate(self.procs):
                if key in self.graphs[w] and not self.broken:
                    try:
                        pickle.dump(("drop", key), p.stdin, protocol=pickle.HIGHEST_PROTOCOL)
                        p.stdin.flush()
                    except Exception:
                        self._break()
                self.graphs[w].discard(key)

    def _break(self) -> None:
        self.broken = True
        self.stop()

    def stop(self) -> None:
        for p in self.procs:
            try:
                p.stdin.close()
                p.terminate()
                p.wait(timeout=1)
            except Exception:
                pass
        self.procs, self.ready, self.graphs = [], [], []


POOL = _WorkerPool()


def dijkstra_workers() -> int:
    """How many helper processes `MeshGeodesics.rows` may use (0: none). Set ``ISOJAX_DIJKSTRA_WORKERS`` to change
    it; the default is the available CPUs minus one, at most 3."""
    return POOL.n




def start_helpers(wait: float = 0.0) -> int:
    """Start the helper processes now (they start by themselves after the first `isojax.match`) and wait up to
    ``wait`` seconds for them to be up; returns how many are up. Benchmarks call it as part of the warm-up."""
    return POOL.wait_ready(wait) if wait > 0 else (POOL.start() or len(POOL.available()))
