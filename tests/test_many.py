"""match_many: equal to match pair by pair, padded pairs and batch copies carry no weight, no recompilation of a
second batch, per-pair errors, processes over shapes and the disk cache, sharding over 4 forced CPU devices, the
tracked method pair by pair (its rows dropped after each pair) and over worker processes."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap

import numpy as np
import pytest

import isojax
from isojax.demo import make_demo_pair
from isojax.eval.protocol import shuffle_and_move
from isojax.many import match_many


@pytest.fixture(scope="module")
def shapes():
    p = make_demo_pair(resolution=40)
    rest = isojax.load_mesh((p.source_vertices, p.faces), name="rest")
    walk = isojax.load_mesh((p.target_vertices, p.faces), name="walk")
    return [rest, walk, shuffle_and_move(walk, seed=2).mesh]


def all_pairs(shapes):
    return [(a, b) for a in shapes for b in shapes]


def assert_same(got, want):
    np.testing.assert_array_equal(got.base_idx_src, want.base_idx_src)
    np.testing.assert_array_equal(got.base_idx_tgt, want.base_idx_tgt)
    np.testing.assert_array_equal(got.paper.perm_initial, want.paper.perm_initial)
    np.testing.assert_array_equal(got.paper.perm, want.paper.perm)
    assert got.paper.chosen == want.paper.chosen and got.paper.n_sweeps == want.paper.n_sweeps
    assert got.radius == want.radius
    np.testing.assert_array_equal(got.paper.signs, want.paper.signs)
    # float32 kernels batched by vmap round differently in the last bits.
    np.testing.assert_allclose(got.paper.sign_scores, want.paper.sign_scores, rtol=1e-4)
    for name in ("d_iso", "v_iso_max"):
        assert getattr(got, name) == pytest.approx(getattr(want, name), rel=1e-5, abs=1e-7), name
    assert got.paper.d_iso_initial == pytest.approx(want.paper.d_iso_initial, rel=1e-5, abs=1e-7)
    assert got.orientation == pytest.approx(want.orientation, nan_ok=True)
    if want.ground_truth is not None:
        for k in ("d_ground", "d_ground_initial", "d_ground_floor"):
            assert got.ground_truth[k] == pytest.approx(want.ground_truth[k], rel=1e-6), k


@pytest.mark.parametrize("config", [
    isojax.MatchConfig.paper(radius=0.12),
    isojax.MatchConfig.paper(radius=0.12, flips="orientation", assignment_solver="jax"),
    isojax.MatchConfig.paper(n_bases=30, assignment_cost="l2+curvature", greedy="batched", moves="swap"),
], ids=["paper", "orientation+jax-hungarian", "n_bases+curvature+batched+swap"])
def test_match_many_equals_match_pair_by_pair(shapes, config):
    pairs = all_pairs(shapes)  # 9 pairs, self-pairs included, one chunk padded to 16 pairs
    # (identity is the truth only between the first two, but any same-size map scores the same way in both)
    got = match_many(pairs, config, ground_truth="identity")
    assert len(got) == len(pairs)
    for (a, b), r in zip(pairs, got, strict=True):  # input order
        assert_same(r, isojax.match(a, b, config, ground_truth="identity"))
    assert set(got[0].timings) >= {"shapes", "spectral", "assignment", "greedy", "orientation", "total"}


def test_batch_padding_and_neighbours_change_nothing(shapes, count_compiles):
    config = isojax.MatchConfig.paper(radius=0.12)
    pairs = all_pairs(shapes)
    alone = match_many(pairs[1:2], config)[0]  # a batch of one
    many = match_many(pairs, config, batch_size=3)  # chunks of 3 pairs: sub-batches of 2 + 1 on a CPU
    assert_same(many[1], alone)
    np.testing.assert_array_equal(many[1].paper.perm, match_many(pairs, config)[1].paper.perm)
    # A second batch of the same bucket and batch size compiles nothing.
    with count_compiles() as c:
        match_many(pairs[::-1], config, batch_size=3)
    assert c.n == 0


def test_the_vmapped_form_of_accelerators_equals_match(shapes):
    config = isojax.MatchConfig.paper(radius=0.12, assignment_solver="jax")
    pairs = all_pairs(shapes)[:3]
    got = match_many(pairs, config, batching="vmap")  # what accelerators run, here on the CPU
    with pytest.raises(isojax.ConfigError, match="batching="):
        match_many(pairs, config, batching="fast")
    for (a, b), r in zip(pairs, got, strict=True):
        assert_same(r, isojax.match(a, b, config))


def test_a_bad_shape_fails_only_its_pairs(shapes):
    config = isojax.MatchConfig.paper(radius=0.12)
    tiny = isojax.load_mesh((np.eye(3), [[0, 1, 2]]), name="tiny")  # one triangle: too few bases
    pairs = [(shapes[0], shapes[1]), (tiny, shapes[1]), (shapes[1], tiny)]
    out = match_many(pairs, config, errors="return")
    assert isinstance(out[0], isojax.MatchResult)
    assert isinstance(out[1], isojax.ConfigError) and isinstance(out[2], isojax.ConfigError)
    assert "tiny" in str(out[1])
    with pytest.raises(isojax.ConfigError, match="tiny"):
        match_many(pairs, config)
    with pytest.raises(isojax.ConfigError, match="one per pair"):
        match_many(pairs, config, ground_truth=["identity"])


def test_processes_over_shapes_and_the_disk_cache(shapes, tmp_path, monkeypatch):
    config = isojax.MatchConfig.paper(radius=0.12)
    files = []
    for i, m in enumerate(shapes):
        files.append(tmp_path / f"s{i}.off")
        m.to_trimesh().export(files[-1])
    pairs = [(a, b) for a in files for b in files]  # paths: each file is read once
    want = match_many(pairs, config)
    cache = tmp_path / "cache"
    got = match_many(pairs, config, workers=2, cache_dir=cache)
    for g, w in zip(got, want, strict=True):
        assert_same(g, w)
    assert len(list(cache.glob("*.npz"))) == 3
    # From the cache: no Dijkstra at all (diameter, sampling balls and rows all come from the files).
    from isojax.geometry import geodesics

    calls = []
    real = geodesics.csgraph.dijkstra
    monkeypatch.setattr(geodesics.csgraph, "dijkstra", lambda *a, **k: calls.append(1) or real(*a, **k))
    again = match_many(pairs, config, cache_dir=cache)
    assert calls == []
    for g, w in zip(again, want, strict=True):
        assert_same(g, w)


_SHARDED = textwrap.dedent("""
    import json, jax, numpy as np, isojax
    from isojax.demo import make_demo_pair
    p = make_demo_pair(resolution=40)
    a = isojax.load_mesh((p.source_vertices, p.faces)); b = isojax.load_mesh((p.target_vertices, p.faces))
    pairs = [(a, b), (b, a), (a, a), (b, b), (a, b)]
    cfg = isojax.MatchConfig.paper(radius=0.12, assignment_solver="jax")
    one = isojax.match_many(pairs, cfg, devices=jax.devices()[:1])
    four = isojax.match_many(pairs, cfg, devices=jax.devices())
    print(json.dumps(dict(n=len(jax.devices()), same=[bool(np.array_equal(x.paper.perm, y.paper.perm) and
        np.array_equal(x.paper.perm_initial, y.paper.perm_initial)
        and abs(x.d_iso - y.d_iso) <= 1e-6 * max(x.d_iso, 1e-9)) for x, y in zip(one, four)])))
""")


@pytest.mark.slow
def test_sharded_over_four_cpu_devices_equals_one_device():
    env = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=4", JAX_PLATFORMS="cpu")
    out = subprocess.run([sys.executable, "-c", _SHARDED], capture_output=True, text=True, env=env, timeout=600)
    assert out.returncode == 0, out.stderr[-2000:]
    res = json.loads(out.stdout.strip().splitlines()[-1])
    assert res["n"] == 4 and all(res["same"])


def test_match_many_runs_the_soft_solver_like_match(blob):
    from isojax.eval.protocol import shuffle_and_move

    moved = shuffle_and_move(blob, seed=8).mesh
    cfg = isojax.MatchConfig.paper(radius=0.2, soft="refine")
    many = isojax.match_many([(blob, moved), (moved, blob)], cfg)
    for (a, b), r in zip([(blob, moved), (moved, blob)], many, strict=True):
        one = isojax.match(a, b, cfg)
        np.testing.assert_array_equal(r.paper.perm, one.paper.perm)


def test_the_tracked_method_pair_by_pair_keeps_only_the_shapes_rows(shapes):
    # A pair's refinement adds hundreds of Dijkstra rows to its target (30 MB at 5K vertices): match_many drops
    # them after the pair, so hundreds of pairs do not fill the memory; the maps are match's.
    geos = [isojax.MeshGeodesics(m) for m in shapes[:2]]
    pairs = [(geos[0], geos[1]), (geos[1], geos[0])]
    got = match_many(pairs)
    held = [g.n_cached for g in geos]
    for (a, b), r in zip(pairs, got, strict=True):
        want = isojax.match(a.mesh, b.mesh)
        np.testing.assert_array_equal(r.dense_map, want.dense_map)
        assert r.tracked.choice["winner"] == want.tracked.choice["winner"]
    isojax.match(*pairs[0])  # match itself keeps every row it computed
    assert geos[1].n_cached > held[1]
    keep = geos[0].cached_sources()
    geos[0].rows([0, 1, 2])
    geos[0].forget_rows_except(keep)
    assert geos[0].cached_sources() == keep


@pytest.mark.slow
def test_the_tracked_method_over_worker_processes_equals_match(shapes):
    # workers=2: the pairs over two processes pinned to one core each, every shape shipped once per worker. XLA
    # on one thread rounds its reductions otherwise than on several, as match on a machine with another number of
    # cores would: on 56 FAUST pairs 6 maps differed in 0.02-1% of their vertices (images 0.013-0.018 sqrt(area)
    # apart, median), and none from match run on one core (taskset). So: the same choice, the maps all but equal.
    pairs = [(shapes[0], shapes[1]), (shapes[1], shapes[2]), (shapes[2], shapes[0]), (shapes[0], shapes[2])]
    got = match_many(pairs, workers=2)
    for (a, b), r in zip(pairs, got, strict=True):
        want = isojax.match(a, b)
        assert np.mean(r.dense_map == want.dense_map) >= 0.99
        assert r.tracked.choice["winner"] == want.tracked.choice["winner"]
        assert r.tracked.choice["scores"] == pytest.approx(want.tracked.choice["scores"], rel=1e-3)
        assert r.repairs == want.repairs
        assert {"shapes", "hypotheses", "zoomout", "total"} <= set(r.timings)
