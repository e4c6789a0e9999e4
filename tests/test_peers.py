"""Peers (POT's Gromov-Wasserstein, pyFM's ZoomOut): exact recovery on isometric copies, valid partial injections,
the direction of ZoomOut's map, input checks and the missing-dependency message. Skipped where POT / pyFM are absent."""

from __future__ import annotations

import sys

import numpy as np
import pytest
from scipy.spatial.distance import cdist

from isojax import ConfigError, MeshGeodesics, d_iso, load_mesh, sample_bases
from isojax.demo import make_demo_pair
from isojax.eval import peers
from isojax.eval.metrics import oracle_perm


def point_metric(n: int, seed: int) -> np.ndarray:
    """``[n, n]`` Euclidean distances of an anisotropic 3D point cloud, normalised to max 1 (no symmetry)."""
    X = np.random.default_rng(seed).normal(size=(n, 3)) * np.array([3.0, 1.5, 0.5])
    D = cdist(X, X)
    return D / D.max()


def permuted(D: np.ndarray, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """``(D_tgt, truth)``: target = D relabelled by a random order; ``truth[i]`` is where source i went."""
    order = np.random.default_rng(seed).permutation(len(D))  # target a is source order[a]
    return D[np.ix_(order, order)], np.argsort(order)


def assert_partial_injection(perm: np.ndarray, n: int, m: int) -> None:
    assert perm.shape == (n,) and perm.dtype == np.int64
    assert np.all((perm >= -1) & (perm < m))
    hit = perm[perm >= 0]
    assert len(np.unique(hit)) == len(hit) == min(n, m)


# ---------------------------------------------------------------------------------------------------------------------
# Gromov-Wasserstein


GW_PEERS = [peers.gromov_wasserstein, peers.entropic_gromov_wasserstein]


@pytest.mark.parametrize("solve", GW_PEERS, ids=["gw", "entropic-gw"])
@pytest.mark.parametrize("seed", [0, 1])
def test_gw_recovers_a_relabelled_point_metric(solve, seed):
    pytest.importorskip("ot")
    D = point_metric(30, seed)
    D_tgt, truth = permuted(D, seed + 10)
    res = solve(D, D_tgt)
    np.testing.assert_array_equal(res.perm, truth)
    assert float(d_iso(D, D_tgt, res.perm)) < 1e-6
    assert res.seconds > 0 and np.isfinite(res.info["gw_distance"])


@pytest.mark.parametrize("solve", GW_PEERS, ids=["gw", "entropic-gw"])
def test_gw_recovers_relabelled_mesh_bases(solve, blob):
    pytest.importorskip("ot")
    geo = MeshGeodesics(blob)
    D = geo.pairwise(sample_bases(geo, 0.15, seed=0).base_idx)
    D_tgt, truth = permuted(D, 3)
    res = solve(D, D_tgt)
    np.testing.assert_array_equal(res.perm, truth)
    # Exact GW ends on a vertex of the coupling polytope (a permutation); entropic GW keeps some blur.
    assert res.info["assigned_mass"] > (0.999 if solve is peers.gromov_wasserstein else 0.5)


@pytest.mark.parametrize("solve", GW_PEERS, ids=["gw", "entropic-gw"])
@pytest.mark.parametrize("n, m", [(30, 20), (20, 30)])
def test_gw_rectangular_is_a_partial_injection(solve, n, m):
    pytest.importorskip("ot")
    D = point_metric(max(n, m), 4)
    res = solve(D[:n, :n], D[:m, :m][::-1, ::-1])
    assert_partial_injection(res.perm, n, m)
    assert np.sum(res.perm < 0) == max(n - m, 0)


@pytest.mark.parametrize("solve", GW_PEERS, ids=["gw", "entropic-gw"])
def test_gw_masks_drop_padding(solve):
    pytest.importorskip("ot")
    D = point_metric(20, 5)
    D_tgt, truth = permuted(D, 6)
    pad = np.zeros((24, 24))
    pad[:20, :20] = D
    pad_t = np.zeros((26, 26))
    pad_t[:20, :20] = D_tgt
    res = solve(pad, pad_t, mask_src=np.arange(24) < 20, mask_tgt=np.arange(26) < 20)
    np.testing.assert_array_equal(res.perm[:20], truth)
    np.testing.assert_array_equal(res.perm[20:], -1)


def test_entropic_gw_reports_epsilon_and_rejects_bad_ones():
    pytest.importorskip("ot")
    D = point_metric(15, 7)
    assert peers.entropic_gromov_wasserstein(D, D).info["epsilon"] == 1e-2
    assert peers.entropic_gromov_wasserstein(D, D, epsilon=0.05).info["epsilon"] == 0.05
    with pytest.raises(ConfigError, match="must be positive"):
        peers.entropic_gromov_wasserstein(D, D, epsilon=0.0)
    with pytest.raises(ConfigError, match="too small"):  # Sinkhorn underflows to NaN
        peers.entropic_gromov_wasserstein(D, D, epsilon=1e-5)


@pytest.mark.parametrize(
    "bad, match", [(np.zeros((3, 4)), "square"), (np.full((3, 3), np.nan), "finite"), (np.zeros((0, 0)), "square")]
)
def test_gw_rejects_bad_matrices(bad, match):
    pytest.importorskip("ot")
    with pytest.raises(ConfigError, match=match):
        peers.gromov_wasserstein(bad, point_metric(3, 0))
    with pytest.raises(ConfigError, match="mask"):
        peers.gromov_wasserstein(point_metric(3, 0), point_metric(3, 0), mask_src=np.ones(4, bool))


# ---------------------------------------------------------------------------------------------------------------------
# ZoomOut

FAST = dict(k_init=20, k_final=40, subsample=None)  # small sizes keep each run under a second on the demo mesh


@pytest.fixture(scope="module")
def demo():
    return make_demo_pair(resolution=40)


@pytest.fixture(scope="module")
def shuffled_self(demo):
    """The demo's rest pose and a copy with shuffled vertex order, bases whose images are target bases, and truth."""
    V, F = demo.source_vertices, demo.faces
    rng = np.random.default_rng(0)
    order = rng.permutation(len(V))  # target vertex a is source vertex order[a]
    inv = np.argsort(order)
    src, tgt = load_mesh((V, F)), load_mesh((V[order], inv[F]))
    base_idx_src = sample_bases(MeshGeodesics(src), 0.1, seed=0).base_idx
    base_idx_tgt = inv[base_idx_src][rng.permutation(len(base_idx_src))]
    where = np.full(len(V), -1)
    where[base_idx_tgt] = np.arange(len(base_idx_tgt))
    truth = where[inv[base_idx_src]]  # the target base that is source base i's own vertex
    rows = MeshGeodesics(tgt).normalized_rows(base_idx_tgt)
    return src, tgt, base_idx_src, base_idx_tgt, rows, truth, inv


@pytest.mark.slow
@pytest.mark.parametrize("kw", [FAST, {}], ids=["small", "defaults"])
def test_zoomout_maps_source_to_target_on_a_shuffled_copy(shuffled_self, kw):
    pytest.importorskip("pyFM")
    src, tgt, base_idx_src, base_idx_tgt, rows, truth, inv = shuffled_self
    res = peers.zoomout(src, tgt, base_idx_src, base_idx_tgt, rows, **kw)
    # Direction: images are target vertices inv[s] of source vertex s (the reverse map would give order[s]).
    assert np.mean(res.info["images"] == inv[base_idx_src]) >= 0.9
    assert np.mean(res.perm == truth) >= 0.9
    assert res.perm.dtype == np.int64 and np.all((res.perm >= 0) & (res.perm < len(base_idx_tgt)))
    assert res.info["n_distinct"] == len(np.unique(res.perm))
    # The map read at every vertex: the images are its entries at the bases, and it is the shuffle almost everywhere.
    np.testing.assert_array_equal(res.info["dense"][base_idx_src], res.info["images"])
    assert np.mean(res.info["dense"] == inv) >= 0.9


@pytest.mark.slow
def test_zoomout_on_a_bent_pose(demo):
    pytest.importorskip("pyFM")
    F = demo.faces
    src, tgt = load_mesh((demo.source_vertices, F)), load_mesh((demo.target_vertices, F))  # identity ground truth
    geo_t = MeshGeodesics(tgt)
    base_idx_src = sample_bases(MeshGeodesics(src), 0.1, seed=0).base_idx
    base_idx_tgt = sample_bases(geo_t, 0.1, seed=1).base_idx
    rows = geo_t.normalized_rows(base_idx_tgt)
    res = peers.run_peer(
        "zoomout", mesh_src=src, mesh_tgt=tgt, base_idx_src=base_idx_src, base_idx_tgt=base_idx_tgt, tgt_rows=rows,
        **FAST,
    )
    oracle = np.asarray(oracle_perm(rows[:, base_idx_src].T))  # the target base nearest each true image
    assert np.mean(res.perm == oracle) >= 0.8
    err = geo_t.normalized_rows(base_idx_src)[np.arange(len(base_idx_src)), res.info["images"]]
    assert np.median(err) < 0.02


def test_zoomout_rejects_bad_inputs(shuffled_self):
    pytest.importorskip("pyFM")
    src, tgt, base_idx_src, base_idx_tgt, rows, _, _ = shuffled_self
    with pytest.raises(ConfigError, match="D_tgt_rows"):
        peers.zoomout(src, tgt, base_idx_src, base_idx_tgt, rows[:, :10])
    with pytest.raises(ConfigError, match="multiple of step"):
        peers.zoomout(src, tgt, base_idx_src, base_idx_tgt, rows, k_init=20, k_final=41, step=2)
    with pytest.raises(ConfigError, match="base_idx_src"):
        peers.zoomout(src, tgt, np.array([src.n_vertices]), base_idx_tgt, rows)
    with pytest.raises(ConfigError, match="descriptor"):
        peers.zoomout(src, tgt, base_idx_src, base_idx_tgt, rows, descriptor="SHOT")
    with pytest.raises(ConfigError, match="mesh_src"):
        peers.zoomout(object(), tgt, base_idx_src, base_idx_tgt, rows)


# ---------------------------------------------------------------------------------------------------------------------
# Entry point and optional dependencies


def test_run_peer_dispatches_and_checks_inputs():
    pytest.importorskip("ot")
    D = point_metric(12, 8)
    D_tgt, truth = permuted(D, 9)
    assert set(peers.PEERS) == {"gw", "entropic-gw", "ott-gw", "zoomout", "zoomout-orient"}
    np.testing.assert_array_equal(peers.run_peer("gw", D_src=D, D_tgt=D_tgt).perm, truth)
    res = peers.run_peer("entropic-gw", D_src=D, D_tgt=D_tgt, epsilon=0.02, mesh_src="ignored")
    assert res.info["epsilon"] == 0.02
    with pytest.raises(ConfigError, match="unknown peer 'sinkhorn'"):
        peers.run_peer("sinkhorn", D_src=D, D_tgt=D_tgt)
    with pytest.raises(ConfigError, match="needs D_tgt"):
        peers.run_peer("gw", D_src=D)
    with pytest.raises(ConfigError, match="needs mesh_src, mesh_tgt, base_idx_src, base_idx_tgt, tgt_rows"):
        peers.run_peer("zoomout", D_src=D, D_tgt=D_tgt)


@pytest.mark.parametrize(
    "module, name, call",
    [
        ("ot", "gw", lambda: peers.gromov_wasserstein(np.zeros((2, 2)), np.zeros((2, 2)))),
        ("ot", "entropic-gw", lambda: peers.entropic_gromov_wasserstein(np.zeros((2, 2)), np.zeros((2, 2)))),
        ("pyFM", "zoomout", lambda: peers.zoomout(None, None, [0], [0], np.zeros((1, 1)))),
    ],
)
def test_missing_dependency_names_the_pip_command(monkeypatch, module, name, call):
    monkeypatch.setitem(sys.modules, module, None)  # makes `import module` raise ImportError
    with pytest.raises(ConfigError, match=f"peer '{name}' needs") as e:
        call()
    assert 'pip install "isojax[peers]"' in str(e.value)
    assert "\n" not in str(e.value)
