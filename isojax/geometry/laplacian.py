"""Laplace-Beltrami spectra and the spectral point descriptors the tracked pipeline uses (NumPy/SciPy).

`spectrum` builds the cotangent stiffness matrix and the lumped (barycentric) mass matrix of a `Mesh` and solves the
generalised eigenproblem with ``scipy.sparse.linalg.eigsh`` in shift-invert mode, on the mesh scaled to unit area (so
eigenvalues are comparable between shapes). `wks` evaluates the wave kernel signature (Aubry et al. 2011) on energy
scales shared by both shapes of a pair; `mean_curvature` is the scale-free signed mean curvature. These are the
spectral half of the dense stage (`isojax.dense.zoomout_local`) and evidence in the choice among hypotheses.
"""

from __future__ import annotations

import weakref
from typing import NamedTuple

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as sla

from ..errors import IsojaxError

__all__ = ["Spectrum", "cotangent_laplacian", "stiffness_and_mass", "spectrum", "spectrum_problem", "solve_spectrum",
           "known_spectrum", "remember_spectrum", "wks_energies", "wks", "mean_curvature", "curvature_spread"]


class Spectrum(NamedTuple):
    """Laplace-Beltrami eigenpairs of one mesh scaled to unit area.

    Attributes:
      evals: ``[k]`` ascending eigenvalues (the first is ~0).
      evecs: ``[nv, k]`` eigenvectors, orthonormal for the mass matrix.
      mass: ``[nv]`` lumped vertex areas (of the unit-area mesh).
    """

    evals: np.ndarray
    evecs: np.ndarray
    mass: np.ndarray

    def first(self, k: int) -> Spectrum:
        """The ``k`` smallest eigenpairs (all of them if there are fewer; views, not copies)."""
        return self if k >= len(self.evals) else Spectrum(self.evals[:k], self.evecs[:, :k], self.mass)


def cotangent_laplacian(V: np.ndarray, F: np.ndarray) -> sp.csr_matrix:
    """``[nv, nv]`` positive semi-definite cotangent stiffness matrix: W_ij = -(cot a_ij + cot b_ij) / 2 off the
    diagonal, rows summing to zero."""
    nv = len(V)
    rows, cols, vals = [], [], []
    for a, b, c in ((0, 1, 2), (1, 2, 0), (2, 0, 1)):
        u, w = V[F[:, a]] - V[F[:, c]], V[F[:, b]] - V[F[:, c]]  # the angle at corner c faces edge (a, b)
        cot = np.einsum("ij,ij->i", u, w) / np.maximum(np.linalg.norm(np.cross(u, w), axis=1), 1e-300)
        rows += [F[:, a], F[:, b]]
        cols += [F[:, b], F[:, a]]
        vals += [0.5 * cot, 0.5 * cot]
    W = sp.csr_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), shape=(nv, nv))
    return (sp.diags(np.asarray(W.sum(axis=1)).ravel()) - W).tocsr()


def stiffness_and_mass(mesh) -> tuple[sp.csr_matrix, np.ndarray]:
    """``(L [nv, nv], mass [nv])``: the stiffness matrix and lumped areas of a `Mesh` in its own units: the cotangent
    Laplacian and barycentric areas of a triangle mesh, robust-laplacian's point-cloud Laplacian and point areas of a
    point cloud (`isojax.geometry.pointcloud`)."""
    if mesh.is_point_cloud:
        return mesh.cloud.L, mesh.cloud.mass
    return cotangent_laplacian(mesh.vertices, mesh.faces), np.asarray(mesh.vertex_areas)


_SPECTRA: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()  # Mesh -> {k: Spectrum, "mean_curvature": H}


def one_blas_thread():
    """A context in which BLAS runs on one thread (threadpoolctl; restored on exit).

    ARPACK's Lanczos steps are BLAS-2 calls on thin ``[nv, ncv]`` blocks. Two threads solved a 5K spectrum in 0.29 s
    against 0.35 s and a 16K one in 0.82-0.88 s against 1.14-1.23 s on the 2-core development machine, but not to the
    same bits (eigenvectors 1e-12 apart), and with another process busy on the second core they were slower (0.95 s
    against 0.65 s for a 5K pair's two spectra). One thread everywhere gives every process the same spectrum of a
    mesh: this one, `isojax.geometry.helper`'s second process (which solves a pair's spectra while this one finds its
    hypotheses), `isojax.match_many`'s pinned workers. OpenBLAS's default, every core, had made one 5K spectrum take
    1-7 s beside other work.

    `isojax.match` and `isojax.match_many` run a whole match in it: OpenBLAS's idle threads spin after each call,
    and with two threads a 5K pair's other BLAS calls (NumPy's matrix products and decompositions) cost this process
    about 0.45 s of CPU that the helper and JAX's threads were waiting for (2.0 s of CPU against 1.5 s a pair; median
    over 6 pairs of FAUST, TOSCA and jump, 1.79 s against 2.10 s warm, the same dense maps; `.scratch` A/B, 2-core
    machine).
    """
    from threadpoolctl import threadpool_limits

    return threadpool_limits(limits=1, user_api="blas")


def arpack_ncv(k: int, n_vertices: int) -> int:
    """ARPACK's Lanczos basis size for ``k`` eigenpairs: 1.5 k, and at least ARPACK's default 2 k + 1 up to 60 (at
    most the vertex count). For the default 80 eigenpairs ARPACK's default spent more time orthogonalising than it
    saved in restarts: 80 eigenpairs of a 5K mesh in 0.20 s against 0.22 s, of a 16K one in 0.60 s against 0.70 s (two
    BLAS threads; one: 0.27-0.30 s against 0.31-0.35 s and 0.91 s against 1.07 s), the same dense maps on 6 FAUST
    pairs and a jump pair; 96 was slower than the default on the 5K mesh, 104-136 within a few percent of 120. A small
    spectrum keeps the larger basis: on one machine 16 eigenpairs of an icosphere in a basis of 24 came back with one
    of the 7-fold l = 3 group missing (a l = 4 value in its place; 20, 28 and 33-60 found it), as a Lanczos basis can
    when a shape's symmetry makes eigenvalues exactly equal."""
    return int(min(n_vertices, max(3 * k // 2, min(2 * k + 1, 60), 20)))


def _memo(mesh) -> dict:
    """The per-mesh memo of this module (a fresh dict for a mesh that cannot be weakly referenced)."""
    try:
        return _SPECTRA.setdefault(mesh, {})
    except TypeError:
        return {}


def spectrum(mesh, k: int = 80) -> Spectrum:
    """The ``k`` smallest Laplace-Beltrami eigenpairs of ``mesh`` (an isojax `Mesh`) scaled to unit area, computed
    once per mesh and ``k`` (a shape in many pairs is solved once)."""
    memo = _memo(mesh)
    if k not in memo:
        memo[k] = solve_spectrum(*spectrum_problem(mesh, k), name=mesh.name)
    return memo[k]


def spectrum_problem(mesh, k: int = 80) -> tuple[sp.csr_matrix, np.ndarray, int]:
    """``(L, mass, k)``: the eigenproblem `spectrum` solves for ``mesh``: its stiffness matrix, its lumped areas
    scaled to unit area, and ``k`` capped below the vertex count (what `solve_spectrum` needs; NumPy/SciPy only, so it
    can be solved in another process)."""
    s = 1.0 / np.sqrt(mesh.area)
    L, mass = stiffness_and_mass(mesh)
    return L, mass * s * s, int(min(k, mesh.n_vertices - 2))  # the stiffness matrix is scale free in 2D (cotangents)


def solve_spectrum(L: sp.spmatrix, mass: np.ndarray, k: int, *, name: str = "<mesh>") -> Spectrum:
    """The ``k`` smallest eigenpairs of ``L x = lambda M x`` (M = diag(mass)) by ARPACK in shift-invert mode at a
    small negative shift, from a seeded start vector, on one BLAS thread (`one_blas_thread`): the same bits in every
    process. Raises `IsojaxError` naming ``name`` if ARPACK fails."""
    n = L.shape[0]
    # A seeded start vector: ARPACK's own continues one random stream through a process, so the eigenvectors (to
    # rounding) and the iteration count would depend on how many spectra the process solved before.
    v0 = np.random.default_rng(0).standard_normal(n)
    sigma = -1e-3
    try:
        with one_blas_thread():
            evals, evecs = sla.eigsh(L, k=k, M=sp.diags(mass), sigma=sigma, which="LM", v0=v0,
                                     ncv=arpack_ncv(k, n), OPinv=_shifted_inverse(L, mass, sigma))
    except (RuntimeError, sla.ArpackError) as e:  # pragma: no cover - a degenerate mesh passes validation rarely
        raise IsojaxError(f"{name}: the Laplace-Beltrami eigenproblem failed ({' '.join(str(e).split())}); "
                          "repair the mesh (degenerate triangles), or use MatchConfig.paper()") from None
    order = np.argsort(evals)
    return Spectrum(np.maximum(evals[order], 0.0), evecs[:, order], mass)


def _shifted_inverse(L: sp.spmatrix, mass: np.ndarray, sigma: float) -> sla.LinearOperator | None:
    """``(L - sigma M)^-1`` for ARPACK's shift-invert mode, by a sparse LU in SuperLU's symmetric mode (a minimum-degree
    ordering of A + A^T, no pivoting off the diagonal: the matrix is symmetric positive definite for sigma < 0). eigsh's
    own LU orders the columns for a general matrix: on a 16K-vertex mesh its factors held 1.37M entries against 0.91M,
    each solve took 2.75 ms against 1.83 ms, and the spectrum 1.73 s against 1.26 s (the same eigenvalues to 2e-12; the
    same dense maps on 9 FAUST, jump, TOSCA and point-cloud pairs). None (eigsh's own) if it fails."""
    A = (L - sigma * sp.diags(mass)).tocsc()
    try:
        lu = sla.splu(A, permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0, options=dict(SymmetricMode=True))
    except RuntimeError:  # pragma: no cover - a factor that is exactly singular
        return None
    return sla.LinearOperator(A.shape, matvec=lu.solve, dtype=np.float64)


def known_spectrum(mesh, k: int) -> Spectrum | None:
    """`spectrum` ``(mesh, k)`` if this process has it (computed or remembered), else None."""
    return _memo(mesh).get(k)


def remember_spectrum(mesh, k: int, spec: Spectrum) -> None:
    """Make ``spec`` what `spectrum` ``(mesh, k)`` returns (one read from the disk cache, or from a worker)."""
    try:
        _SPECTRA.setdefault(mesh, {})[k] = spec
    except TypeError:  # not weak-referenceable: nothing to remember it by
        pass


def wks_energies(spec_a: Spectrum, spec_b: Spectrum, n: int = 32) -> tuple[np.ndarray, float]:
    """``(energies [n], sigma)``: log-eigenvalue energies shared by two shapes (Aubry et al.)."""
    lo = np.log(max(spec_a.evals[1], spec_b.evals[1], 1e-12))
    hi = np.log(max(min(spec_a.evals[-1], spec_b.evals[-1]), 1e-12))
    e = np.linspace(lo, hi, n + 2)[1:-1]
    sigma = 7.0 * (e[1] - e[0]) if n > 1 and e[1] > e[0] else 1.0
    return e, float(sigma)


def wks(spec: Spectrum, energies: np.ndarray, sigma: float) -> np.ndarray:
    """``[nv, n]`` wave kernel signature at every vertex, each energy scaled by its area-weighted mean (so it does
    not depend on the sampling)."""
    le = np.log(np.maximum(spec.evals[1:], 1e-12))
    g = np.exp(-((energies[:, None] - le[None, :]) ** 2) / (2 * sigma**2))  # [n, k-1]
    full = spec.evecs[:, 1:] ** 2 @ g.T
    return full / np.maximum(spec.mass @ full, 1e-300)[None, :]


def mean_curvature(mesh) -> np.ndarray:
    """``[nv]`` signed mean curvature (positive where the surface is convex, outward normals), times the mesh's
    sqrt(area) so it is scale free: H_i = (L x)_i . n_i / (2 A_i) with the stiffness matrix L and areas A of
    `stiffness_and_mass` (a point cloud's: robust-laplacian's, with its PCA normals). Computed once per mesh
    (read-only)."""
    memo = _memo(mesh)
    if "mean_curvature" not in memo:
        from .orientation import mesh_normals

        L, A = stiffness_and_mass(mesh)
        Hn = (L @ mesh.vertices) / (2.0 * np.maximum(A, 1e-300)[:, None])
        H = np.einsum("ij,ij->i", Hn, mesh_normals(mesh)) * np.sqrt(mesh.area)
        H.setflags(write=False)
        memo["mean_curvature"] = H
    return memo["mean_curvature"]


#: `curvature_spread`'s neighbourhood radius (units of sqrt(area)), its sample of points, and the most vertices
#: their neighbours are drawn from (a finer mesh's are drawn from a sample of its vertices: the cost is the same).
SPREAD_RADIUS = 0.05
SPREAD_SAMPLE = 4000
SPREAD_POOL = 8000
SPREAD_NEAR = 128


def curvature_spread(mesh) -> float:
    """How much `mean_curvature` differs between nearby points: the median over ``SPREAD_SAMPLE`` vertices x (drawn
    by area, seed 0) of ``|H(x) - H(y)|``, y a vertex drawn at random within ``SPREAD_RADIUS`` sqrt(area) of x
    (Euclidean; among at most ``SPREAD_POOL`` vertices drawn by area). It is the curvature disagreement of a map
    that is right up to that distance: the scale against which a map's own disagreement is read (a shape with
    wrinkled cloth reads high, a smooth one low). Computed once per mesh."""
    memo = _memo(mesh)
    if "curvature_spread" not in memo:
        from scipy.spatial import cKDTree

        H = mean_curvature(mesh)
        area = np.asarray(mesh.vertex_areas, np.float64)
        p = area / area.sum()
        rng = np.random.default_rng(0)
        n = len(H)
        x = rng.choice(n, min(SPREAD_SAMPLE, n), p=p)
        pool = np.arange(n) if n <= SPREAD_POOL else np.unique(rng.choice(n, SPREAD_POOL, p=p))
        # the ball's points among the SPREAD_NEAR nearest (a ball of the pool holds about 63 on average)
        d, idx = cKDTree(mesh.vertices[pool]).query(mesh.vertices[x], k=min(SPREAD_NEAR, len(pool)),
                                                    distance_upper_bound=SPREAD_RADIUS * np.sqrt(mesh.area))
        sizes = np.isfinite(d).sum(axis=1)
        ok = sizes > 0
        pick = idx[ok, (rng.random(ok.sum()) * sizes[ok]).astype(np.int64)]
        memo["curvature_spread"] = float(np.median(np.abs(H[x[ok]] - H[pool[pick]])))
    return memo["curvature_spread"]
