"""Peer methods, run on the same inputs as isojax for comparison: Gromov-Wasserstein (POT, OTT-JAX) and ZoomOut
(pyFM).

Each takes what `match` already computed (the normalised base distance matrices, the bases, the meshes) and hands back
a `PeerResult` whose ``perm`` has the meaning of `MatchResult.perm`, so the one scorer
(`isojax.eval.metrics.score_map`) scores it exactly as it scores isojax. POT and pyFM are optional
(``pip install "isojax[peers]"``) and imported only when a peer runs.
"""

from __future__ import annotations

import functools
import importlib
import time
import warnings
from typing import NamedTuple

import numpy as np
from scipy.optimize import linear_sum_assignment

from ..errors import ConfigError
from ..stages.assignment import linear_assignment

__all__ = ["PeerResult", "gromov_wasserstein", "entropic_gromov_wasserstein", "ott_gromov_wasserstein", "zoomout",
           "PEERS", "run_peer"]

_INSTALL = 'pip install "isojax[peers]"'


class PeerResult(NamedTuple):
    """One peer's base-to-base map.

    Attributes:
      perm: ``[n]`` int64, matched target base (index into the target bases) of each source base, -1 for none.
        GW maps are injective (a partial injection when n > m); ZoomOut's snapped map may be many-to-one.
      seconds: wall time of the method itself, excluding the distance matrices it was given.
      info: method-specific diagnostics (e.g. ``gw_distance``, ``epsilon``, ``n_distinct``).
    """

    perm: np.ndarray
    seconds: float
    info: dict


def _require(module: str, package: str, peer: str):
    try:
        return importlib.import_module(module)
    except ImportError:
        raise ConfigError(
            f"peer '{peer}' needs the optional package {package}, which is not installed; install it with: {_INSTALL}"
        ) from None


# ---------------------------------------------------------------------------------------------------------------------
# Gromov-Wasserstein on the base distance matrices


def _square(D, name: str, mask) -> tuple[np.ndarray, np.ndarray]:
    """The real block of a (possibly padded) distance matrix, and the indices of its real rows."""
    D = np.asarray(D, dtype=np.float64)
    if D.ndim != 2 or D.shape[0] != D.shape[1] or D.shape[0] == 0:
        raise ConfigError(f"{name}: expected a non-empty square [n, n] distance matrix, got shape {D.shape}")
    idx = np.arange(len(D)) if mask is None else np.flatnonzero(np.asarray(mask, dtype=bool))
    if mask is not None and np.shape(mask) != (len(D),):
        raise ConfigError(f"{name}: mask of shape {np.shape(mask)} does not match the matrix's {len(D)} rows")
    if idx.size == 0:
        raise ConfigError(f"{name}: the mask keeps no rows; pass at least one real base")
    D = D[np.ix_(idx, idx)]
    if not np.all(np.isfinite(D)):
        raise ConfigError(f"{name}: distances must be finite (is the mesh connected?)")
    return D, idx


def _hard_assignment(T: np.ndarray, idx_src, idx_tgt, n_total: int) -> tuple[np.ndarray, float]:
    """Hungarian on the negated coupling: the permutation (a partial injection if n > m) carrying the most mass.

    Returns the ``[n_total]`` perm in the caller's (padded) indexing and the fraction of the coupling's mass it keeps
    (1 when the coupling already is a scaled permutation).
    """
    rows, cols = linear_sum_assignment(-T)
    perm = np.full(n_total, -1, dtype=np.int64)
    perm[idx_src[rows]] = idx_tgt[cols]
    return perm, float(T[rows, cols].sum() / T.sum())


def _coupling_or_error(T, name: str, hint: str) -> np.ndarray:
    T = np.asarray(T, dtype=np.float64)
    if not np.all(np.isfinite(T)) or T.sum() <= 0:
        raise ConfigError(f"{name}: the solver returned no valid coupling (NaN or zero mass); {hint}")
    return T


def gromov_wasserstein(
    D_src, D_tgt, *, mask_src=None, mask_tgt=None, max_iter: int = 10_000, tol: float = 1e-9
) -> PeerResult:
    """Exact (unregularised) Gromov-Wasserstein between the two bases' metrics, rounded to a hard assignment.

    Solves min_T sum_ijkl (D_src[i,k] - D_tgt[j,l])^2 T_ij T_kl over couplings of the uniform weights 1/n, 1/m with
    POT's conditional-gradient solver (``ot.gromov.gromov_wasserstein``, square loss), then keeps the assignment of
    largest coupling mass (`scipy.optimize.linear_sum_assignment`). The problem is nonconvex: the solver starts from
    POT's default, the product coupling p q^T, and returns a local optimum that depends on it. A symmetric shape has
    several equally good optima (e.g. a left/right flip); GW cannot tell them apart.

    Args:
      D_src: ``[n, n]`` normalised geodesic distances between source bases.
      D_tgt: ``[m, m]`` the same between target bases.
      mask_src, mask_tgt: optional ``[n]``, ``[m]`` bool, False for padding rows (dropped before solving).
      max_iter, tol: conditional-gradient iterations and relative/absolute tolerance on the loss.

    Returns:
      `PeerResult` with info ``gw_distance`` (the square-loss GW objective at the coupling), ``n_iter``,
      ``assigned_mass`` (fraction of the coupling on the kept pairs; near 1 when the coupling is nearly a permutation).

    Raises:
      ConfigError: POT missing, or a matrix is not square and finite.
    """
    ot = _require("ot", "POT", "gw")
    C1, idx_s = _square(D_src, "D_src", mask_src)
    C2, idx_t = _square(D_tgt, "D_tgt", mask_tgt)
    t0 = time.perf_counter()
    p, q = np.full(len(C1), 1.0 / len(C1)), np.full(len(C2), 1.0 / len(C2))
    T, log = ot.gromov.gromov_wasserstein(
        C1, C2, p, q, loss_fun="square_loss", log=True, max_iter=max_iter, tol_rel=tol, tol_abs=tol
    )
    T = _coupling_or_error(T, "gw", "check the distance matrices")
    perm, mass = _hard_assignment(T, idx_s, idx_t, len(np.asarray(D_src)))
    seconds = time.perf_counter() - t0
    info = {"gw_distance": float(log["gw_dist"]), "n_iter": len(log.get("loss", [])) - 1, "assigned_mass": mass}
    return PeerResult(perm, seconds, info)


def entropic_gromov_wasserstein(
    D_src, D_tgt, *, epsilon: float | None = None, mask_src=None, mask_tgt=None, max_iter: int = 1000, tol: float = 1e-9
) -> PeerResult:
    """Entropic Gromov-Wasserstein (Peyre et al. 2016), rounded to a hard assignment.

    POT's ``ot.gromov.entropic_gromov_wasserstein`` (square loss, projected gradient: one Sinkhorn projection of the
    GW gradient per step) from POT's default start, the product coupling p q^T; like exact GW it is nonconvex and
    returns a local optimum. The hard assignment is the one of largest coupling mass, as in `gromov_wasserstein`.

    Args:
      D_src: ``[n, n]`` normalised geodesic distances between source bases (values in [0, 1]).
      D_tgt: ``[m, m]`` the same between target bases.
      epsilon: entropic regularisation. Default 1e-2, for distances normalised to [0, 1]. On six FAUST pairs (25 and
        100 bases) 5e-3 and 1e-2 reached about the same D_iso, 5e-2 a worse one (the coupling blurs over neighboring
        bases and the rounding picks among near-ties); at 5e-3 and below POT's inner Sinkhorn (not log-domain) often
        stopped converging on the 25-base problems, at 1e-2 never, and 1e-2 is twice as fast. POT's warnings land in
        ``info["warnings"]``: on real pairs pass a larger epsilon then; on an exact isometric copy the coupling
        sharpens towards a permutation and Sinkhorn may warn although the map is exact.
      mask_src, mask_tgt: optional ``[n]``, ``[m]`` bool, False for padding rows (dropped before solving).
      max_iter, tol: outer iterations and tolerance on the change of the coupling.

    Returns:
      `PeerResult` with info ``epsilon``, ``gw_distance``, ``assigned_mass``, and ``warnings`` (POT's messages, e.g.
      Sinkhorn not converging; empty when all went well).

    Raises:
      ConfigError: POT missing, epsilon not positive, or the solver returned NaN (epsilon too small).
    """
    ot = _require("ot", "POT", "entropic-gw")
    eps = 1e-2 if epsilon is None else float(epsilon)
    if not eps > 0:
        raise ConfigError(
            f"entropic-gw: epsilon={epsilon!r} must be positive; the default 1e-2 suits normalised distances"
        )
    C1, idx_s = _square(D_src, "D_src", mask_src)
    C2, idx_t = _square(D_tgt, "D_tgt", mask_tgt)
    t0 = time.perf_counter()
    p, q = np.full(len(C1), 1.0 / len(C1)), np.full(len(C2), 1.0 / len(C2))
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        T, log = ot.gromov.entropic_gromov_wasserstein(
            C1, C2, p, q, loss_fun="square_loss", epsilon=eps, max_iter=max_iter, tol=tol, log=True
        )
    T = _coupling_or_error(T, "entropic-gw", f"epsilon={eps:g} is too small for these distances; pass a larger one")
    perm, mass = _hard_assignment(T, idx_s, idx_t, len(np.asarray(D_src)))
    seconds = time.perf_counter() - t0
    info = {
        "epsilon": eps,
        "gw_distance": float(log["gw_dist"]),
        "assigned_mass": mass,
        "warnings": sorted({str(w.message) for w in caught}),
    }
    return PeerResult(perm, seconds, info)


# ---------------------------------------------------------------------------------------------------------------------
# ZoomOut (functional maps) on the meshes, snapped to the target bases


def _vertices_faces(mesh, name: str) -> tuple[np.ndarray, np.ndarray]:
    mesh = getattr(mesh, "mesh", mesh)  # a MeshGeodesics carries its Mesh
    if isinstance(mesh, (tuple, list)) and len(mesh) == 2:
        V, F = mesh
    elif hasattr(mesh, "vertices") and hasattr(mesh, "faces"):
        V, F = mesh.vertices, mesh.faces
    else:
        raise ConfigError(
            f"{name}: expected an isojax Mesh, a MeshGeodesics or (V, F) arrays, got {type(mesh).__name__}"
        )
    F = np.asarray(F, dtype=np.int64)
    if F.size == 0:
        raise ConfigError(f"{getattr(mesh, 'name', name)}: a point cloud; pyFM's ZoomOut needs a triangle mesh (leave "
                          "out the zoomout peers for point clouds)")
    return np.asarray(V, dtype=np.float64), F


def _farthest_points(V: np.ndarray, size: int) -> np.ndarray:
    """``[size]`` vertices by Euclidean farthest-point sampling, from the vertex farthest from the centroid
    (deterministic, unlike pyFM's sampler, which starts at a random vertex)."""
    cur = int(np.argmax(np.sum((V - V.mean(0)) ** 2, axis=1)))
    out = np.empty(size, dtype=np.int64)
    d = np.full(len(V), np.inf)
    for i in range(size):
        out[i] = cur
        d = np.minimum(d, np.sum((V - V[cur]) ** 2, axis=1))
        cur = int(np.argmax(d))
    return out


def zoomout(
    mesh_src,
    mesh_tgt,
    base_idx_src,
    base_idx_tgt,
    D_tgt_rows,
    *,
    k_init: int = 20,
    k_final: int = 80,
    step: int = 2,
    descriptor: str = "WKS",
    n_descr: int = 100,
    subsample: int | None = 2000,
    intrinsic: bool = False,
    w_orient: float = 0.0,
) -> PeerResult:
    """ZoomOut (Melzi et al. 2019) from a descriptor-based functional map, restricted to the bases and snapped.

    The honest automatic setting, with no landmarks: both meshes are area-normalised, their first ``k_final``
    Laplace-Beltrami eigenpairs computed (pyFM's cotangent Laplacian, or the intrinsic one), a ``k_init`` x ``k_init``
    functional map fitted to WKS (or HKS) descriptors with pyFM's default energy (descriptor preservation, Laplacian
    and descriptor commutativity), then grown by ZoomOut to ``k_final`` in steps of ``step``. The pointwise map
    source vertex -> target vertex is read off the final map at the source bases only (the same as restricting the
    dense map, without its cost), and each image is snapped to the geodesically nearest target base. The snapped map
    can be many-to-one. ZoomOut is orientation-blind: on a shape with a left/right symmetry it may return the flip.

    Args:
      mesh_src, mesh_tgt: isojax `Mesh` objects (or `MeshGeodesics`, or ``(V, F)`` arrays).
      base_idx_src: ``[n]`` source base vertices (indices into ``mesh_src``).
      base_idx_tgt: ``[m]`` target base vertices (indices into ``mesh_tgt``).
      D_tgt_rows: ``[m, nv_tgt]`` normalised Dijkstra distances from each target base to every target vertex
        (`MeshGeodesics.normalized_rows(base_idx_tgt)`).
      k_init: size of the initial functional map (20, as in the ZoomOut paper's automatic setting).
      k_final: size after ZoomOut; ``k_final - k_init`` must be a multiple of ``step``. The defaults (20 -> 80 in steps
        of 2 on 2000 samples) took about 2-3 s per FAUST 5k pair on one core and matched 20 -> 80 in steps of 1 on
        every vertex (about 9 s) in accuracy; 30 -> 100 was no better. The eigenpairs dominate on larger meshes
        (about 6 s for a 28k-vertex TOSCA cat).
      step: eigenfunctions added per ZoomOut iteration.
      descriptor: ``"WKS"`` or ``"HKS"``; n_descr: descriptor values per vertex.
      subsample: ZoomOut's iterations use this many farthest-point samples of each mesh (the final read-out uses all
        target vertices); None or a number at least the vertex count uses every vertex.
      intrinsic: use pyFM's intrinsic-triangulation Laplacian (robust_laplacian; for poorly shaped triangles).
      w_orient: weight of pyFM's orientation-preserving term in the initial map's energy (0: off; the peer
        ``"zoomout-orient"`` uses 1).

    Returns:
      `PeerResult` with info ``images`` (``[n]`` target vertex of each source base before snapping), ``dense``
      (``[nv_src]`` target vertex of every source vertex, the map read at every vertex), ``snap_distance``
      (mean normalised distance from an image to its base), ``n_distinct`` (distinct target bases hit), ``k_init``,
      ``k_final``, ``descriptor`` and per-stage ``timings``.

    Raises:
      ConfigError: pyFM missing, or inconsistent sizes.
    """
    _require("pyFM", "pyfmaps", "zoomout")
    from pyFM.functional import FunctionalMapping
    from pyFM.mesh import TriMesh
    from pyFM.refine.zoomout import zoomout_refine
    from pyFM.spectral import FM_to_p2p

    if not (1 <= k_init <= k_final) or step < 1 or (k_final - k_init) % step:
        raise ConfigError(
            f"zoomout: need 1 <= k_init <= k_final and (k_final - k_init) a multiple of step, got "
            f"k_init={k_init}, k_final={k_final}, step={step}"
        )
    if descriptor not in ("WKS", "HKS"):
        raise ConfigError(f"zoomout: descriptor={descriptor!r}; pass 'WKS' or 'HKS'")
    Vs, Fs = _vertices_faces(mesh_src, "mesh_src")
    Vt, Ft = _vertices_faces(mesh_tgt, "mesh_tgt")
    base_idx_src = np.asarray(base_idx_src, dtype=np.int64).reshape(-1)
    base_idx_tgt = np.asarray(base_idx_tgt, dtype=np.int64).reshape(-1)
    rows = np.asarray(D_tgt_rows, dtype=np.float64)
    if rows.shape != (len(base_idx_tgt), len(Vt)):
        raise ConfigError(
            f"zoomout: D_tgt_rows has shape {rows.shape}, expected [m, nv_tgt] = "
            f"[{len(base_idx_tgt)}, {len(Vt)}] (distances from each target base to every target vertex)"
        )
    for name, b, nv in (("base_idx_src", base_idx_src, len(Vs)), ("base_idx_tgt", base_idx_tgt, len(Vt))):
        if b.size == 0 or b.min() < 0 or b.max() >= nv:
            raise ConfigError(f"zoomout: {name} must be non-empty vertex indices in [0, {nv})")
    k_max = min(len(Vs), len(Vt)) - 1
    if k_final > k_max:
        raise ConfigError(f"zoomout: k_final={k_final} needs more than {k_max + 1} vertices per mesh; lower it")

    timings = {}
    t0 = time.perf_counter()
    # pyFM maps functions on mesh1 to mesh2 (FM_12) and points of mesh2 to mesh1 (p2p_21), so mesh1 is the target:
    # p2p_21[i] is then the target vertex of source vertex i.
    m_tgt = TriMesh(Vt, Ft, area_normalize=True)
    m_src = TriMesh(Vs, Fs, area_normalize=True)
    for m in (m_tgt, m_src):
        m.process(k=k_final, intrinsic=intrinsic)
    t1 = time.perf_counter()
    timings["spectrum"] = t1 - t0
    model = FunctionalMapping(m_tgt, m_src)
    model.preprocess(n_descr=n_descr, descr_type=descriptor, k_process=k_final, k_descr=k_final)
    model.fit(K=(k_init, k_init), w_orient=float(w_orient))
    t2 = time.perf_counter()
    timings["initial_map"] = t2 - t1
    ev_tgt, ev_src = model.mesh1.eigenvectors, model.mesh2.eigenvectors
    sub = None
    if subsample is not None and subsample < max(len(Vs), len(Vt)):
        sub = (_farthest_points(Vt, min(subsample, len(Vt))), _farthest_points(Vs, min(subsample, len(Vs))))
    FM = zoomout_refine(
        model.FM_12, ev_tgt, ev_src, nit=(k_final - k_init) // step, step=step, A2=model.mesh2.A, subsample=sub
    )
    dense = np.asarray(FM_to_p2p(FM, ev_tgt, ev_src), dtype=np.int64)  # every source vertex
    images = dense[base_idx_src]
    t3 = time.perf_counter()
    timings["zoomout"] = t3 - t2
    snap = rows[:, images]  # [m, n]
    perm = np.argmin(snap, axis=0).astype(np.int64)
    seconds = time.perf_counter() - t0
    timings["snap"] = seconds - (t3 - t0)
    info = {
        "images": images,
        "dense": dense,
        "snap_distance": float(snap[perm, np.arange(len(perm))].mean()),
        "n_distinct": int(len(np.unique(perm))),
        "k_init": k_init,
        "k_final": k_final,
        "descriptor": descriptor,
        "subsample": None if sub is None else len(sub[0]),
        "timings": timings,
    }
    return PeerResult(perm, seconds, info)


# OTT-JAX's entropic GW: the jit-able GW people use. It accepts only losses that split as f1(x) + f2(y) - h1(x) h2(y)
# (square, KL), so it cannot run the paper's L1 distortion; here with the square loss.


def _ott():
    try:
        from ott.geometry import geometry
        from ott.problems.quadratic import quadratic_problem
        from ott.solvers.linear import sinkhorn
        from ott.solvers.quadratic import gromov_wasserstein
    except ImportError:
        raise ConfigError("peer 'ott-gw' needs the optional package ott-jax, which is not installed; install it "
                          'with: pip install "isojax[peers]"') from None
    return geometry, quadratic_problem, sinkhorn, gromov_wasserstein


@functools.lru_cache(maxsize=8)
def _solver(epsilon: float):
    """One jitted solve per epsilon (it recompiles for each new pair of sizes, as every jitted kernel does)."""
    import jax

    geometry, quadratic_problem, sinkhorn, gromov_wasserstein = _ott()
    solver = gromov_wasserstein.GromovWasserstein(sinkhorn.Sinkhorn(), epsilon=epsilon)

    def solve(C1, C2):
        out = solver(quadratic_problem.QuadraticProblem(geometry.Geometry(cost_matrix=C1),
                                                        geometry.Geometry(cost_matrix=C2)))
        return out.matrix, out.reg_gw_cost, out.converged

    return jax.jit(solve)


def ott_gromov_wasserstein(D_src, D_tgt, *, mask_src=None, mask_tgt=None, epsilon: float = 1e-2) -> PeerResult:
    """OTT-JAX's entropic Gromov-Wasserstein (square loss, uniform weights), rounded to a hard assignment.

    Solves min_T sum_ijkl (D_src[i,k] - D_tgt[j,l])^2 T_ij T_kl - eps H(T) over couplings of the uniform weights with
    `ott.solvers.quadratic.gromov_wasserstein.GromovWasserstein` (its default start, the product coupling), then
    keeps the assignment of largest coupling mass (`linear_assignment` on -T). Nonconvex, like every GW: a local
    optimum, and on a symmetric shape any of the symmetric ones.

    Args:
      D_src: ``[n, n]`` normalised geodesic distances between source bases.
      D_tgt: ``[m, m]`` the same between target bases.
      mask_src, mask_tgt: optional ``[n]``, ``[m]`` bool, False for padding rows (dropped before solving).
      epsilon: entropic regularisation, 1e-2 as for POT's entropic GW on distances normalised to [0, 1].

    Returns:
      `PeerResult` with info ``gw_cost`` (OTT's regularised GW cost), ``converged`` and ``assigned_mass`` (the
      fraction of the coupling on the kept pairs). ``seconds`` includes a compilation the first time a pair of
      sizes is seen; time a second call for the solver alone.

    Raises:
      ConfigError: ott-jax missing, or matrices that are not square and finite.
    """
    from ..soft.solver import check_inputs

    check_inputs(D_src, D_tgt, mask_src, mask_tgt)
    D_src, D_tgt = np.asarray(D_src, np.float64), np.asarray(D_tgt, np.float64)
    idx_s = np.flatnonzero(np.ones(len(D_src), bool) if mask_src is None else np.asarray(mask_src, bool))
    idx_t = np.flatnonzero(np.ones(len(D_tgt), bool) if mask_tgt is None else np.asarray(mask_tgt, bool))
    solve = _solver(float(epsilon))
    t0 = time.perf_counter()
    T, cost, converged = solve(D_src[np.ix_(idx_s, idx_s)], D_tgt[np.ix_(idx_t, idx_t)])
    T = np.asarray(T, dtype=np.float64)
    if not np.all(np.isfinite(T)) or T.sum() <= 0:
        raise ConfigError(f"ott-gw: the solver returned no valid coupling (NaN or zero mass); epsilon={epsilon:g} "
                          f"is too small for these distances, pass a larger one")
    real = linear_assignment(-T)
    seconds = time.perf_counter() - t0
    perm = np.full(len(D_src), -1, dtype=np.int64)
    ok = real >= 0
    perm[idx_s[ok]] = idx_t[real[ok]]
    mass = float(T[np.flatnonzero(ok), real[ok]].sum() / T.sum())
    info = {"gw_cost": float(cost), "converged": bool(converged), "assigned_mass": mass, "epsilon": float(epsilon)}
    return PeerResult(perm, seconds, info)


# ---------------------------------------------------------------------------------------------------------------------
# One entry point for the CLI

PEERS = {"gw": gromov_wasserstein, "entropic-gw": entropic_gromov_wasserstein, "ott-gw": ott_gromov_wasserstein,
         "zoomout": zoomout, "zoomout-orient": functools.partial(zoomout, w_orient=1.0)}

_NEEDS = {
    "gw": ("D_src", "D_tgt"),
    "entropic-gw": ("D_src", "D_tgt"),
    "ott-gw": ("D_src", "D_tgt"),
    "zoomout": ("mesh_src", "mesh_tgt", "base_idx_src", "base_idx_tgt", "tgt_rows"),
    "zoomout-orient": ("mesh_src", "mesh_tgt", "base_idx_src", "base_idx_tgt", "tgt_rows"),
}


def run_peer(
    name: str,
    *,
    D_src=None,
    D_tgt=None,
    mesh_src=None,
    mesh_tgt=None,
    base_idx_src=None,
    base_idx_tgt=None,
    tgt_rows=None,
    **options,
) -> PeerResult:
    """Run the peer ``name`` (a key of `PEERS`) on whichever of the inputs it needs; the others are ignored.

    Args:
      name: ``"gw"``, ``"entropic-gw"`` or ``"zoomout"``.
      D_src, D_tgt: ``[n, n]``, ``[m, m]`` normalised base distances (`MatchResult.D_src`, ``.D_tgt``).
      mesh_src, mesh_tgt: the meshes.
      base_idx_src, base_idx_tgt: ``[n]``, ``[m]`` base vertices in those meshes' indices.
      tgt_rows: ``[m, nv_tgt]`` normalised distances from each target base to every target vertex.
      **options: passed to the peer's function (e.g. ``epsilon=1e-2``, ``k_final=100``).

    Raises:
      ConfigError: unknown name, a needed input missing, or the peer's own errors.
    """
    if name not in PEERS:
        raise ConfigError(f"unknown peer {name!r}; choose from {', '.join(PEERS)}")
    given = dict(
        D_src=D_src,
        D_tgt=D_tgt,
        mesh_src=mesh_src,
        mesh_tgt=mesh_tgt,
        base_idx_src=base_idx_src,
        base_idx_tgt=base_idx_tgt,
        tgt_rows=tgt_rows,
    )
    missing = [k for k in _NEEDS[name] if given[k] is None]
    if missing:
        raise ConfigError(f"peer '{name}' needs {', '.join(missing)}; pass them to run_peer")
    if name in ("zoomout", "zoomout-orient"):
        return PEERS[name](mesh_src, mesh_tgt, base_idx_src, base_idx_tgt, tgt_rows, **options)
    return PEERS[name](D_src, D_tgt, **options)
