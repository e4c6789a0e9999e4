"""The default (tracked) method: hypotheses tracked coarse to fine, vertex refinement and the dense map.

Its promises: the choice among hypotheses never sees the ground truth; a shape matched to its own shuffled, rigidly
moved copy comes back exactly (bases within 0.05r, the dense map equal to the shuffle on at least 99% of vertices);
vertex refinement never raises the fit residual; the paper's preset still gives the paper's maps, bit for bit.
"""

from __future__ import annotations

import json
from pathlib import Path

import jax.numpy as jnp
import numpy as np
import pytest

import isojax
from isojax.config import ChoiceWeights
from isojax.eval.groundtruth import VertexMap
from isojax.eval.protocol import shuffle_and_move
from isojax.geometry.mesh import inverse_permutation
from isojax.tracked.choice import choose
from isojax.tracked.dense import anchor_weights, refine_vertices, trilaterate

HERE = Path(__file__).parent


@pytest.fixture(scope="module")
def demo(demo48):
    return demo48


@pytest.fixture(scope="module")
def demo_result(demo48_tracked):
    return demo48_tracked


def test_the_default_is_the_tracked_method_with_a_dense_map(demo, demo_result):
    r = demo_result
    assert r.config.method == "tracked" and isojax.MatchConfig.paper().method == "paper"
    assert r.dense_map.shape == (demo[0].n_vertices,) and r.dense_map.min() >= 0
    np.testing.assert_array_equal(r.images, r.dense_map[r.base_idx_src])  # base images = the dense map's
    assert r.paper is None and not r.tracked.exact_isometry  # a pose pair is no exact isometry
    c = r.tracked.choice
    assert c["winner"] == r.tracked.winner and c["winner"] in c["survivors"] and len(r.tracked.hypotheses) == 16
    assert set(r.tracked.survivor_maps) == set(c["survivors"])
    np.testing.assert_array_equal(r.tracked.survivor_maps[c["winner"]], r.dense_map)
    assert (c["runner_up"] == -1) == (len(c["survivors"]) == 1) and c["margin"] >= 0
    # The demo poses are a near-isometry without symmetry: the map is right at the bases and densely.
    g = r.ground_truth
    assert g["d_ground"] < 0.2 * r.radius and g["d_ground"] < g["d_ground_floor"]
    assert g["dense_mean"] < 0.02 and g["dense_within_005"] > 0.85
    d = r.to_dict()
    assert "dense_map" not in d and "choice" in d["tracked"] and len(r.to_dict(dense=True)["dense_map"]) == \
        demo[0].n_vertices


def test_zoomout_finishes_the_best_few_on_their_trilaterated_maps(demo, demo_result):
    # ZoomOut of a survivor does not depend on the others: a finished map is the same whichever survivors are
    # finished, and with zoomout_all the evidence of the finished maps is that of the run that finishes all.
    j = 3
    full = isojax.match(demo[0], demo[1], isojax.MatchConfig(
        tracked=isojax.TrackedOptions(zoomout_gap=None))).tracked  # all 4 finished
    assert isojax.TrackedOptions().zoomout_top >= len(full.choice["survivors"])
    top = isojax.match(demo[0], demo[1], isojax.MatchConfig(
        tracked=isojax.TrackedOptions(zoomout_top=j, zoomout_gap=None))).tracked
    both = isojax.match(demo[0], demo[1], isojax.MatchConfig(
        tracked=isojax.TrackedOptions(zoomout_top=j, zoomout_gap=None, zoomout_all=True))).tracked
    survivors = full.choice["survivors"]
    assert len(survivors) > j and top.choice["survivors"] == both.choice["survivors"] == survivors
    assert full.choice["contenders"] == survivors and "trilateration_scores" not in full.choice
    c = top.choice
    assert sorted(c["trilateration_scores"], key=c["trilateration_scores"].get)[:j] == [str(h) for h in
                                                                                        c["contenders"]]
    assert c["winner"] in c["contenders"] and set(c["scores"]) == {str(h) for h in c["contenders"]}
    # The trilaterated maps' evidence is reported and gives their scores (a record can replay any weights).
    tri_terms = {int(h): t for h, t in c["trilateration_terms"].items()}
    assert set(tri_terms) == set(survivors) and all(set(t) == set(ChoiceWeights().as_dict())
                                                     for t in tri_terms.values())
    replay = choose(tri_terms, isojax.TrackedOptions().weights, survivors).scores
    assert replay == pytest.approx({int(h): v for h, v in c["trilateration_scores"].items()})
    assert both.choice["zoomout_terms"] == full.choice["terms"] and "zoomout_terms" not in c
    assert {k: both.choice[k] for k in ("winner", "margin", "contenders")} == \
        {k: c[k] for k in ("winner", "margin", "contenders")}
    for h, m in full.survivor_maps.items():
        np.testing.assert_array_equal(both.survivor_maps[h], m)
        same = np.array_equal(top.survivor_maps[h], m)
        assert same == (h in c["contenders"])  # the others keep their trilaterated maps
    assert c["winner"] == full.choice["winner"]  # on the demo pair the two rules agree
    # The default: the survivors within zoomout_gap of the best on their trilaterated maps are finished.
    gap = demo_result.tracked.choice
    tri = {int(h): v for h, v in gap["trilateration_scores"].items()}
    g = isojax.TrackedOptions().zoomout_gap
    assert gap["contenders"] == sorted((h for h in tri if tri[h] - min(tri.values()) <= g), key=tri.get)
    assert gap["contenders"][0] == int(min(tri, key=tri.get)) and gap["winner"] == full.choice["winner"]
    np.testing.assert_array_equal(demo_result.dense_map, full.survivor_maps[full.choice["winner"]])
    one = isojax.match(demo[0], demo[1], isojax.MatchConfig(tracked=isojax.TrackedOptions(zoomout_top=1))).tracked
    scores = one.choice["trilateration_scores"]
    assert one.choice["winner"] == int(min(scores, key=scores.get)) and one.choice["contenders"] == [one.choice[
        "winner"]]
    assert one.choice["margin"] == pytest.approx(sorted(scores.values())[1] - sorted(scores.values())[0])


def test_a_pair_of_point_clouds_is_chosen_with_the_cloud_weights(demo):
    clouds = [isojax.load_mesh(np.asarray(m.vertices), name=m.name) for m in demo]
    c = isojax.match(*clouds).tracked.choice
    tri = {int(h): t for h, t in c["trilateration_terms"].items()}
    scores = {int(h): v for h, v in c["trilateration_scores"].items()}
    assert len(tri) > 1
    assert choose(tri, isojax.TrackedOptions().cloud_weights, list(tri)).scores == pytest.approx(scores)
    assert choose(tri, isojax.TrackedOptions().weights, list(tri)).scores != pytest.approx(scores)


def test_a_pair_of_point_clouds_lets_more_survivors_through_within_the_ratio(demo):
    """Clouds: the 4 survivors of the plain rule, then up to cloud_survivors in all within cloud_survivor_ratio x the
    best fine D_iso; a mesh pair keeps its 4 whatever the cloud options."""
    clouds = [isojax.load_mesh(np.asarray(m.vertices), name=m.name) for m in demo]

    def survivors(pair, **options):
        t = isojax.match(*pair, isojax.MatchConfig(tracked=isojax.TrackedOptions(**options))).tracked
        return t.choice["survivors"], t.hypotheses

    four, _ = survivors(clouds, cloud_survivors=4)
    anything, hyps = survivors(clouds, cloud_survivor_ratio=None)
    within, _ = survivors(clouds)
    assert len(four) == 4 and anything[:4] == four and len(anything) > 4
    best = hyps[anything[0]]["d_iso_fine"]
    ratio = isojax.TrackedOptions().cloud_survivor_ratio
    assert within == four + [h for h in anything[4:] if hyps[h]["d_iso_fine"] <= ratio * best]
    meshes, _ = survivors(demo, cloud_survivor_ratio=None)
    assert len(meshes) == isojax.TrackedOptions().survivors


def test_the_choices_evidence_reads_only_the_eigenpairs_its_weights_were_fitted_with(demo):
    # ZoomOut reads n_eigenpairs (120) but the choice's WKS and commutativity read the first choice_eigenpairs (80):
    # eigenpairs past them, and a functional map's entries past them, change no term; one below them does.
    from isojax.geometry.laplacian import Spectrum, spectrum
    from isojax.tracked.choice import evidence
    from isojax.tracked.dense import zoomout_inputs

    src, tgt = demo
    geo_s, geo_t = isojax.MeshGeodesics(src), isojax.MeshGeodesics(tgt)
    config = isojax.MatchConfig()
    k, K = config.tracked.evidence_k, config.tracked.n_eigenpairs
    assert (k, K) == (80, 120)
    ss, st = spectrum(src, K), spectrum(tgt, K)
    rng = np.random.default_rng(0)

    def changed(s: Spectrum, cols) -> Spectrum:
        lam, phi = s.evals.copy(), s.evecs.copy()
        lam[cols] *= 1.7
        phi[:, cols] = rng.standard_normal((len(phi), len(lam[cols])))
        return Spectrum(lam, phi, s.mass)

    rows = geo_s.rows(np.arange(0, src.n_vertices, 97)) / geo_s.diameter
    zo = zoomout_inputs(ss, st, tgt, n_neighbors=16, n_subsample=200, seed=0, dtype=np.float32)
    d = rng.integers(0, tgt.n_vertices, src.n_vertices)
    C = rng.standard_normal((K, K))
    C_past = C.copy()
    C_past[k:, :], C_past[:, k:] = 7.0, -3.0

    def terms(s_src, s_tgt, C_):
        return evidence(geo_s, geo_t, s_src, s_tgt, rows, zo, [d], [C_], 0.1, config)[0]

    base = terms(ss, st, C)
    assert terms(changed(ss, slice(k, K)), changed(st, slice(k, K)), C_past) == base
    below = terms(changed(ss, slice(k - 1, k)), st, C)
    assert below["wks"] != base["wks"] and below["commutativity"] != base["commutativity"]


def test_the_winner_is_finished_again_in_wider_neighbourhoods_after_the_choice(demo):
    # winner_reference below the source's resolution: the choice is made on the maps of the usual neighbourhoods (its
    # report and the losers' maps unchanged), and only the winner's dense map is ZoomOut's in wider ones.
    n = demo[0].n_vertices

    def run(**kw):
        return isojax.match(demo[0], demo[1], isojax.MatchConfig(tracked=isojax.TrackedOptions(**kw)),
                            ground_truth="identity")

    base = run(winner_reference=None, winner_neighbors=128).tracked  # no second ZoomOut
    opts = isojax.TrackedOptions(winner_reference=n // 2, winner_neighbors=128)
    assert opts.winner_neighbor_count(n, n) == 2 * opts.zoomout_neighbor_count(n, n) == 256
    wide = run(**{k: getattr(opts, k) for k in ("winner_reference", "winner_neighbors")})
    assert wide.tracked.choice == base.choice
    w = base.choice["winner"]
    for h, m in base.survivor_maps.items():
        assert np.array_equal(wide.tracked.survivor_maps[h], m) == (h != w)
    np.testing.assert_array_equal(wide.dense_map, wide.tracked.survivor_maps[w])
    assert wide.ground_truth["dense_mean"] < 0.02
    # the same neighbourhoods asked for by count give the same map
    np.testing.assert_array_equal(run(winner_reference=None, winner_neighbors=256).dense_map, wide.dense_map)
    # a lone contender (zoomout_top=1) skips the usual ZoomOut and gets the same wider map as when it wins among all
    lone = isojax.match(demo[0], demo[1], isojax.MatchConfig(tracked=opts.replace(zoomout_top=1))).tracked
    assert lone.choice["contenders"] == [w]
    np.testing.assert_array_equal(lone.survivor_maps[w], wide.tracked.survivor_maps[w])
    # at or above the source's resolution, with the usual count, nothing changes
    np.testing.assert_array_equal(run(winner_reference=n, winner_neighbors=128).dense_map,
                                  base.survivor_maps[w])


def test_the_choice_uses_no_ground_truth(demo, demo_result):
    # A ground truth permuted at random (a wrong one) scores differently but changes nothing in the map.
    n = demo[0].n_vertices
    wrong = VertexMap(np.arange(n), np.random.default_rng(0).permutation(n), "wrong")
    a = isojax.match(demo[0], demo[1], ground_truth=wrong)
    b = isojax.match(demo[0], demo[1])
    for r in (a, b):
        np.testing.assert_array_equal(r.dense_map, demo_result.dense_map)
        np.testing.assert_array_equal(r.images, demo_result.images)
        assert r.tracked.winner == demo_result.tracked.winner
    assert a.ground_truth["d_ground"] > 10 * demo_result.ground_truth["d_ground"]
    assert b.ground_truth is None


def _self_match(mesh, seed=0, **config):
    moved = shuffle_and_move(mesh, seed=seed)
    inv = inverse_permutation(moved.order)  # source vertex v is moved vertex inv[v]
    truth = VertexMap(np.arange(mesh.n_vertices), inv, "shuffle")
    r = isojax.match(mesh, moved.mesh, isojax.MatchConfig(seed=seed, **config), ground_truth=truth)
    return r, inv


def test_a_shape_matched_to_its_shuffled_moved_copy_comes_back(demo):
    r, inv = _self_match(demo[0])
    assert r.ground_truth["d_ground"] <= 0.05 * r.radius
    assert np.mean(r.dense_map == inv) >= 0.99
    assert r.tracked.exact_isometry  # a relabelled copy is an exact isometry: the snap fired
    # Without the snap the map is close, not exact; the snap only moves vertices onto exact fits.
    off, _ = _self_match(demo[0], tracked=isojax.TrackedOptions(exact_isometry=False))
    assert not off.tracked.exact_isometry and off.config.tracked.exact_isometry is False
    assert np.mean(off.dense_map == inv) < np.mean(r.dense_map == inv)
    assert off.ground_truth["dense_mean"] < 0.05  # measured 0.024 (the snap takes it to 0.000)


def test_the_exact_isometry_snap_changes_nothing_on_a_pose_pair(demo, demo_result):
    off = isojax.match(demo[0], demo[1], isojax.MatchConfig(tracked=isojax.TrackedOptions(exact_isometry=False)))
    assert not demo_result.tracked.exact_isometry
    np.testing.assert_array_equal(off.dense_map, demo_result.dense_map)
    assert "exact" not in off.timings and "exact" in demo_result.timings


@pytest.mark.slow
@pytest.mark.parametrize("path", ["faust_5k_bcicp/vtx_5k/tr_reg_000.off", "tosca_isometric_5k_bcicp/vtx_5k/wolf0.off"])
def test_a_real_shape_matched_to_its_shuffled_moved_copy_comes_back(data_dir, path):
    r, inv = _self_match(isojax.load_mesh(data_dir / path), seed=1)
    assert r.ground_truth["d_ground"] <= 0.05 * r.radius
    assert np.mean(r.dense_map == inv) >= 0.99


def test_the_dense_map_of_a_mesh_onto_itself_is_the_identity(demo):
    r = isojax.match(demo[0], demo[0])
    np.testing.assert_array_equal(r.dense_map, np.arange(demo[0].n_vertices))
    # The trilateration alone, from exact landmarks (every vertex's distances to them are exact): the identity.
    geo = isojax.MeshGeodesics(demo[0])
    lm = isojax.sample_bases(geo, 0.08, seed=0).base_idx
    S = geo.normalized_rows(lm).astype(np.float32)
    D = geo.pairwise(lm).astype(np.float32)
    img, cost = trilaterate(jnp.asarray(S), jnp.asarray(S), jnp.ones(len(lm), bool), jnp.asarray(D), n_cand=256)
    np.testing.assert_array_equal(np.asarray(img), np.arange(demo[0].n_vertices))
    assert float(np.max(cost)) < 1e-6


def test_vertex_refinement_never_raises_the_residual(demo):
    geo_s, geo_t = isojax.MeshGeodesics(demo[0]), isojax.MeshGeodesics(demo[1])
    src = isojax.sample_bases(geo_s, 0.1, seed=0).base_idx
    rng = np.random.default_rng(1)
    for trial in range(3):
        # images: the true ones, pushed to random nearby vertices (and two far off), as a coarse map leaves them
        img = np.array([rng.choice(np.flatnonzero(geo_t.rows([v])[0] <= 0.08 * geo_t.diameter)) for v in src])
        img[:2] = rng.integers(0, demo[1].n_vertices, 2)
        mask = jnp.asarray(rng.random(len(src)) > 0.1 * trial)
        D_S = jnp.asarray(geo_s.pairwise(src), jnp.float32)
        W = anchor_weights(D_S, mask, 0.15 if trial else None)
        rows = jnp.asarray(geo_t.normalized_rows(img), jnp.float32)
        res = refine_vertices(rows, D_S, W, mask, n_cand=128)
        cost, old = np.asarray(res.cost), np.asarray(res.cost_old)
        assert np.all(cost <= old + 1e-7)
        assert np.all(np.asarray(res.img)[~np.asarray(mask)] == img[~np.asarray(mask)])
        assert np.mean(cost) < np.mean(old)  # and it does move the perturbed images


def test_the_paper_preset_gives_the_papers_maps_exactly(demo):
    # Maps recorded from isojax before the tracked method existed (MatchConfig() was then the paper's method), on the
    # demo pair at resolution 48 against a shuffled, moved target: the preset must reproduce them bit for bit.
    want = json.loads((HERE / "data" / "paper_maps_demo48.json").read_text())
    tgt = shuffle_and_move(demo[1], seed=3).mesh
    for key, maps in want.items():
        seed, flips = (part.split("=")[1] for part in key.split(","))
        r = isojax.match(demo[0], tgt, isojax.MatchConfig.paper(seed=int(seed), flips=flips))
        for name, values in maps.items():
            got = getattr(r.paper, name) if name in ("perm", "perm_initial") else getattr(r, name)
            np.testing.assert_array_equal(got, values, err_msg=f"{key}: {name}")
        assert r.dense_map is None and r.tracked is None


def test_paper_only_options_are_refused_by_the_tracked_method_in_one_line():
    for change in ({"flips": "orientation"}, {"soft": "refine"}, {"assignment_cost": "l2+curvature"},
                   {"flip_candidates": 8}):
        with pytest.raises(isojax.ConfigError, match=r"option of the paper's method; use MatchConfig.paper\(") as e:
            isojax.MatchConfig(**change)
        assert "\n" not in str(e.value)
        assert isojax.MatchConfig.paper(**change).method == "paper"


def test_the_tracked_method_hands_its_assignment_solver_to_every_initial_matching(demo, monkeypatch):
    from isojax.stages import batch
    from isojax.tracked import hypotheses

    seen = []

    def spy(cost, mask_src, mask_tgt, solver="scipy"):
        seen.append((np.asarray(cost).shape[0], solver))
        return batch.assign_all(cost, mask_src, mask_tgt, solver)

    monkeypatch.setattr(hypotheses, "assign_all", spy)
    cfg = isojax.MatchConfig(assignment_solver="jax")
    assert cfg.method == "tracked"
    hypotheses.build_coarse(hypotheses.make_level(*(isojax.MeshGeodesics(m) for m in demo),
                                                  *(isojax.sample_bases(isojax.MeshGeodesics(m), 0.1, seed=s)
                                                    for s, m in enumerate(demo))), cfg)
    assert seen == [(cfg.n_hypotheses, "jax")]


def test_a_report_with_a_dense_map_reads_back(tmp_path, demo_result):
    from isojax._files import json_text

    path = tmp_path / "out.json"
    path.write_text(json_text(demo_result.to_dict(dense=True)))
    back = isojax.load_result(path)
    np.testing.assert_array_equal(back.dense_map, demo_result.dense_map)
    assert back.tracked.choice == json.loads(json_text(demo_result.tracked.choice))
    assert back.config == demo_result.config
    assert back.ground_truth["dense_mean"] == pytest.approx(demo_result.ground_truth["dense_mean"])


def test_match_many_runs_the_tracked_method_like_match(demo, demo_result):
    # match_many prepares each shape once (bases, rows) and runs the method on them; match samples and computes its
    # own. The same maps, and with a ground truth the same scores; the other direction is matched too.
    many = isojax.match_many([(demo[0], demo[1]), (demo[1], demo[0])], ground_truth="identity")
    r = many[0]
    np.testing.assert_array_equal(r.dense_map, demo_result.dense_map)
    np.testing.assert_array_equal(r.images, demo_result.images)
    np.testing.assert_array_equal(r.base_idx_tgt, demo_result.base_idx_tgt)
    assert r.tracked.winner == demo_result.tracked.winner
    assert r.ground_truth["dense_mean"] == pytest.approx(demo_result.ground_truth["dense_mean"])
    back = many[1]
    assert back.method == "tracked" and back.ground_truth["dense_mean"] < 0.02
    assert set(r.timings) >= {"shapes", "hypotheses", "dense", "ground_truth", "total"}


def _write_off(path, mesh):
    lines = ["OFF", f"{mesh.n_vertices} {len(mesh.faces)} 0"]
    lines += [" ".join(f"{x:.17g}" for x in v) for v in mesh.vertices]
    path.write_text("\n".join(lines + [f"3 {a} {b} {c}" for a, b, c in mesh.faces]) + "\n")
    return str(path)


def test_the_cli_writes_the_dense_map_and_exports_the_pair(tmp_path, demo, capsys):
    from isojax.cli import main

    src, tgt = _write_off(tmp_path / "a.off", demo[0]), _write_off(tmp_path / "b.off", demo[1])
    out = tmp_path / "out.json"
    assert main(["match", src, tgt, "-o", str(out), "--dense", "--export", str(tmp_path / "pair"), "-q"]) == 0
    d = json.loads(out.read_text())
    assert len(d["dense_map"]) == demo[0].n_vertices and d["config"]["method"] == "tracked"
    assert d["images"] == [d["dense_map"][i] for i in d["base_idx_src"]]
    for name in ("source.ply", "target.ply", "pair.png"):
        assert (tmp_path / "pair" / name).stat().st_size > 0
    import trimesh

    ply = trimesh.load(tmp_path / "pair" / "target.ply", process=False)
    assert len(ply.vertices) == demo[1].n_vertices and ply.visual.vertex_colors.shape == (demo[1].n_vertices, 4)
    # The paper's preset maps bases only: asking it for a dense map is a one-line error, and writes nothing.
    capsys.readouterr()
    out2 = tmp_path / "paper.json"
    assert main(["match", src, tgt, "-o", str(out2), "--preset", "paper", "--dense"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("isojax: error: --dense needs a dense map") and "\n" not in err and not out2.exists()
    assert main(["match", src, tgt, "-o", str(out2), "--preset", "paper", "-q"]) == 0
    assert json.loads(out2.read_text())["config"]["method"] == "paper" and "dense_map" not in out2.read_text()
    # A paper-only flag without the preset: one line naming the fix.
    assert main(["match", src, tgt, "--flips", "orientation"]) == 2
    assert "--preset paper" in capsys.readouterr().err


def test_the_pick_is_flagged_ambiguous_by_its_curvature_disagreement_on_the_shapes_own_scale(demo, demo_result):
    from isojax.geometry.laplacian import curvature_spread

    c = demo_result.tracked.choice
    spread = 0.5 * (curvature_spread(demo[0]) + curvature_spread(demo[1]))
    assert c["ambiguity"] == pytest.approx(c["terms"][str(c["winner"])]["curvature_median"] / spread)
    assert c["ambiguous"] is (c["ambiguity"] >= isojax.TrackedOptions().ambiguity_threshold)
    assert demo_result.ambiguous is c["ambiguous"] is False  # a right pick on a smooth pair
    flag_only = isojax.TrackedOptions(ambiguity_threshold=0.0, ambiguity_repick=False)
    low = isojax.match(demo[0], demo[1], isojax.MatchConfig(tracked=flag_only))
    assert low.ambiguous is True and low.tracked.choice["ambiguity"] == pytest.approx(c["ambiguity"])
    np.testing.assert_array_equal(low.dense_map, demo_result.dense_map)  # a flag alone: the map is the same
    assert "rechosen_from" not in low.tracked.choice
    # The second look: every survivor finished, the lowest median curvature disagreement wins.
    assert flag_only == isojax.TrackedOptions(ambiguity_threshold=0.0)  # the second look is an option, off
    look = isojax.match(demo[0], demo[1], isojax.MatchConfig(tracked=isojax.TrackedOptions(
        ambiguity_threshold=0.0, ambiguity_repick=True)))
    every = isojax.match(demo[0], demo[1], isojax.MatchConfig(tracked=isojax.TrackedOptions(zoomout_all=True)))
    terms = every.tracked.choice["zoomout_terms"]
    best = min(terms, key=lambda h: (terms[h]["curvature_median"], int(h)))
    lc = look.tracked.choice
    assert lc["winner"] == int(best) and lc["ambiguous"] is True
    assert lc.get("rechosen_from", lc["winner"]) == c["winner"]  # set where the second look changed the pick
    np.testing.assert_array_equal(look.dense_map, every.tracked.survivor_maps[lc["winner"]])
    runner = demo_result.runner_up_map
    assert runner is demo_result.tracked.survivor_maps[c["runner_up"]] and runner.shape == demo_result.dense_map.shape
    read = isojax.MatchResult.from_dict(json.loads(json.dumps(demo_result.to_dict())))
    assert read.ambiguous is False and read.runner_up_map is None  # the flag reads back; the maps are not kept


def test_the_cli_warns_of_an_ambiguous_pick_and_keeps_the_runner_up(tmp_path, demo, demo_result, capsys,
                                                                      monkeypatch):
    import isojax.tracked.method
    from isojax.cli import main

    monkeypatch.setattr(isojax.tracked.method, "ambiguity", lambda *a: 9.0)
    src, tgt = _write_off(tmp_path / "a.off", demo[0]), _write_off(tmp_path / "b.off", demo[1])
    out = tmp_path / "out.json"
    assert main(["match", src, tgt, "-o", str(out), "--dense", "--keep-runner-up", "-q"]) == 0
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(f"isojax: warning: {src} -> {tgt}: the pick may be a symmetric flip")
    assert "9.00 x" in err[0] and "runner_up_map" in err[0]
    d = json.loads(out.read_text())
    assert d["tracked"]["choice"]["ambiguous"] is True and len(d["runner_up_map"]) == demo[0].n_vertices
    assert d["runner_up_map"] != d["dense_map"]
    assert main(["match", src, tgt, "--keep-runner-up", "-q"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("isojax: error: --keep-runner-up") and "add --dense" in err and "\n" not in err


@pytest.mark.slow
def test_the_second_look_on_an_ambiguous_pick_takes_the_survivor_that_agrees_best_with_the_curvature(data_dir):
    # FAUST tr_reg_006 -> tr_reg_010 (two people) in the files' order: a whole-body confusion (docs/results.md
    # section 0), where the second look changes the winner. Its ambiguity is 1.08 since ZoomOut's final search starts
    # from the subsample's images (1.12 before), so the flag is set lower here: this tests the second look.
    folder = data_dir / "faust_5k_bcicp" / "vtx_5k"
    pair = folder / "tr_reg_006.off", folder / "tr_reg_010.off"

    def options(**kw):
        return isojax.MatchConfig(tracked=isojax.TrackedOptions(ambiguity_threshold=1.05, **kw))

    first = isojax.match(*pair, options())
    every = isojax.match(*pair, options(zoomout_all=True))
    look = isojax.match(*pair, options(ambiguity_repick=True))
    c, lc, terms = first.tracked.choice, look.tracked.choice, every.tracked.choice["zoomout_terms"]
    assert c["ambiguous"] is lc["ambiguous"] is True and "rechosen_from" not in c
    best = int(min(terms, key=lambda h: (terms[h]["curvature_median"], int(h))))
    assert best != c["winner"] and lc["winner"] == best and lc["rechosen_from"] == c["winner"] == lc["runner_up"]
    assert not np.array_equal(look.dense_map, first.dense_map)
