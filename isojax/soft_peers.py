"""Peers of the soft solver, run on the same base distances: OTT-JAX's entropic Gromov-Wasserstein.

OTT's GW accepts only losses that split as f1(x) + f2(y) - h1(x) h2(y) (square, KL), so it cannot run the paper's
L1 distortion; it is the jit-able GW people use, here with the square loss. Like the POT peers it hands back a
`PeerResult` whose ``perm`` means what `MatchResult.perm` means. ott-jax is optional (``pip install "isojax[peers]"``)
and imported only when the peer runs.
"""

from __future__ import annotations

import functools
import time

import numpy as np

from .assignment import linear_assignment
from .errors import ConfigError
from .peers import PeerResult
from .soft import check_inputs

__all__ = ["ott_gromov_wasserstein"]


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
