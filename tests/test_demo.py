"""Tests for isojax.demo: the generated creature is one clean closed surface, and its two poses are nearly isometric,
far apart, reproducible and free of intrinsic symmetry."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
import scipy.sparse as sp
import trimesh
from scipy.sparse.csgraph import connected_components, dijkstra

from isojax.demo import DemoPair, _check_closed_manifold, _extremity_vertices, demo_meshes, make_demo_pair
from isojax.errors import ConfigError, IsojaxError


@pytest.fixture(scope="module")
def pair() -> DemoPair:
    return make_demo_pair()


def _edges(F: np.ndarray) -> np.ndarray:
    """``[ne, 2]`` undirected edges, each once, smaller index first."""
    e = np.sort(np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]]), axis=1)
    return np.unique(e, axis=0)


def _edge_graph(V: np.ndarray, E: np.ndarray) -> sp.csr_matrix:
    w = np.linalg.norm(V[E[:, 0]] - V[E[:, 1]], axis=1)
    return sp.coo_matrix((w, (E[:, 0], E[:, 1])), shape=(len(V), len(V))).tocsr()


def _diag(V: np.ndarray) -> float:
    return float(np.linalg.norm(V.max(axis=0) - V.min(axis=0)))


def test_types_shapes_and_description(pair):
    V, W, F, description = pair
    assert V.dtype == W.dtype == np.float64 and F.dtype == np.int64
    assert V.shape == W.shape and V.shape[1] == 3 and F.shape[1] == 3
    assert 5_000 <= len(V) <= 9_000
    assert F.min() == 0 and F.max() == len(V) - 1
    assert f"{len(V):,} vertices" in description and "\n" not in description


@pytest.mark.parametrize("pose", ["source_vertices", "target_vertices"])
def test_each_pose_is_one_closed_oriented_genus0_surface(pair, pose):
    X, F = getattr(pair, pose), pair.faces
    mesh = trimesh.Trimesh(X, F, process=False)
    assert mesh.is_watertight and mesh.is_winding_consistent
    assert mesh.volume > 0  # outward winding
    assert mesh.euler_number == 2  # genus 0, given one component
    E = _edges(F)
    n_comp, _ = connected_components(_edge_graph(X, E), directed=False)
    assert n_comp == 1


def test_every_edge_has_two_faces_and_every_vertex_one_fan(pair):
    F = pair.faces
    directed = np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]])
    # Each directed edge once and its reverse once: closed, edge-manifold and consistently oriented.
    assert len(np.unique(directed, axis=0)) == len(directed)
    assert len(_edges(F)) * 2 == len(directed)
    # A plain loop, independent of the vectorised wedge check in the module: the faces at each vertex must be
    # linked, through shared edges, into a single cycle (a disc), not several fans meeting at a point.
    faces_at = [[] for _ in range(len(pair.source_vertices))]
    for f, tri in enumerate(F.tolist()):
        for v in tri:
            faces_at[v].append(f)
    for v, fs in enumerate(faces_at):
        link = {}
        for f in fs:
            a, b = [int(w) for w in F[f] if w != v]
            link.setdefault(a, []).append(b)
            link.setdefault(b, []).append(a)
        assert all(len(nb) == 2 for nb in link.values()), v
        start = next(iter(link))
        seen, prev, cur = {start}, None, start
        while True:
            nxt = link[cur][0] if link[cur][0] != prev else link[cur][1]
            if nxt == start:
                break
            seen.add(nxt)
            prev, cur = cur, nxt
        assert len(seen) == len(link), v


def test_no_degenerate_duplicate_or_unreferenced_vertices(pair):
    V, F = pair.source_vertices, pair.faces
    for X in (V, pair.target_vertices):
        area = 0.5 * np.linalg.norm(np.cross(X[F[:, 1]] - X[F[:, 0]], X[F[:, 2]] - X[F[:, 0]]), axis=1)
        assert area.min() > 1e-10 * _diag(X) ** 2
    assert len(np.unique(V, axis=0)) == len(V)
    assert np.all(np.bincount(F.ravel(), minlength=len(V)) > 0)
    assert np.all((F[:, 0] != F[:, 1]) & (F[:, 1] != F[:, 2]) & (F[:, 2] != F[:, 0]))
    assert len(np.unique(np.sort(F, axis=1), axis=0)) == len(F)


def test_triangles_are_well_shaped_and_unfolded(pair):
    for X in (pair.source_vertices, pair.target_vertices):
        mesh = trimesh.Trimesh(X, pair.faces, process=False)
        assert np.degrees(trimesh.triangles.angles(mesh.triangles).min()) > 10.0
        # Neighbouring faces of a smooth surface meshed at this resolution never fold over each other.
        assert np.degrees(mesh.face_adjacency_angles.max()) < 90.0


def test_poses_are_nearly_isometric(pair):
    V, W, F = pair.source_vertices, pair.target_vertices, pair.faces
    E = _edges(F)
    l_src = np.linalg.norm(V[E[:, 0]] - V[E[:, 1]], axis=1)
    l_tgt = np.linalg.norm(W[E[:, 0]] - W[E[:, 1]], axis=1)
    strain = np.abs(l_tgt - l_src) / l_src
    assert np.median(strain) < 0.02
    assert np.percentile(strain, 95) < 0.08
    sources = np.random.default_rng(0).choice(len(V), size=20, replace=False)
    D_src = dijkstra(_edge_graph(V, E), directed=False, indices=sources)
    D_tgt = dijkstra(_edge_graph(W, E), directed=False, indices=sources)
    keep = D_src > 0
    rel = np.abs(D_tgt[keep] - D_src[keep]) / D_src[keep]
    assert np.median(rel) < 0.02
    assert np.percentile(rel, 95) < 0.10


def test_pose_change_is_large_and_moves_every_extremity(pair):
    V, W = pair.source_vertices, pair.target_vertices
    moved = np.linalg.norm(W - V, axis=1)
    assert moved.max() >= 0.30 * _diag(V)
    # Every limb, the tail and the head bend: each extremity moves by at least 5% of the diagonal.
    assert np.all(moved[_extremity_vertices(V)] >= 0.05 * _diag(V))


def test_same_call_is_bit_identical_and_seed_changes_only_the_sampling(pair):
    again = make_demo_pair()
    for a, b in zip(pair[:3], again[:3], strict=True):
        assert np.array_equal(a, b)
    assert pair.description == again.description
    other = make_demo_pair(seed=1)
    assert other.source_vertices.shape != pair.source_vertices.shape or not np.array_equal(
        other.source_vertices, pair.source_vertices
    )
    vol = [trimesh.Trimesh(p.source_vertices, p.faces, process=False).volume for p in (pair, other)]
    assert abs(vol[0] - vol[1]) < 0.01 * vol[0]


def test_no_intrinsic_symmetry_permutes_the_extremities(pair):
    # An intrinsic symmetry (a self-isometry other than the identity) would permute the six extremities while keeping
    # their pairwise geodesic distances; no permutation but the identity keeps them all within 10%.
    V, F = pair.source_vertices, pair.faces
    tips = _extremity_vertices(V)
    assert len(set(tips.tolist())) == 6
    D = dijkstra(_edge_graph(V, _edges(F)), directed=False, indices=tips)[:, tips]
    off = ~np.eye(6, dtype=bool)
    for perm in itertools.permutations(range(6)):
        if perm == tuple(range(6)):
            continue
        p = np.array(perm)
        deviation = np.abs(D[np.ix_(p, p)] - D)[off] / D[off]
        assert deviation.max() > 0.10, perm
    # And no two extremities are alike: their sorted distances to the others differ by more than 10% somewhere.
    signature = np.sort(np.where(off, D, 0.0), axis=1)[:, 1:]
    for i, j in itertools.combinations(range(6), 2):
        assert np.max(np.abs(signature[i] - signature[j]) / signature[i]) > 0.10, (i, j)


def test_demo_meshes_wrap_the_same_arrays(pair):
    src, tgt = demo_meshes()
    assert isinstance(src, trimesh.Trimesh) and isinstance(tgt, trimesh.Trimesh)
    assert np.array_equal(src.vertices, pair.source_vertices) and np.array_equal(tgt.vertices, pair.target_vertices)
    assert np.array_equal(src.faces, pair.faces) and np.array_equal(tgt.faces, pair.faces)


@pytest.mark.parametrize("resolution", [39, 0, -5, 64.0, 64.5, "64", True])
def test_bad_resolution_raises_config_error(resolution):
    with pytest.raises(ConfigError, match="resolution"):
        make_demo_pair(resolution=resolution)
    assert issubclass(ConfigError, IsojaxError)


def test_lowest_resolution_still_gives_a_closed_surface():
    V, W, F, _ = make_demo_pair(resolution=40, seed=3)
    mesh = trimesh.Trimesh(V, F, process=False)
    assert mesh.is_watertight and mesh.is_winding_consistent and mesh.volume > 0 and mesh.euler_number == 2


def _tetra(offset=(0.0, 0.0, 0.0)):
    V = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], dtype=np.float64) + offset
    F = np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]], dtype=np.int64)
    return V, F


def test_manifold_check_accepts_a_tetrahedron():
    _check_closed_manifold(*_tetra(), resolution=64)


@pytest.mark.parametrize(
    "case, message",
    [
        ("open", "edges not shared"),
        ("flipped", "edges not shared"),
        ("two", "2 connected components"),
        ("pinched", "1 pinched"),
        ("degenerate", "degenerate"),
        ("unreferenced", "unreferenced"),
    ],
)
def test_manifold_check_fires(case, message):
    V, F = _tetra()
    if case == "open":
        F = F[:3]
    elif case == "flipped":
        F = F.copy()
        F[0] = F[0, ::-1]
    elif case == "two":
        V2, F2 = _tetra((3.0, 0.0, 0.0))
        V, F = np.concatenate([V, V2]), np.concatenate([F, F2 + 4])
    elif case == "pinched":  # two tetrahedra sharing vertex 0
        V2, F2 = _tetra((-1.0, -1.0, -1.0))
        V = np.concatenate([V, V2[1:]])
        F = np.concatenate([F, np.where(F2 == 0, 0, F2 + 3)])
    elif case == "degenerate":
        V = V.copy()
        V[3] = 0.5 * (V[1] + V[2])  # face (1, 2, 3) collapses onto a segment
    elif case == "unreferenced":
        V = np.concatenate([V, [[5.0, 5.0, 5.0]]])
    with pytest.raises(ConfigError, match=message):
        _check_closed_manifold(V, F, resolution=64)
