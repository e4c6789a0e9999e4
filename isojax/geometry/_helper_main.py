"""The helper process of `isojax.geometry.helper`: ``python -m isojax.geometry._helper_main READ_FD WRITE_FD``.

It imports NumPy and SciPy (never JAX), then answers tasks in the order they come (a thread reads them as they
arrive): each message is ``(task, args)``, each answer ``(True, value)`` or ``(False, message)``. It leaves when the
pipe it reads is closed (its parent closed it or exited). SIGINT is ignored: a Ctrl-C is the parent's to handle.
"""

from __future__ import annotations

import collections
import queue as q
import signal
import sys
import threading


def main(argv: list[str]) -> int:
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    from multiprocessing.connection import Connection

    import numpy as np
    import scipy.sparse
    from scipy.sparse import csgraph

    from .helper import GRAPHS
    from .laplacian import solve_spectrum

    graphs: collections.OrderedDict = collections.OrderedDict()

    def spectrum(data, indices, indptr, shape, mass, k, name):
        s = solve_spectrum(scipy.sparse.csr_matrix((data, indices, indptr), shape=shape), mass, k, name=name)
        return s.evals, s.evecs

    def dijkstra(token, arrays, sources, limit=np.inf):
        if arrays is not None:  # a new graph: kept, the least recently used beyond GRAPHS dropped (as the parent does)
            indptr, indices, data, n = arrays
            graphs[token] = scipy.sparse.csr_matrix((data, indices, indptr), shape=(n, n))
            while len(graphs) > GRAPHS:
                graphs.popitem(last=False)
        graphs.move_to_end(token)
        return csgraph.dijkstra(graphs[token], directed=True, indices=np.asarray(sources, dtype=np.int64),
                                limit=float(limit))

    tasks = {"spectrum": spectrum, "dijkstra": dijkstra, "ping": lambda: True}
    inbox, outbox = Connection(int(argv[0]), writable=False), Connection(int(argv[1]), readable=False)
    queue: q.SimpleQueue = q.SimpleQueue()

    def read() -> None:  # always reading: a parent sending a second task while the first runs is never blocked
        while True:
            try:
                queue.put(inbox.recv())
            except (EOFError, OSError):
                queue.put(None)
                return

    threading.Thread(target=read, daemon=True).start()
    try:
        outbox.send((True, "ready"))  # the parent waits for this before it waits for an answer
    except (OSError, ValueError):
        return 0
    while True:
        message = queue.get()
        if message is None:
            return 0
        task, args = message
        try:
            answer = (True, tasks[task](*args))
        except Exception as e:  # noqa: BLE001 - any failure goes back; the parent computes the result itself
            answer = (False, f"{type(e).__name__}: {e}")
        try:
            outbox.send(answer)
        except (OSError, ValueError):
            return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
