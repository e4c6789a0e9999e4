"""Tests of geometry.geodesics: Dijkstra rows against networkx and Floyd-Warshall, the diameter estimate, balls, the row
cache, nearest sources and the pairwise base matrix.

References are built from the faces directly (not from `isojax.edge_graph`), so a wrong edge graph also fails here
(`all_pairs` in conftest.py is Floyd-Warshall on such a graph).
"""

from __future__ import annotations

import importlib
import types

import networkx as nx
import numpy as np
import pytest
from scipy.sparse import csgraph

from isojax import ConfigError, MeshGeodesics, load_mesh
from isojax.geometry.geodesics import geodesic_distances

geodesics_module = importlib.import_module("isojax.geometry.geodesics")


def face_edges(mesh) -> tuple[np.ndarray, np.ndarray]:
    """Unique undirected edges of the faces and their Euclidean lengths, straight from ``F`` and ``V``."""
    F = np.asarray(mesh.faces)
    e = np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]])
    e = np.unique(np.sort(e, axis=1), axis=0)
    w = np.linalg.norm(mesh.vertices[e[:, 0]] - mesh.vertices[e[:, 1]], axis=1)
    return e, w


def networkx_all_pairs(mesh) -> np.ndarray:
    G = nx.Graph()
    G.add_nodes_from(range(mesh.n_vertices))
    for (a, b), w in zip(*face_edges(mesh), strict=True):
        G.add_edge(int(a), int(b), weight=float(w))
    D = np.full((mesh.n_vertices, mesh.n_vertices), np.inf)
    for s, lengths in nx.all_pairs_dijkstra_path_length(G, weight="weight"):
        for t, d in lengths.items():
            D[s, t] = d
    return D


@pytest.mark.parametrize("name", ["small_icosphere", "small_blob"])
def test_rows_equal_networkx_dijkstra(name, request):
    mesh = request.getfixturevalue(name)
    ref = networkx_all_pairs(mesh)
    geo = MeshGeodesics(mesh)
    sources = np.arange(mesh.n_vertices)[::-1]
    rows = geo.rows(sources)
    assert rows.shape == (mesh.n_vertices, mesh.n_vertices)
    assert rows.dtype == np.float64
    np.testing.assert_allclose(rows, ref[sources], rtol=1e-12, atol=1e-12)


def test_rows_equal_floyd_warshall_on_box(box, all_pairs):
    ref = all_pairs(box)
    sources = np.array([0, 17, 385, 200, 17])  # a repeated source gives a repeated row
    rows = MeshGeodesics(box).rows(sources)
    np.testing.assert_allclose(rows, ref[sources], rtol=1e-12, atol=1e-12)


def test_rows_of_no_sources_is_empty(small_blob):
    rows = MeshGeodesics(small_blob).rows([])
    assert rows.shape == (0, small_blob.n_vertices)


@pytest.mark.parametrize(
    "name, within",
    [
        # A sphere is the documented worst case of the double sweep: every vertex is nearly as eccentric as any
        # other, and the graph metric's anisotropy decides which antipodal pair is longest.
        ("icosphere", 0.94),
        ("large_icosphere", 0.94),
        ("box", 0.97),
        ("capsule", 0.97),
        ("blob", 0.97),
        ("small_blob", 0.97),
    ],
)
def test_diameter_is_a_close_lower_bound(name, within, request, all_pairs):
    mesh = request.getfixturevalue(name)
    true_max = all_pairs(mesh).max()
    diam = MeshGeodesics(mesh).diameter
    assert diam <= true_max * (1 + 1e-12)
    assert diam >= within * true_max, f"{name}: diameter {diam} is {100 * (1 - diam / true_max):.1f}% below {true_max}"


def test_normalized_rows_and_one_shot(blob, geo_blob, blob_all_pairs):
    sources = [5, 100, 641]
    expected = blob_all_pairs[sources] / geo_blob.diameter
    np.testing.assert_allclose(geo_blob.normalized_rows(sources), expected, rtol=1e-12)
    np.testing.assert_allclose(geodesic_distances(blob, sources), expected, rtol=1e-12)


@pytest.mark.parametrize("cached", [False, True])
def test_ball_is_exactly_the_vertices_within_the_radius(blob, blob_all_pairs, cached):
    geo = MeshGeodesics(blob)
    rng = np.random.default_rng(0)
    for source in rng.choice(blob.n_vertices, size=6, replace=False):
        if cached:
            geo.rows([source])
        row = blob_all_pairs[source]
        d = np.sort(row)
        for q in (5, 60, 300):
            radius = 0.5 * (d[q] + d[q + 1])  # half-way between two distances: no rounding ambiguity
            idx, dist = geo.ball(int(source), radius)
            expected = np.flatnonzero(row <= radius)
            np.testing.assert_array_equal(idx, expected)
            np.testing.assert_allclose(dist, row[expected], rtol=1e-12)
    assert geo.n_cached == (6 if cached else 0)  # ball itself never fills the cache


def test_ball_includes_a_vertex_exactly_at_the_radius(blob):
    geo = MeshGeodesics(blob)
    row = MeshGeodesics(blob).rows([10])[0]
    v = int(np.argsort(row)[40])
    idx, _ = geo.ball(10, float(row[v]))
    assert v in idx
    np.testing.assert_array_equal(idx, np.flatnonzero(row <= row[v]))


def _counting_csgraph(calls: list):
    def dijkstra(*args, **kwargs):
        calls.append(np.atleast_1d(np.asarray(kwargs.get("indices"))).tolist())
        return csgraph.dijkstra(*args, **kwargs)

    return types.SimpleNamespace(dijkstra=dijkstra)


def test_rows_are_cached(blob, blob_all_pairs, monkeypatch):
    calls: list = []
    monkeypatch.setattr(geodesics_module, "csgraph", _counting_csgraph(calls))
    geo = MeshGeodesics(blob)
    first = geo.rows([3, 5, 3])
    assert calls == [[3, 5]]  # one scipy call, duplicates computed once
    assert geo.n_cached == 2
    second = geo.rows([5, 3])
    assert calls == [[3, 5]]  # nothing recomputed
    np.testing.assert_array_equal(second, first[[1, 0]])
    geo.rows([3, 7])
    assert calls == [[3, 5], [7]]  # only the missing row
    np.testing.assert_allclose(geo.rows([7])[0], blob_all_pairs[7], rtol=1e-12)
    assert not geo._rows[7].flags.writeable  # cached rows cannot be corrupted in place


def test_diameter_is_computed_once_and_survives_clear(blob, monkeypatch):
    calls: list = []
    monkeypatch.setattr(geodesics_module, "csgraph", _counting_csgraph(calls))
    geo = MeshGeodesics(blob)
    d = geo.diameter
    n_calls = len(calls)
    assert 1 <= n_calls <= 4
    assert geo.diameter == d and len(calls) == n_calls
    geo.clear()
    assert geo.n_cached == 0
    assert geo.diameter == d and len(calls) == n_calls


def test_nearest_equals_brute_force(blob, geo_blob, blob_all_pairs):
    rng = np.random.default_rng(1)
    sources = rng.choice(blob.n_vertices, size=12, replace=False)
    which, dist = geo_blob.nearest(sources)
    ref = blob_all_pairs[sources]  # [s, nv]
    np.testing.assert_array_equal(which, np.argmin(ref, axis=0))
    np.testing.assert_allclose(dist, ref.min(axis=0) / geo_blob.diameter, rtol=1e-12, atol=1e-15)
    assert np.all(which[sources] == np.arange(len(sources)))


def test_nearest_says_minus_one_where_no_source_reaches(blob):
    # The loader keeps one connected piece, so no pipeline graph has an unreachable vertex; a graph cut in two here.
    import scipy.sparse as sp

    geo = MeshGeodesics(blob)
    assert np.isfinite(geo.diameter)  # measured on the whole graph, before the cut
    g = geo.graph.tolil()
    g[7, :] = 0
    g[:, 7] = 0
    geo.graph = sp.csr_matrix(g)
    which, dist = geo.nearest([0, 50])
    assert which[7] == -1 and np.isinf(dist[7])
    assert np.all(which[np.arange(blob.n_vertices) != 7] >= 0)


def test_nearest_with_repeated_sources_points_at_the_first(geo_blob):
    which, dist = geo_blob.nearest([4, 9, 4])
    assert set(np.unique(which)) <= {0, 1}
    assert which[4] == 0 and which[9] == 1 and dist[4] == 0.0


def test_pairwise_is_symmetric_with_zero_diagonal(blob, geo_blob, blob_all_pairs):
    base_idx = np.array([0, 50, 99, 300, 451, 640])
    D = geo_blob.pairwise(base_idx)
    assert D.shape == (6, 6) and D.dtype == np.float64
    np.testing.assert_array_equal(D, D.T)
    np.testing.assert_array_equal(np.diag(D), 0.0)
    ref = blob_all_pairs[np.ix_(base_idx, base_idx)] / geo_blob.diameter
    np.testing.assert_allclose(D, ref, rtol=1e-12)
    assert D.max() <= 1.0 + 1e-9


def shuffled(mesh, seed):
    """The same surface with its vertices in a random order."""
    order = np.random.default_rng(seed).permutation(mesh.n_vertices)
    inv = np.argsort(order)
    return load_mesh((mesh.vertices[order], inv[mesh.faces]))


def test_diameter_does_not_depend_on_the_vertex_order_of_an_asymmetric_mesh(blob):
    d = MeshGeodesics(blob).diameter
    for seed in range(3):
        assert MeshGeodesics(shuffled(blob, seed)).diameter == pytest.approx(d, rel=1e-12)


def test_diameter_does_not_depend_on_the_vertex_order_of_a_symmetric_mesh(icosphere):
    d = MeshGeodesics(icosphere).diameter
    for seed in range(3):
        assert MeshGeodesics(shuffled(icosphere, seed)).diameter == pytest.approx(d, rel=1e-9)


def test_rows_split_with_worker_processes_equal_one_scipy_call(blob):
    """Rows computed partly by worker processes equal scipy's own; a worker that dies changes nothing but the time."""
    sources = np.arange(0, blob.n_vertices, 2)[:320]  # enough work (320 x 642 vertices) to be split
    with MeshGeodesics(blob, workers=1) as geo:
        ref = csgraph.dijkstra(geo.graph, directed=True, indices=sources)
        np.testing.assert_array_equal(geo.rows(sources), ref)
        assert geo._pool is not None
        for p in list(geo._pool._processes.values()):  # kill the worker: the next batch is computed anyway
            p.kill()
            p.join()
        geo.clear()
        np.testing.assert_array_equal(geo.rows(sources[::-1]), ref[::-1])
    assert geo._pool is None  # the with block stopped the workers


def test_workers_are_opt_in_and_checked(blob):
    assert MeshGeodesics(blob).workers == 0
    for bad in (-1, 1.5, "2"):
        with pytest.raises(ConfigError, match="workers"):
            MeshGeodesics(blob, workers=bad)


def test_rows_within_are_exact_below_each_limit_and_inf_beyond(blob, blob_all_pairs):
    geo = MeshGeodesics(blob)
    src = np.array([0, 9, 17, 30, 44, 9])
    limits = np.array([0.1, 0.3, 0.05, 0.6, 0.0, 0.2]) * float(blob_all_pairs.max())
    got = geo.rows_within(src, limits, groups=3)
    full = blob_all_pairs[src]
    assert got.shape == (len(src), geo.n_vertices) and geo.n_cached == 0  # nothing cached
    near = full < limits[:, None]
    np.testing.assert_allclose(got[near], full[near], rtol=1e-12)
    # a row shares its group's largest limit: exact at least that far, inf only beyond it
    assert np.all(np.isinf(got[~np.isfinite(got)])) and np.all(got[np.isfinite(got)] <= full.max())
    np.testing.assert_allclose(got[np.isfinite(got)], full[np.isfinite(got)], rtol=1e-12)
    geo.rows([17])  # a cached full row is returned whole
    np.testing.assert_allclose(geo.rows_within([17], 0.0)[0], full[2], rtol=1e-12)
