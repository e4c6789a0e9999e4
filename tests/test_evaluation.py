"""Evaluation: scoring known maps, the dataset layouts, and a small `isojax evaluate` run end to end."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import trimesh

import isojax
from isojax.cli import main
from isojax.demo import make_demo_pair
from isojax.eval.datasets import open_dataset
from isojax.eval.groundtruth import VertexMap, identity_map
from isojax.eval.metrics import pair_context, score_map
from isojax.eval.protocol import shuffle_and_move
from isojax.geometry.mesh import inverse_permutation


def mirror_symmetric_mesh():
    """An ellipsoid-like icosphere, symmetric under x -> -x, and that symmetry as a vertex permutation."""
    ico = trimesh.creation.icosphere(subdivisions=3)
    V = ico.vertices * np.array([1.6, 1.0, 0.7])
    V = V + 0.25 * np.sin(2.0 * V[:, [2]]) * np.array([[0.0, 1.0, 0.0]])  # break the other symmetries
    mirrored = V * np.array([-1.0, 1.0, 1.0])
    sigma = np.argmin(((mirrored[:, None, :] - V[None, :, :]) ** 2).sum(-1), axis=1)
    assert np.allclose(V[sigma], mirrored)
    return isojax.load_mesh((V, ico.faces), name="ellipsoid"), sigma


RADIUS = 0.2


def context_for(geo_s, geo_t, gt, b_s, b_t, gt_sym=None):
    return pair_context(geo_s, geo_t, b_s, b_t, geo_s.pairwise(b_s), geo_t.pairwise(b_t), radius=RADIUS,
                        cutoff=2 * RADIUS, ground_truth=gt, symmetric=gt_sym)


@pytest.fixture(scope="module")
def shuffled_pair():
    mesh, sigma = mirror_symmetric_mesh()
    moved = shuffle_and_move(mesh, seed=3)
    geo_s, geo_t = isojax.MeshGeodesics(mesh), isojax.MeshGeodesics(moved.mesh)
    nv = mesh.n_vertices
    gt = moved.carry(identity_map(nv))
    gt_sym = moved.carry(VertexMap(np.arange(nv), sigma, "mirror"))
    return mesh, sigma, moved, geo_s, geo_t, gt, gt_sym


def test_true_map_on_image_bases_scores_zero(shuffled_pair):
    mesh, sigma, moved, geo_s, geo_t, gt, gt_sym = shuffled_pair
    b_s = isojax.sample_bases(geo_s, 0.2, seed=0).base_idx
    inv = np.empty_like(moved.order)
    inv[moved.order] = np.arange(len(inv))
    b_t = inv[b_s]  # target bases = the true images of the source bases
    ctx = context_for(geo_s, geo_t, gt, b_s, b_t, gt_sym)
    s = score_map(ctx, np.arange(len(b_s)))
    assert s["d_ground"] == pytest.approx(0.0, abs=1e-12)
    assert s["d_ground_floor"] == pytest.approx(0.0, abs=1e-12)
    assert s["d_iso"] == pytest.approx(0.0, abs=1e-9)
    assert s["orientation"] > 0.95
    assert not s["flipped"] and not s["confused"]
    assert max(s["princeton_errors"]) == pytest.approx(0.0, abs=1e-12)


def test_oracle_map_scores_exactly_the_floor(shuffled_pair):
    mesh, sigma, moved, geo_s, geo_t, gt, gt_sym = shuffled_pair
    b_s = isojax.sample_bases(geo_s, 0.2, seed=0).base_idx
    b_t = isojax.sample_bases(geo_t, 0.2, seed=11).base_idx  # independent sampling
    ctx = context_for(geo_s, geo_t, gt, b_s, b_t, gt_sym)
    oracle = ctx.G.argmin(axis=1)
    s = score_map(ctx, oracle)
    assert s["d_ground"] == s["d_ground_floor"]
    assert s["d_ground_floor"] > 0
    rng = np.random.default_rng(0)
    for _ in range(20):  # any other map scores at least the floor
        other = score_map(ctx, rng.integers(0, len(b_t), size=len(b_s)))
        assert other["d_ground_floor"] <= other["d_ground"] + 1e-12


def test_symmetric_map_is_large_direct_error_but_symmetric_aware_like_the_truth(shuffled_pair):
    mesh, sigma, moved, geo_s, geo_t, gt, gt_sym = shuffled_pair
    b = isojax.sample_bases(geo_s, 0.2, seed=0).base_idx
    b_s = np.unique(np.concatenate([b, sigma[b]]))  # a mirror-closed base set
    inv = inverse_permutation(moved.order)
    ctx = context_for(geo_s, geo_t, gt, b_s, inv[b_s], gt_sym)  # target bases: the true images
    truth = np.arange(len(b_s))
    composed = np.searchsorted(b_s, sigma[b_s])  # the true map composed with the symmetry
    t, f = score_map(ctx, truth), score_map(ctx, composed)
    assert t["d_ground"] == pytest.approx(0.0, abs=1e-12) and not t["flipped"]
    assert f["d_ground"] > 2.0 * RADIUS and f["flipped"] and f["confused"]  # far from the truth
    assert f["d_ground_symaware"] == pytest.approx(t["d_ground_symaware"], abs=1e-12)
    assert f["orientation"] < 0.2 < 0.8 < t["orientation"]  # a mirror reverses orientation
    assert f["d_iso"] == pytest.approx(t["d_iso"], abs=1e-6)  # and is an isometry


def test_vts_past_the_mesh_is_a_clear_error(tmp_path):
    mesh, _ = mirror_symmetric_mesh()
    (tmp_path / "a.vts").write_text("1\n2\n3\n")
    (tmp_path / "b.vts").write_text(f"1\n2\n{mesh.n_vertices + 5}\n")
    with pytest.raises(isojax.GroundTruthError, match="b.vts|past"):
        isojax.match(mesh, mesh, ground_truth=f"{tmp_path / 'a.vts'},{tmp_path / 'b.vts'}")


def _write_off(path: Path, V, F):
    trimesh.Trimesh(V, F, process=False).export(path)


def test_dataset_layouts(tmp_path):
    pair = make_demo_pair(resolution=40)
    V0, V1, F = pair.source_vertices, pair.target_vertices, pair.faces
    seq = tmp_path / "seq"
    seq.mkdir()
    for name, V in (("a", V0), ("b", V1), ("c", 0.5 * (V0 + V1))):
        _write_off(seq / f"{name}.off", V, F)
    other = tmp_path / "seq" / "other"
    other.mkdir()
    ico = trimesh.creation.icosphere(subdivisions=2)
    _write_off(other / "x.off", ico.vertices, ico.faces)
    _write_off(other / "y.off", ico.vertices * 1.1, ico.faces)
    ds = open_dataset(seq)
    assert ds.layout == "connectivity" and len(ds.groups) == 2
    names = sorted(p.name for p in ds.pairs())
    assert names == ["a-b", "a-c", "b-c", "x-y"]
    assert [p.name for p in ds.pairs(limit=2)] == ["a-b", "x-y"]  # groups take turns

    vts = tmp_path / "vts"
    (vts / "corres").mkdir(parents=True)
    for name, V in (("cat0", V0), ("cat1", V1)):
        _write_off(vts / f"{name}.off", V, F)
        (vts / "corres" / f"{name}.vts").write_text("".join(f"{i + 1}\n" for i in range(0, len(V), 7)))
    ds = open_dataset(vts)
    assert ds.layout == "vts"
    (p,) = ds.pairs()
    assert p.name == "cat0-cat1" and p.symmetric is None
    np.testing.assert_array_equal(p.ground_truth.src, np.arange(0, len(V0), 7))  # 1-based read as 0-based


def test_evaluate_cli_writes_every_file(tmp_path):
    pair = make_demo_pair(resolution=40)
    seq = tmp_path / "poses"
    seq.mkdir()
    V0, V1, F = pair.source_vertices, pair.target_vertices, pair.faces
    for name, V in (("p0", V0), ("p1", V1), ("p2", 0.5 * (V0 + V1))):
        _write_off(seq / f"{name}.off", V, F)
    out = tmp_path / "report"
    assert main(["evaluate", str(seq), "-o", str(out), "--limit", "2", "--radius", "0.15", "--quiet"]) == 0
    for f in ("pairs.jsonl", "summary.md", "princeton.csv", "princeton.png"):
        assert (out / f).is_file() and (out / f).stat().st_size > 0, f
    rows = [json.loads(line) for line in (out / "pairs.jsonl").read_text().splitlines()]
    assert {r["method"] for r in rows} == {"isojax", "paper L2", "paper L2+kappa", "paper L2 +orientation",
                                           "ground-truth map"}
    assert len({r["pair"] for r in rows}) == 2
    for r in rows:
        if r["method"] == "isojax":  # target vertices, not bases: below the floor of a base map, and dense
            assert r["d_ground"] < r["d_ground_floor"] and 0 < r["dense_mean"] < 0.05
            assert len(r["dense_errors"]) == 1000 and r["dense_within_005"] > 0.5
            assert r["winner"] >= 0 and r["margin"] >= 0 and "runner_up" in r  # which hypothesis won, by how much
            assert r["ambiguous"] is (r["ambiguity"] >= isojax.TrackedOptions().ambiguity_threshold)
        else:
            assert r["d_ground_floor"] <= r["d_ground"] + 1e-9
        if r["method"].startswith("paper"):
            assert r["d_iso"] <= r["d_iso_initial"] + 1e-6
    assert '"isojax dense"' in (out / "princeton.csv").read_text().splitlines()[0]
    curve = np.loadtxt(out / "princeton.csv", delimiter=",", skiprows=1)
    assert np.all(np.diff(curve[:, 1:], axis=0) >= 0)
    assert "| dataset | method |" in (out / "summary.md").read_text()
    flagged = sum(bool(r["ambiguous"]) for r in rows if r["method"] == "isojax")
    assert f"| poses | isojax | 2 | {flagged} | 0 | 0 | {flagged} |" in (out / "summary.md").read_text()
    # Same seed, same numbers (in one process on one machine: the same computation, bit for bit).
    out2 = tmp_path / "again"
    assert main(["evaluate", str(seq), "-o", str(out2), "--limit", "1", "--radius", "0.15", "--quiet"]) == 0
    again = [json.loads(line) for line in (out2 / "pairs.jsonl").read_text().splitlines()]
    key = ("d_iso", "d_ground", "d_iso_initial")
    first = [r for r in rows if r["pair"] == again[0]["pair"]]
    assert [[r.get(k) for k in key] for r in first] == [[r.get(k) for k in key] for r in again]


def test_evaluate_bad_dataset_is_one_line_error(tmp_path, capsys):
    assert main(["evaluate", str(tmp_path / "missing"), "-o", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("isojax: error:")
    assert not (tmp_path / "o").exists()


def test_real_vts_dataset_has_symmetric_truth(data_dir):
    ds = open_dataset(data_dir / "faust_5k_bcicp")
    assert ds.layout == "vts" and len(ds.shapes) == 20
    pairs = ds.pairs()
    assert len(pairs) == 22  # the test_pairs.txt pairs with both shapes present
    assert all(p.symmetric is not None for p in pairs)


def _poses(folder: Path, n: int = 3) -> list[Path]:
    """``n`` poses of the demo creature, one connectivity, in ``folder``."""
    pair = make_demo_pair(resolution=40)
    folder.mkdir(parents=True, exist_ok=True)
    paths = []
    for k in range(n):
        t = k / max(n - 1, 1)
        paths.append(folder / f"p{k}.off")
        _write_off(paths[-1], (1 - t) * pair.source_vertices + t * pair.target_vertices, pair.faces)
    return paths


def test_evaluate_skips_only_the_bad_meshes_pairs(tmp_path, capsys):
    seq = tmp_path / "poses"
    paths = _poses(seq)
    (seq / "broken.off").write_text("OFF\n3 1 0\n0 0 0\n1 0\n")  # unreadable: no digest, in no pair
    V = trimesh.load(paths[0], process=False).vertices.copy()
    V[5] = np.nan  # readable, same faces (same group), but not a valid mesh
    _write_off(seq / "nan.off", V, trimesh.load(paths[0], process=False).faces)
    out = tmp_path / "report"
    code = main(["evaluate", str(seq), "-o", str(out), "--pairs", "all", "--radius", "0.15", "--preset", "paper",
                 "--no-cache"])
    captured = capsys.readouterr()
    assert code == 0 and "Traceback" not in captured.err
    skipped = [line for line in captured.err.splitlines() if line.startswith("isojax: skipped")]
    assert len(skipped) == 1 + 7  # broken.off, and the 7 ordered pairs (self-pair included) with nan.off
    assert all(len(line) < 400 for line in skipped)
    rows = [json.loads(line) for line in (out / "pairs.jsonl").read_text().splitlines()]
    done = {r["pair"] for r in rows}
    assert done == {f"p{a}-p{b}" for a in range(3) for b in range(3)}  # every ordered pair, self-pairs included
    summary = (out / "summary.md").read_text()
    assert "## Skipped (8)" in summary and "broken.off" in summary and "nan-p0" in summary
    table = (out / "pairs.md").read_text()
    assert all(f"| {name} |" in table for name in done)


def _interrupt_after_first_chunk(monkeypatch, signum, seen):
    """evaluate_chunk that sends ``signum`` to this process when asked for its second chunk, after noting what
    pairs.jsonl already holds (the first chunk's records must be there: they are written as pairs finish)."""
    import os

    from isojax.eval import evaluation

    real = evaluation.evaluate_chunk
    calls = []

    def chunk(pairs, *args, **kw):
        calls.append(1)
        if len(calls) == 2:
            seen.append(len(seen_file[0].read_text().splitlines()))
            os.kill(os.getpid(), signum)  # the handler raises at the next bytecode
        yield from real(pairs, *args, **kw)

    seen_file = []
    monkeypatch.setattr(evaluation, "evaluate_chunk", chunk)
    return seen_file


@pytest.mark.parametrize("signame", ["SIGTERM", "SIGINT"])
def test_a_signal_keeps_the_finished_pairs_and_resume_continues(tmp_path, monkeypatch, capsys, signame):
    import signal as signal_module

    from isojax.eval.evaluation import Interrupted, run_evaluation

    seq, out = tmp_path / "poses", tmp_path / "report"
    _poses(seq)
    signum = getattr(signal_module, signame)
    seen: list = []
    seen_file = _interrupt_after_first_chunk(monkeypatch, signum, seen)
    seen_file.append(out / "pairs.jsonl")
    args = ["evaluate", str(seq), "-o", str(out), "--pairs", "all", "--radius", "0.15", "--preset", "paper",
            "--no-cache", "--quiet"]
    if signame == "SIGINT":  # through the command line: exit status 128 + 2
        assert main(args) == 130
        assert "--resume" in capsys.readouterr().err
    else:
        with pytest.raises(Interrupted) as e:
            run_evaluation(seq, out, pairs_file="all", config=isojax.MatchConfig.paper(radius=0.15), progress=None)
        assert e.value.signum == signum
    assert signal_module.getsignal(signum) is not None  # the handler was put back
    first = [json.loads(line) for line in (out / "pairs.jsonl").read_text().splitlines()]
    assert seen == [len(first)] and len(first) == 3 * 4  # the first chunk (3 pairs x 4 records) was on disk
    assert "| poses | isojax L2 | 3 |" in (out / "summary.md").read_text()  # the summary of what finished
    monkeypatch.undo()
    assert main(args + ["--resume"]) == 0
    rows = [json.loads(line) for line in (out / "pairs.jsonl").read_text().splitlines()]
    assert rows[: len(first)] == first
    keys = [(r["pair"], r["method"]) for r in rows]
    assert len(keys) == len(set(keys)) == 9 * 4
    assert "| poses | isojax L2 | 9 |" in (out / "summary.md").read_text()


def test_resume_refuses_another_runs_records(tmp_path, capsys):
    seq, out = tmp_path / "poses", tmp_path / "report"
    _poses(seq, 2)
    run = ["evaluate", str(seq), "-o", str(out), "--radius", "0.15", "--preset", "paper", "--no-cache", "--quiet"]
    assert main(run) == 0
    assert main(run + ["--seed", "3", "--resume"]) == 2
    assert "written by another run" in capsys.readouterr().err


def test_evaluate_lists_the_repairs_in_the_summary(tmp_path, capsys):
    """Meshes with a defect (here: each pose with a vertex no face uses) are repaired, matched and scored, and
    summary.md lists what was repaired in which file."""
    seq = tmp_path / "poses"
    for p in _poses(seq, n=2):
        m = trimesh.load(p, process=False)
        _write_off(p, np.vstack([m.vertices, [[9.0, 9.0, 9.0]]]), m.faces)
    out = tmp_path / "report"
    code = main(["evaluate", str(seq), "-o", str(out), "--pairs", "all", "--radius", "0.15", "--preset", "paper",
                 "--no-cache"])
    captured = capsys.readouterr()
    assert code == 0 and "Traceback" not in captured.err
    rows = [json.loads(line) for line in (out / "pairs.jsonl").read_text().splitlines()]
    assert {r["pair"] for r in rows} == {"p0-p0", "p0-p1", "p1-p0", "p1-p1"}
    summary = (out / "summary.md").read_text()
    assert "## Repairs (2)" in summary
    for name in ("p0.off", "p1.off"):
        assert f"poses/{name} | 1 unreferenced vertices (used by no face)" in summary


def test_a_tracked_variant_is_evaluated_beside_the_papers_method():
    from isojax.eval.records import methods

    variant = isojax.MatchConfig(tracked={"zoomout": (10, 80, 10)})
    m = methods(variant)
    assert m["isojax"] is variant
    assert {c.method for name, c in m.items() if name != "isojax"} == {"paper"}
