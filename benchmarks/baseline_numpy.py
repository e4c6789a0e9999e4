"""Plain NumPy/SciPy baseline of Sahillioglu & Yemez, "3D Shape Correspondence by Isometry-Driven Greedy
Optimization" (CVPR 2010).

This file is self-contained on purpose (it does not import isojax): it is the reference the JAX library is compared
against, for speed and for accuracy. It is written the "obvious" way a researcher would write it: Python loops where the
paper's pseudocode loops, numpy inside them, scipy for Dijkstra, the Hungarian assignment and nearest neighbours.

Steps (paper sections in brackets):

1. edge graph: symmetric scipy.sparse CSR matrix of edge lengths;
2. normalisation: maximum geodesic distance ("diameter") from an iterated double sweep (3 Dijkstra sweeps, the
   max distance seen); every distance is divided by it and the patch radius r is a fraction of it;
3. base vertices [Sec. 3]: pick an unmarked vertex, mark everything within geodesic r of it, repeat;
4. Dijkstra from every base -> |S| x |S| normalised base distance matrix, symmetrised;
5. spectral embedding [Sec. 4]: A = exp(-D^2 / (2 sigma^2)), K leading eigenvectors scaled by sqrt(eigenvalue);
6. sign flips [Sec. 4]: all 2^K sign patterns, L_p = sum_i min_j ||p * s_i - t_j||, keep the minimum;
7. initial correspondence [Sec. 5.1]: Hungarian assignment on the rectangular cost ||s_hat_i - t_hat_j||
   (rectangular = the paper's virtual vertices with infinite connector edges: the extra bases stay unmatched);
8. isometry-driven greedy optimisation [Sec. 5.2], exactly the pseudocode (voting + two replacement tests);
9. D_iso (Eq. 1) before and after.

Usage::

    python benchmarks/baseline_numpy.py SRC TGT [--radius R] [--sampling random|lowest] [--seed S] [--shuffle-target]
"""

from __future__ import annotations

import argparse
import itertools
import sys
import time

import numpy as np
import scipy.sparse as sp
import trimesh
from scipy.optimize import linear_sum_assignment
from scipy.sparse.csgraph import dijkstra
from scipy.spatial import cKDTree
from scipy.spatial.distance import cdist

__all__ = [
    "baseline_match",
    "edge_graph",
    "estimate_diameter",
    "sample_bases",
    "spectral_embedding",
    "best_sign_flip",
    "initial_assignment",
    "v_iso",
    "d_iso",
    "greedy",
    "main",
]

_EPS = 1e-12  # a replacement is accepted only if it improves the cost by more than this

TIMING_KEYS = ("graph", "diameter", "sampling", "base_rows", "embedding", "sign_flips", "assignment", "greedy", "total")


# ----------------------------------------------------------------------------------------------------------------------
# 1. geodesic graph
# ----------------------------------------------------------------------------------------------------------------------
def edge_graph(V: np.ndarray, F: np.ndarray) -> sp.csr_matrix:
    """Symmetric CSR matrix of edge lengths of the triangle mesh (V, F)."""
    mesh = trimesh.Trimesh(vertices=np.asarray(V, dtype=np.float64), faces=np.asarray(F, dtype=np.int64), process=False)
    e = np.asarray(mesh.edges_unique, dtype=np.int64)
    w = np.asarray(mesh.edges_unique_length, dtype=np.float64)
    nv = len(mesh.vertices)
    rows = np.concatenate([e[:, 0], e[:, 1]])
    cols = np.concatenate([e[:, 1], e[:, 0]])
    vals = np.concatenate([w, w])
    return sp.csr_matrix((vals, (rows, cols)), shape=(nv, nv))


# ----------------------------------------------------------------------------------------------------------------------
# 2. normalisation
# ----------------------------------------------------------------------------------------------------------------------
def estimate_diameter(G: sp.csr_matrix, sweeps: int = 3, start: int = 0) -> float:
    """Iterated double sweep: Dijkstra from `start`, jump to the farthest vertex, Dijkstra from it, ...

    `sweeps` Dijkstra runs in all; returns the largest distance seen (a lower bound of the true diameter).
    """
    v = int(start)
    best = 0.0
    for _ in range(sweeps):
        d = dijkstra(G, directed=True, indices=v)
        far = int(np.argmax(d))  # single connected component: every distance is finite
        best = max(best, float(d[far]))
        v = far
    return best


# ----------------------------------------------------------------------------------------------------------------------
# 3. base vertices
# ----------------------------------------------------------------------------------------------------------------------
def sample_bases(G: sp.csr_matrix, r_abs: float, sampling: str = "random", seed: int = 0) -> np.ndarray:
    """Base vertices (Sec. 3): pick an unmarked vertex, mark all vertices within geodesic `r_abs`, repeat.

    sampling="random": a seeded ``np.random.default_rng(seed).choice`` among the unmarked vertices;
    sampling="lowest": the lowest unmarked vertex index.
    """
    if sampling not in ("random", "lowest"):
        raise ValueError(f"sampling must be 'random' or 'lowest', got {sampling!r}")
    nv = G.shape[0]
    rng = np.random.default_rng(seed)
    marked = np.zeros(nv, dtype=bool)
    bases = []
    while not marked.all():
        unmarked = np.flatnonzero(~marked)
        b = int(rng.choice(unmarked)) if sampling == "random" else int(unmarked[0])
        d = dijkstra(G, directed=True, indices=b, limit=r_abs)
        marked |= d <= r_abs
        marked[b] = True
        bases.append(b)
    return np.asarray(bases, dtype=np.int64)


# ----------------------------------------------------------------------------------------------------------------------
# 5./6. spectral embedding and sign flips
# ----------------------------------------------------------------------------------------------------------------------
def spectral_embedding(D: np.ndarray, k: int = 6, sigma: float = 1.0) -> np.ndarray:
    """K leading eigenvectors of A = exp(-D^2/(2 sigma^2)), each scaled by sqrt(eigenvalue). Returns [n, K]."""
    A = np.exp(-(D**2) / (2.0 * sigma**2))
    w, U = np.linalg.eigh(A)  # ascending
    kk = min(k, len(w))
    idx = np.argsort(w)[::-1][:kk]
    return U[:, idx] * np.sqrt(np.maximum(w[idx], 0.0))[None, :]


def best_sign_flip(S: np.ndarray, T: np.ndarray) -> tuple[np.ndarray, float]:
    """Try all 2^K sign patterns p on the source embedding; L_p = sum_i min_j ||p*s_i - t_j||. Returns (p, L_min)."""
    K = S.shape[1]
    tree = cKDTree(T)
    best_p, best_L = None, np.inf
    for p in itertools.product((1.0, -1.0), repeat=K):
        p = np.asarray(p)
        dist, _ = tree.query(S * p[None, :], k=1)
        L = float(dist.sum())
        if L < best_L:
            best_p, best_L = p, L
    return best_p, best_L


# ----------------------------------------------------------------------------------------------------------------------
# 7. initial correspondence
# ----------------------------------------------------------------------------------------------------------------------
def initial_assignment(S_hat: np.ndarray, T_hat: np.ndarray) -> np.ndarray:
    """Hungarian assignment on c_ij = ||s_hat_i - t_hat_j|| (rectangular). perm[i] = index into T, -1 = unmatched."""
    C = cdist(S_hat, T_hat)
    rows, cols = linear_sum_assignment(C)
    perm = np.full(len(S_hat), -1, dtype=np.int64)
    perm[rows] = cols
    return perm


# ----------------------------------------------------------------------------------------------------------------------
# 8./9. isometry costs and the greedy optimisation
# ----------------------------------------------------------------------------------------------------------------------
def v_iso(i: int, k: int, perm: np.ndarray, D_src: np.ndarray, D_tgt: np.ndarray) -> float:
    """Eq. 2: v_iso(s_i | t_k) = 1/|M| sum_{j != i matched} |d(s_i, s_j) - d(t_k, t_perm[j])|."""
    matched = perm >= 0
    matched_others = matched.copy()
    matched_others[i] = False
    js = np.flatnonzero(matched_others)
    nM = int(matched.sum()) if matched[i] else int(matched.sum()) + 1  # |M| with s_i matched (to t_k)
    return float(np.abs(D_src[i, js] - D_tgt[k, perm[js]]).sum()) / nM


def d_iso(perm: np.ndarray, D_src: np.ndarray, D_tgt: np.ndarray) -> float:
    """Eq. 1: mean over matched i of v_iso(s_i | t_perm[i])."""
    M = np.flatnonzero(perm >= 0)
    if len(M) == 0:
        return 0.0
    P = perm[M]
    E = np.abs(D_src[np.ix_(M, M)] - D_tgt[np.ix_(P, P)])
    return float(E.sum()) / (len(M) ** 2)


def neighbours(D: np.ndarray, r: float) -> list[np.ndarray]:
    """Base neighbours eta(b): the other bases within geodesic distance 2r (patches of radius r touch)."""
    n = len(D)
    return [np.flatnonzero((D[b] <= 2.0 * r) & (np.arange(n) != b)) for b in range(n)]


def greedy(
    perm0: np.ndarray, D_src: np.ndarray, D_tgt: np.ndarray, r: float, *, max_sweeps: int = 20, debug: bool = False
) -> tuple[np.ndarray, int, int]:
    """Isometry-driven greedy optimisation (Sec. 5.2). Returns (perm, sweeps, n_replacements).

    For each matched source base s_i in index order, with current match t_j:
      * Voting: V = multiset of eta(t_r) over the current matches t_r of the neighbours s_p in eta(s_i);
        t_c = most voted target base, ties broken by the lowest v_iso(s_i | t_c) (= the minimum D_iso), then index;
      * if v_iso(s_i|t_c) < v_iso(s_i|t_j): (s_i, t_c) replaces (s_i, t_j); then s_i^+ = the first other source
        matched to t_c (if any): if v_iso(s_i^+|t_j) < v_iso(s_i^+|t_c), (s_i^+, t_j) replaces (s_i^+, t_c).
    Sweeps repeat until D_iso no longer improves (at most max_sweeps). Every accepted replacement lowers D_iso, so the
    greedy never increases it (asserted after each sweep; after every replacement with debug=True).
    """
    perm = perm0.copy()
    n, m = D_src.shape[0], D_tgt.shape[0]
    eta_s = neighbours(D_src, r)
    eta_t = neighbours(D_tgt, r)
    cost = d_iso(perm, D_src, D_tgt)
    sweeps = 0
    n_repl = 0
    for _ in range(max_sweeps):
        sweeps += 1
        cost_before = cost
        for i in range(n):
            tj = int(perm[i])
            if tj < 0:
                continue
            # --- Voting ---
            votes = np.zeros(m, dtype=np.int64)
            for p in eta_s[i]:
                tr = perm[p]
                if tr >= 0:
                    votes[eta_t[tr]] += 1  # eta_t[tr] has distinct entries
            vmax = votes.max()
            if vmax == 0:
                continue
            cands = np.flatnonzero(votes == vmax)
            if len(cands) == 1:
                tc = int(cands[0])
                v_c = v_iso(i, tc, perm, D_src, D_tgt)
            else:
                vals = [v_iso(i, int(c), perm, D_src, D_tgt) for c in cands]
                a = int(np.argmin(vals))
                tc, v_c = int(cands[a]), vals[a]
            if tc == tj:
                continue
            v_j = v_iso(i, tj, perm, D_src, D_tgt)
            if v_c < v_j - _EPS:
                perm[i] = tc
                n_repl += 1
                if debug:
                    c_new = d_iso(perm, D_src, D_tgt)
                    assert c_new < cost + 1e-12, (cost, c_new)
                    cost = c_new
                # s_i^+ = the (first) other source currently matched to t_c
                others = np.flatnonzero(perm == tc)
                others = others[others != i]
                if len(others):
                    ip = int(others[0])
                    if v_iso(ip, tj, perm, D_src, D_tgt) < v_iso(ip, tc, perm, D_src, D_tgt) - _EPS:
                        perm[ip] = tj
                        n_repl += 1
                        if debug:
                            c_new = d_iso(perm, D_src, D_tgt)
                            assert c_new < cost + 1e-12, (cost, c_new)
                            cost = c_new
        cost = d_iso(perm, D_src, D_tgt)
        assert cost <= cost_before + 1e-12, f"greedy increased D_iso: {cost_before} -> {cost}"
        if not cost < cost_before - _EPS:
            break
    return perm, sweeps, n_repl


# ----------------------------------------------------------------------------------------------------------------------
# the whole pipeline
# ----------------------------------------------------------------------------------------------------------------------
def baseline_match(
    V_src, F_src, V_tgt, F_tgt, *, radius=0.1, sampling="random", seed=0, k=6, sigma=1.0, max_sweeps=20, debug=False
) -> dict:
    """Run the paper's pipeline on (V_src, F_src) -> (V_tgt, F_tgt). See the module docstring for the steps.

    Distances in the result are normalised by each shape's estimated diameter (D_src, D_tgt, tgt_rows, d_iso*).
    Each shape draws its base vertices from its own ``np.random.default_rng(seed)``.
    """
    timings = dict.fromkeys(TIMING_KEYS, 0.0)
    t_all = time.perf_counter()

    t = time.perf_counter()
    G_s = edge_graph(V_src, F_src)
    G_t = edge_graph(V_tgt, F_tgt)
    timings["graph"] = time.perf_counter() - t

    t = time.perf_counter()
    diam_s = estimate_diameter(G_s)
    diam_t = estimate_diameter(G_t)
    timings["diameter"] = time.perf_counter() - t

    t = time.perf_counter()
    src_bases = sample_bases(G_s, radius * diam_s, sampling, seed)
    tgt_bases = sample_bases(G_t, radius * diam_t, sampling, seed)
    timings["sampling"] = time.perf_counter() - t

    t = time.perf_counter()
    src_rows = dijkstra(G_s, directed=True, indices=src_bases) / diam_s
    tgt_rows = dijkstra(G_t, directed=True, indices=tgt_bases) / diam_t
    D_src = src_rows[:, src_bases]
    D_tgt = tgt_rows[:, tgt_bases]
    D_src = 0.5 * (D_src + D_src.T)
    D_tgt = 0.5 * (D_tgt + D_tgt.T)
    timings["base_rows"] = time.perf_counter() - t

    t = time.perf_counter()
    S_emb = spectral_embedding(D_src, k, sigma)
    T_emb = spectral_embedding(D_tgt, k, sigma)
    timings["embedding"] = time.perf_counter() - t

    t = time.perf_counter()
    signs, L_min = best_sign_flip(S_emb, T_emb)
    S_hat = S_emb * signs[None, :]
    timings["sign_flips"] = time.perf_counter() - t

    t = time.perf_counter()
    perm0 = initial_assignment(S_hat, T_emb)
    timings["assignment"] = time.perf_counter() - t

    t = time.perf_counter()
    d0 = d_iso(perm0, D_src, D_tgt)
    perm, sweeps, n_repl = greedy(perm0, D_src, D_tgt, radius, max_sweeps=max_sweeps, debug=debug)
    d1 = d_iso(perm, D_src, D_tgt)
    timings["greedy"] = time.perf_counter() - t
    assert d1 <= d0 + 1e-12, (d0, d1)

    timings["total"] = time.perf_counter() - t_all
    return {
        "src_bases": src_bases,
        "tgt_bases": tgt_bases,
        "perm0": perm0,
        "perm": perm,
        "D_src": D_src,
        "D_tgt": D_tgt,
        "d_iso0": d0,
        "d_iso": d1,
        "sweeps": sweeps,
        "n_replacements": n_repl,
        "signs": signs,
        "L_min": L_min,
        "diam_src": diam_s,
        "diam_tgt": diam_t,
        "timings": timings,
        "tgt_rows": tgt_rows,
    }


# ----------------------------------------------------------------------------------------------------------------------
# scoring and CLI
# ----------------------------------------------------------------------------------------------------------------------
def v_iso_all(perm: np.ndarray, D_src: np.ndarray, D_tgt: np.ndarray) -> np.ndarray:
    """v_iso(s_i | perm[i]) for every matched i (NaN for unmatched)."""
    out = np.full(len(perm), np.nan)
    for i in np.flatnonzero(perm >= 0):
        out[i] = v_iso(int(i), int(perm[i]), perm, D_src, D_tgt)
    return out


def ground_truth_scores(res: dict, gt: np.ndarray, perm: np.ndarray) -> dict:
    """Eq. 3/4 with gt[v] = true target vertex of source vertex v. Normalised units (not divided by r)."""
    M = np.flatnonzero(perm >= 0)
    true_img = gt[res["src_bases"][M]]
    rows = res["tgt_rows"]
    err = rows[perm[M], true_img]
    floor = rows[:, true_img].min(axis=0)
    return {"D_ground": float(err.mean()), "v_ground_max": float(err.max()), "floor": float(floor.mean())}


def shuffle_mesh(V: np.ndarray, F: np.ndarray, seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Seeded random vertex permutation. New vertex a is old vertex order[a]; returns (V_new, F_new, inv) with
    inv[old] = new."""
    nv = len(V)
    order = np.random.default_rng(seed).permutation(nv)
    inv = np.empty(nv, dtype=np.int64)
    inv[order] = np.arange(nv)
    return V[order], inv[F], inv


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("src")
    ap.add_argument("tgt")
    ap.add_argument("--radius", type=float, default=0.1)
    ap.add_argument("--sampling", choices=("random", "lowest"), default="random")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--k", type=int, default=6)
    ap.add_argument("--sigma", type=float, default=1.0)
    ap.add_argument("--max-sweeps", type=int, default=20)
    ap.add_argument("--shuffle-target", action="store_true", help="seeded random permutation of the target vertices")
    ap.add_argument("--shuffle-seed", type=int, default=12345)
    ap.add_argument("--debug", action="store_true", help="check D_iso after every accepted replacement")
    a = ap.parse_args(argv)

    ms = trimesh.load(a.src, process=False)
    mt = trimesh.load(a.tgt, process=False)
    Vs, Fs = np.asarray(ms.vertices, np.float64), np.asarray(ms.faces, np.int64)
    Vt, Ft = np.asarray(mt.vertices, np.float64), np.asarray(mt.faces, np.int64)
    gt = None
    if len(Vs) == len(Vt) and Fs.shape == Ft.shape and np.array_equal(Fs, Ft):
        gt = np.arange(len(Vt))
    if a.shuffle_target:
        Vt, Ft, inv = shuffle_mesh(Vt, Ft, a.shuffle_seed)
        if gt is not None:
            gt = inv[gt]

    res = baseline_match(
        Vs,
        Fs,
        Vt,
        Ft,
        radius=a.radius,
        sampling=a.sampling,
        seed=a.seed,
        k=a.k,
        sigma=a.sigma,
        max_sweeps=a.max_sweeps,
        debug=a.debug,
    )
    r = a.radius
    n, m = len(res["src_bases"]), len(res["tgt_bases"])
    print(f"src {a.src}: {len(Vs)} V, diam {res['diam_src']:.6g}, {n} bases")
    print(
        f"tgt {a.tgt}: {len(Vt)} V, diam {res['diam_tgt']:.6g}, {m} bases" + (" (shuffled)" if a.shuffle_target else "")
    )
    print(f"r = {r}, sampling = {a.sampling}, seed = {a.seed}, K = {a.k}, sigma = {a.sigma}")
    print("timings [s]:")
    for key in TIMING_KEYS:
        print(f"  {key:<11s} {res['timings'][key]:8.3f}")
    vi0 = v_iso_all(res["perm0"], res["D_src"], res["D_tgt"])
    vi1 = v_iso_all(res["perm"], res["D_src"], res["D_tgt"])
    print(f"sign pattern {res['signs'].astype(int).tolist()}, L = {res['L_min']:.6g}")
    print(
        f"matched {int((res['perm'] >= 0).sum())} / {n}; greedy: {res['sweeps']} sweeps, "
        f"{res['n_replacements']} replacements"
    )
    print(f"D_iso initial {res['d_iso0'] / r:.4f} r (worst v_iso {np.nanmax(vi0) / r:.4f} r)")
    print(f"D_iso final   {res['d_iso'] / r:.4f} r (worst v_iso {np.nanmax(vi1) / r:.4f} r)")
    if gt is not None:
        g0 = ground_truth_scores(res, gt, res["perm0"])
        g1 = ground_truth_scores(res, gt, res["perm"])
        print(f"D_ground initial {g0['D_ground'] / r:.4f} r (worst {g0['v_ground_max'] / r:.4f} r)")
        print(f"D_ground final   {g1['D_ground'] / r:.4f} r (worst {g1['v_ground_max'] / r:.4f} r)")
        print(f"D_ground floor   {g1['floor'] / r:.4f} r (mean distance, true image to nearest target base)")
    else:
        print("no ground truth (different vertex counts or faces)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
