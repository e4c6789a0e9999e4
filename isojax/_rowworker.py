"""A helper process that runs scipy's Dijkstra for the parent (see `isojax.geodesics`); a plain script, not a module.

scipy.sparse.csgraph.dijkstra holds the GIL, so threads cannot run two at once; a second process can. This file is run
as ``python _rowworker.py`` so that it imports only NumPy and SciPy (importing the isojax package would import JAX).
It reads pickled requests on stdin and writes pickled replies on stdout:

    ("graph", key, indptr, indices, data, n)  -> nothing (the graph is kept under key)
    ("rows", id, key, sources)                 -> (id, [len(sources), n] float64 rows, or an exception)
    ("drop", key)                              -> nothing
    ("read", id, path)                         -> (id, (V, F) arrays of a plain triangle mesh file, or None)

Every reply carries its request's id, so the parent can never take one reply for another.
"""

import pickle
import sys

import numpy as np
import scipy.sparse
from scipy.sparse import csgraph


def main() -> None:
    inp, out = sys.stdin.buffer, sys.stdout.buffer
    graphs = {}
    try:  # before "ready", so a ready helper answers a file request without a 0.4 s import first
        import trimesh
    except ImportError:
        trimesh = None
    pickle.dump("ready", out, protocol=pickle.HIGHEST_PROTOCOL)
    out.flush()
    while True:
        try:
            msg = pickle.load(inp)
        except EOFError:
            return
        kind = msg[0]
        if kind == "graph":
            _, key, indptr, indices, data, n = msg
            graphs[key] = scipy.sparse.csr_matrix((data, indices, indptr), shape=(n, n))
        elif kind == "drop":
            graphs.pop(msg[1], None)
        elif kind == "read":
            _, rid, path = msg
            reply = None
            try:
                m = trimesh.load(path, process=False, maintain_order=True)
                if isinstance(m, trimesh.Trimesh) and len(m.faces):
                    reply = (np.asarray(m.vertices, dtype=np.float64), np.asarray(m.faces, dtype=np.int64))
            except Exception:  # the parent loads the file itself and reports the problem
                reply = None
            pickle.dump((rid, reply), out, protocol=pickle.HIGHEST_PROTOCOL)
            out.flush()
        elif kind == "rows":
            _, rid, key, sources = msg
            try:
                reply = csgraph.dijkstra(graphs[key], directed=True, indices=np.asarray(sources, dtype=np.int64))
            except Exception as e:  # reported to the parent, which then computes the rows itself
                reply = e
            pickle.dump((rid, reply), out, protocol=pickle.HIGHEST_PROTOCOL)
            out.flush()


if __name__ == "__main__":
    main()
