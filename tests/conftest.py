"""Shared fixtures: small meshes made in code, the real-data folder, float64 switching and geodesic-like matrices.

Meshes are session-scoped `isojax.Mesh` objects (read-only, so sharing them is safe). ``blob`` is an icosphere pushed
along its normals by a smooth random function: it has no intrinsic symmetry, so nearest-vertex and matching answers
have no ties. Tests that need a fresh `MeshGeodesics` (cache counting) build their own.
"""

from __future__ import annotations

import os
import stat
from pathlib import Path

import jax
import numpy as np
import pytest
import scipy.sparse
import trimesh
from scipy.sparse import csgraph

from isojax import MeshGeodesics, load_mesh

REPO = Path(__file__).resolve().parents[1]


# ---------------------------------------------------------------------------------------------------------------------
# Meshes


def make_blob(subdivisions: int = 3, seed: int = 7, amplitude: float = 0.35):
    """``(V, F)``: a unit icosphere displaced along its normals by a sum of random Gaussian bumps (no symmetry)."""
    ico = trimesh.creation.icosphere(subdivisions=subdivisions)
    V = np.asarray(ico.vertices, dtype=np.float64)
    F = np.asarray(ico.faces, dtype=np.int64)
    rng = np.random.default_rng(seed)
    centres = rng.normal(size=(6, 3))
    centres /= np.linalg.norm(centres, axis=1, keepdims=True)
    heights = rng.uniform(-1.0, 1.0, size=6)
    widths = rng.uniform(0.2, 0.6, size=6)
    d2 = np.sum((V[:, None, :] - centres[None, :, :]) ** 2, axis=-1)
    f = np.sum(heights * np.exp(-d2 / widths), axis=1)
    f = amplitude * f / np.max(np.abs(f))
    # A unit sphere's normal is the position itself; stretch the result so it is not round either.
    V = V * (1.0 + f)[:, None] * np.array([1.4, 1.0, 0.8])
    return V, F


@pytest.fixture(scope="session")
def icosphere():
    """Icosphere, 162 vertices (highly symmetric: use it only where ties do not matter)."""
    return load_mesh(trimesh.creation.icosphere(subdivisions=2), name="icosphere")


@pytest.fixture(scope="session")
def large_icosphere():
    """Icosphere, 642 vertices."""
    return load_mesh(trimesh.creation.icosphere(subdivisions=3), name="large_icosphere")


@pytest.fixture(scope="session")
def small_icosphere():
    """Icosphere, 42 vertices: small enough for networkx all-pairs references."""
    return load_mesh(trimesh.creation.icosphere(subdivisions=1), name="small_icosphere")


@pytest.fixture(scope="session")
def box():
    """Unit cube subdivided three times, 386 vertices."""
    return load_mesh(trimesh.creation.box().subdivide().subdivide().subdivide(), name="box")


@pytest.fixture(scope="session")
def capsule():
    """Capsule of length 2.8 along z, subdivided once, 578 vertices: elongated, so a vertex on its waist sees all of it
    within 0.67 of the maximum geodesic distance."""
    return load_mesh(trimesh.creation.capsule(height=2.0, radius=0.4, count=[12, 12]).subdivide(), name="capsule")


@pytest.fixture(scope="session")
def blob():
    """Asymmetric blob, 642 vertices."""
    return load_mesh(make_blob(), name="blob")


@pytest.fixture(scope="session")
def small_blob():
    """Asymmetric blob, 162 vertices."""
    return load_mesh(make_blob(subdivisions=2, seed=3), name="small_blob")


@pytest.fixture(scope="session")
def demo48():
    """The built-in creature in its two poses at resolution 48 (3,600 vertices): ``(rest, walk)`` meshes, shared by
    every test that matches it (its kernels compile once a session)."""
    from isojax.demo import make_demo_pair

    p = make_demo_pair(resolution=48)
    return load_mesh((p.source_vertices, p.faces), name="demo-rest"), load_mesh((p.target_vertices, p.faces),
                                                                                name="demo-walk")


@pytest.fixture(scope="session")
def demo48_tracked(demo48):
    """The default method's result on `demo48`, scored against the identity (shared: read it, never change it)."""
    import isojax

    return isojax.match(demo48[0], demo48[1], ground_truth="identity")


def floyd_warshall_all_pairs(mesh) -> np.ndarray:
    """``[nv, nv]`` all-pairs edge-graph distances by Floyd-Warshall on a graph built here from the faces."""
    F = np.asarray(mesh.faces)
    e = np.unique(np.sort(np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]]), axis=1), axis=0)
    w = np.linalg.norm(mesh.vertices[e[:, 0]] - mesh.vertices[e[:, 1]], axis=1)
    n = mesh.n_vertices
    W = scipy.sparse.coo_matrix((np.r_[w, w], (np.r_[e[:, 0], e[:, 1]], np.r_[e[:, 1], e[:, 0]])), shape=(n, n))
    return csgraph.floyd_warshall(W.tocsr(), directed=False)


@pytest.fixture(scope="session")
def all_pairs():
    """`floyd_warshall_all_pairs(mesh)`, as a fixture so test modules need not import conftest."""
    return floyd_warshall_all_pairs


@pytest.fixture(scope="session")
def blob_all_pairs(blob):
    """Independent all-pairs distances on ``blob`` (mesh units)."""
    return floyd_warshall_all_pairs(blob)


@pytest.fixture(scope="session")
def geo_blob(blob):
    """A shared `MeshGeodesics` of ``blob`` (its row cache fills up as tests run; never count calls on it)."""
    return MeshGeodesics(blob)


# ---------------------------------------------------------------------------------------------------------------------
# Data and configuration


@pytest.fixture(scope="session")
def char_device(tmp_path_factory) -> str:
    """A character device for output-safety tests to refuse. As root, a null device made in a temporary folder, never
    /dev/null itself: should the check ever regress, a root test run must not replace the system's /dev/null (an old
    version of isojax did). Otherwise /dev/null, which a non-root process cannot replace."""
    if os.geteuid() != 0:
        return "/dev/null"
    path = tmp_path_factory.mktemp("dev") / "null"
    os.mknod(path, 0o666 | stat.S_IFCHR, os.makedev(1, 3))
    return str(path)


@pytest.fixture(scope="session")
def data_dir() -> Path:
    """The shared real-mesh data set (``$ISOJAX_DATA`` or ``<repo>/../shared/data``); skips the test when absent."""
    path = Path(os.environ.get("ISOJAX_DATA", REPO.parent / "shared" / "data"))
    if not path.is_dir():
        pytest.skip(f"{path} not found: real-mesh tests need the shared data set (set ISOJAX_DATA to its folder)")
    return path


@pytest.fixture
def jax_enable_x64():
    """Run one test with float64 JAX arrays, restoring the previous setting afterwards.

    Jitted functions compiled for float32 stay cached; they are traced again for float64 inputs.
    """
    old = bool(jax.config.read("jax_enable_x64"))
    jax.config.update("jax_enable_x64", True)
    try:
        yield
    finally:
        jax.config.update("jax_enable_x64", old)


class _CompileCount:
    n = 0


@pytest.fixture(scope="session")
def count_compiles():
    """``with count_compiles() as c: ...`` then ``c.n``: XLA compilations in the block (public `jax.monitoring`)."""
    import contextlib

    import jax.monitoring

    active: list[_CompileCount] = []

    def listener(event, duration, **_):
        if event == "/jax/core/compile/backend_compile_duration":
            for c in active:
                c.n += 1

    jax.monitoring.register_event_duration_secs_listener(listener)

    @contextlib.contextmanager
    def counting():
        c = _CompileCount()
        active.append(c)
        try:
            yield c
        finally:
            active.remove(c)

    yield counting
    jax.monitoring.unregister_event_duration_listener(listener)


# ---------------------------------------------------------------------------------------------------------------------
# Geodesic-like distance matrices


def sphere_distances(n: int, seed: int) -> np.ndarray:
    """``[n, n]`` float64 great-circle distances between random points on the unit sphere, divided by pi (max 1)."""
    rng = np.random.default_rng(seed)
    X = rng.normal(size=(n, 3))
    X /= np.linalg.norm(X, axis=1, keepdims=True)
    D = np.arccos(np.clip(X @ X.T, -1.0, 1.0)) / np.pi
    D = 0.5 * (D + D.T)
    np.fill_diagonal(D, 0.0)
    return D


def perturb(D: np.ndarray, noise: float, seed: int) -> np.ndarray:
    """A symmetric, zero-diagonal, non-negative noisy copy of ``D``: each entry scaled by (1 + noise * N(0, 1))."""
    rng = np.random.default_rng(seed)
    E = rng.normal(size=D.shape)
    E = 0.5 * (E + E.T)
    P = np.abs(D * (1.0 + noise * E))
    np.fill_diagonal(P, 0.0)
    return P


@pytest.fixture(scope="session")
def sphere_dist():
    """`sphere_distances(n, seed)`, as a fixture so test modules need not import conftest."""
    return sphere_distances


@pytest.fixture(scope="session")
def noisy():
    """`perturb(D, noise, seed)`, as a fixture."""
    return perturb
