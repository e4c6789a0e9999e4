"""Tests of isojax.cli: ``isojax demo`` and ``isojax match`` in-process through `main`; every error path through one
helper (`expect_error`: exit status 2, exactly one stderr line, no traceback, nothing on stdout, every watched file --
inputs and output folder -- byte-identical afterwards); output safety; signals, closed pipes and progress lines; and
real subprocesses where only a process shows it (signal timing, a closed stdout pipe, JAX_PLATFORMS).

The meshes are the small generated demo pair (``resolution=40``, about 2k vertices) written to ``tmp_path`` files;
every match uses ``--radius 0.2`` so the jitted stages compile once per test session.
"""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import trimesh

import isojax.cli
from isojax.cli import main
from isojax.demo import make_demo_pair

RADIUS = "0.2"
REQUIRED_KEYS = {
    "base_idx_src",
    "base_idx_tgt",
    "matches",
    "unmatched_source",
    "radius",
    "method",
    "images",
    "d_iso",
    "orientation",
    "v_iso_max",
    "timings",
    "d_ground",
    "v_ground_max",
    "d_ground_floor",
}


# ---------------------------------------------------------------------------------------------------------------------
# Meshes and files


def write_off(path: Path, V, F) -> Path:
    lines = ["OFF", f"{len(V)} {len(F)} 0"] + [f"{x:.17g} {y:.17g} {z:.17g}" for x, y, z in V]
    lines += [f"{len(f)} " + " ".join(str(i) for i in f) for f in F]
    path.write_text("\n".join(lines) + "\n")
    return path


def write_obj(path: Path, V, F) -> Path:
    lines = [f"v {x:.17g} {y:.17g} {z:.17g}" for x, y, z in V] + ["f " + " ".join(str(i + 1) for i in f) for f in F]
    path.write_text("\n".join(lines) + "\n")
    return path


def write_ply(path: Path, V, F) -> Path:
    trimesh.Trimesh(V, F, process=False).export(path)
    return path


@pytest.fixture(scope="module")
def pair():
    p = make_demo_pair(resolution=40)
    return p.source_vertices, p.target_vertices, p.faces


@pytest.fixture(scope="module")
def files(pair, tmp_path_factory):
    """The demo pair as OFF, OBJ and PLY files: ``{"src.off": path, "tgt.obj": path, ...}``."""
    d = tmp_path_factory.mktemp("meshes")
    Vs, Vt, F = pair
    out = {}
    for tag, V in (("src", Vs), ("tgt", Vt)):
        for ext, writer in (("off", write_off), ("obj", write_obj), ("ply", write_ply)):
            out[f"{tag}.{ext}"] = writer(d / f"{tag}.{ext}", V, F)
    return out


@pytest.fixture(autouse=True)
def no_progress_lines(monkeypatch):
    """Progress lines appear only for stages slower than PROGRESS_DELAY; a first JIT compile on a busy machine can be,
    so tests that check stderr turn them off (the progress test turns them back on)."""
    monkeypatch.setattr(isojax.cli.runtime, "PROGRESS_DELAY", 1e9, raising=False)


def run(capsys, *args) -> tuple[int, str, str]:
    code = main([str(a) for a in args])
    cap = capsys.readouterr()
    return code, cap.out, cap.err


def assert_ok(code: int, out_path: Path) -> dict:
    assert code == 0
    d = json.loads(out_path.read_text())
    assert not list(out_path.parent.glob(".*.tmp")), "the temporary file was left behind"
    return d


def snapshot(*folders) -> dict:
    """Every entry under ``folders``, hidden ones included: file bytes, link targets, "dir" or "special"."""
    out = {}
    for folder in folders:
        for p in sorted(Path(folder).rglob("*")):
            if p.is_symlink():
                out[str(p)] = ("link", os.readlink(p))
            elif p.is_file():
                out[str(p)] = (p.stat().st_mode, p.read_bytes())
            else:
                out[str(p)] = "dir" if p.is_dir() else "special"
    return out


def check_error(code: int, out: str, err: str, before: dict, watch, words) -> str:
    """The promise of every error path: exit status 2, exactly one stderr line ``isojax: error: ...`` that holds
    ``words``, no traceback, nothing on stdout, and nothing under ``watch`` changed, added or left behind."""
    assert code == 2, err
    lines = err.splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith("isojax: error: "), err
    assert "Traceback" not in err and out == "", (out, err)
    assert snapshot(*watch) == before, "a file was written, changed or left behind"
    for w in words:
        assert w in lines[0], (w, lines[0])
    return lines[0]


def expect_error(capsys, args, watch, *words) -> str:
    """Run ``isojax ARGS`` in-process and `check_error` it; returns the error line."""
    before = snapshot(*watch)
    code, out, err = run(capsys, *args)
    return check_error(code, out, err, before, watch, words)


def check_result(d: dict) -> None:
    check_result_no_gt(d)
    assert REQUIRED_KEYS <= d.keys()
    if d["config"]["method"] == "paper":  # a base-to-base map cannot beat the floor; the tracked method's vertices can
        assert d["d_ground_floor"] <= d["d_ground"] + 1e-6
    else:
        assert 0 <= d["dense_mean"] and 0 <= d["dense_within_005"] <= 1


def check_result_no_gt(d: dict) -> None:
    assert REQUIRED_KEYS - {"d_ground", "v_ground_max", "d_ground_floor"} <= d.keys()
    src = set(d["base_idx_src"])
    if d["method"] == "paper":
        assert d["d_iso"] <= d["paper"]["d_iso_initial"] + 1e-6  # the greedy never increases D_iso
        assert all(t in set(d["base_idx_tgt"]) for _, t in d["matches"])  # bases to bases
        assert "tracked" not in d
    else:
        c = d["tracked"]["choice"]
        assert c["winner"] in c["survivors"] and "paper" not in d
    assert d["matches"] == [[s, t] for s, t in zip(d["base_idx_src"], d["images"], strict=True) if t >= 0]
    assert len({s for s, _ in d["matches"]}) == len(d["matches"])
    assert set(d["unmatched_source"]) == src - {s for s, _ in d["matches"]}
    assert all(isinstance(v, float) and v >= 0 for v in d["timings"].values())
    assert d["timings"]["total"] >= max(v for k, v in d["timings"].items() if k != "total")


# ---------------------------------------------------------------------------------------------------------------------
# Commands that succeed


def test_help_and_version(capsys):
    code, out, _ = run(capsys, "--help")
    assert code == 0 and "match" in out and "demo" in out and "128 + N" in out
    code, out, _ = run(capsys, "match", "--help")
    assert code == 0 and "--ground-truth" in out and "(default: 0.1)" in out  # defaults are read from MatchConfig
    code, out, _ = run(capsys, "--version")
    assert code == 0 and out.startswith("isojax ")


def test_demo(tmp_path, capsys):
    out_path = tmp_path / "demo.json"
    code, out, err = run(capsys, "demo", "-o", out_path)
    d = assert_ok(code, out_path)
    check_result(d)
    assert d["ground_truth"] == "identity"
    assert "units of r = patch radius" in out
    d_coarse = d["tracked"]["hypotheses"][d["tracked"]["choice"]["winner"]]["d_iso_coarse"]
    assert f"{d_coarse:.3f} -> {d['d_iso']:.3f}" in out
    assert f"D_ground  (mean, Eq. 3)   {d['d_ground']:.3f}" in out and "d_ground_initial" not in d
    assert f"{d['d_ground_floor']:.3f}" in out and "floor" in out and "v_ground*" in out
    assert f"mean error {d['dense_mean']:.4f} sqrt(area)" in out and "hypotheses: 16 candidate maps" in out
    assert d["description"] in out
    assert "Traceback" not in err
    # The paper's method, base to base.
    code, out, err = run(capsys, "demo", "-o", out_path, "--preset", "paper")
    d = assert_ok(code, out_path)
    check_result(d)
    assert d["config"]["method"] == "paper" and "tracked" not in d
    assert f"{d['paper']['d_iso_initial']:.3f} -> {d['d_iso']:.3f}" in out
    assert f"{d['d_ground_initial']:.3f} -> {d['d_ground']:.3f}" in out
    assert f"{d['d_ground_floor']:.3f}" in out and "floor" in out and "v_iso*" in out and "v_ground*" in out


@pytest.mark.parametrize("src, tgt", [("src.off", "tgt.obj"), ("src.obj", "tgt.ply"), ("src.ply", "tgt.off")])
def test_match_identity(files, tmp_path, capsys, src, tgt):
    out_path = tmp_path / "out.json"
    code, out, err = run(
        capsys, "match", files[src], files[tgt], "-o", out_path, "--radius", RADIUS, "--ground-truth", "identity"
    )
    d = assert_ok(code, out_path)
    check_result(d)
    assert d["radius"] == pytest.approx(float(RADIUS))
    assert d["config"]["radius"] == pytest.approx(float(RADIUS)) and d["config"]["k"] == 6  # MatchConfig's default
    assert d["source"] == str(files[src]) and d["target"] == str(files[tgt])
    assert f"-> {d['d_iso']:.3f}" in out and "D_ground" in out and "floor" in out
    assert err == ""
    # The report read back and written again is the same file, labels and timings included.
    from isojax._files import json_text

    assert json_text(isojax.load_result(out_path).to_dict()) == out_path.read_text()


def test_match_map_txt(pair, files, tmp_path, capsys):
    """A partial 0-based map onto a target whose vertices were shuffled."""
    Vs, Vt, F = pair
    order = np.random.default_rng(1).permutation(len(Vt))  # new target vertex a is old vertex order[a]
    inv = np.argsort(order)
    tgt = write_off(tmp_path / "shuffled.off", Vt[order], inv[F])
    listed = np.arange(0, len(Vs), 3)
    (tmp_path / "map.txt").write_text("# source target\n" + "".join(f"{i} {inv[i]}\n" for i in listed))
    out_path = tmp_path / "out.json"
    code, out, _ = run(
        capsys,
        "match",
        files["src.off"],
        tgt,
        "-o",
        out_path,
        "--radius",
        RADIUS,
        "--ground-truth",
        tmp_path / "map.txt",
        "--sampling",
        "fps",
        "--greedy",
        "batched",
    )
    d = assert_ok(code, out_path)
    check_result(d)
    assert d["ground_truth"] == "map.txt" and d["config"]["sampling"] == "fps"
    assert "map.txt" in out


def test_match_vts_pair(pair, files, tmp_path, capsys):
    Vs = pair[0]
    idx = np.arange(0, len(Vs), 2) + 1  # 1-based
    for name in ("src.vts", "tgt.vts"):
        (tmp_path / name).write_text("".join(f"{i}\n" for i in idx))
    out_path = tmp_path / "out.json"
    code, out, _ = run(
        capsys,
        "match",
        files["src.obj"],
        files["tgt.obj"],
        "-o",
        out_path,
        "--radius",
        RADIUS,
        "--ground-truth",
        f"{tmp_path / 'src.vts'},{tmp_path / 'tgt.vts'}",
        "--quiet",
    )
    d = assert_ok(code, out_path)
    check_result(d)
    assert d["ground_truth"] == "src.vts,tgt.vts"
    assert out == ""  # --quiet


def test_largest_component(pair, files, tmp_path, capsys):
    Vs, _, F = pair
    blob = trimesh.creation.icosphere(subdivisions=1)
    two = write_off(
        tmp_path / "two.off",
        np.concatenate([Vs, blob.vertices * 0.1 + 10.0]),
        np.concatenate([F, blob.faces + len(Vs)]),
    )
    # The map is in file order; the kept component's vertices keep their file indices in the result too.
    (tmp_path / "map.txt").write_text("".join(f"{i} {i}\n" for i in range(0, len(Vs), 5)))
    out_path = tmp_path / "out.json"
    args = ("match", two, files["tgt.off"], "-o", out_path, "--radius", RADIUS, "--ground-truth", tmp_path / "map.txt")
    expect_error(capsys, (*args, "--strict"), [tmp_path, files["tgt.off"].parent], "2 connected components",
                 "--largest-component")
    d = assert_ok(run(capsys, *args, "--strict", "--largest-component")[0], out_path)
    check_result(d)
    assert max(d["base_idx_src"]) < len(Vs)
    # By default the largest component is matched with one warning, the other's vertices get no image.
    code, _, err = run(capsys, *args, "--dense")
    d = assert_ok(code, out_path)
    assert err.count("isojax: warning:") == 1 and "2 connected components" in err and "matched the largest" in err
    assert len(d["dense_map"]) == len(Vs) + len(blob.vertices) and set(d["dense_map"][len(Vs):]) == {-1}
    assert [r["kind"] for r in d["repairs"]] == ["components"] and d["repairs"][0]["mesh"] == "source"


def test_allow_nonmanifold(pair, files, tmp_path, capsys):
    Vs, _, F = pair
    a, b = F[0, 0], F[0, 1]  # a fin: a third face on the edge (a, b)
    fin = write_off(
        tmp_path / "fin.off",
        np.concatenate([Vs, [(Vs[a] + Vs[b]) / 2 + [0.0, 0.0, 0.3]]]),
        np.concatenate([F, [[a, b, len(Vs)]]]),
    )
    out_path = tmp_path / "out.json"
    args = ("match", fin, files["tgt.off"], "-o", out_path, "--radius", RADIUS)
    expect_error(capsys, (*args, "--strict"), [tmp_path, files["tgt.off"].parent], "non-manifold",
                 "--allow-nonmanifold")
    code, _, err = run(capsys, *args, "--strict", "--allow-nonmanifold")
    check_result_no_gt(assert_ok(code, out_path))
    assert err.startswith("isojax: warning:") and "non-manifold" in err and "Traceback" not in err
    code, _, err = run(capsys, *args)  # by default: the fin's face dropped, one warning line
    d = assert_ok(code, out_path)
    assert err.splitlines() == [f"isojax: warning: {fin}: 1 non-manifold edges (shared by more than two faces), e.g. "
                                f"({min(a, b)}, {max(a, b)}); dropped 1 faces so that each edge has at most two (the 1 "
                                "vertices only they used get no image)"]
    assert [r["kind"] for r in d["repairs"]] == ["nonmanifold_edges"]


@pytest.mark.slow
def test_match_real_pair(tmp_path, capsys, data_dir):
    out_path = tmp_path / "dance.json"
    code, out, _ = run(
        capsys,
        "match",
        data_dir / "dance_geomvideo" / "1.obj",
        data_dir / "dance_geomvideo" / "100.obj",
        "-o",
        out_path,
        "--radius",
        "0.15",
        "--ground-truth",
        "identity",
    )
    d = assert_ok(code, out_path)
    check_result(d)
    assert "7,061 vertices" in out
    assert all(math.isfinite(d[k]) for k in ("d_iso", "d_ground", "d_ground_floor"))


# ---------------------------------------------------------------------------------------------------------------------
# Bad input: exit 2, one line, no traceback, no output file


def write_bad_files(tmp: Path, pair, src: Path, device: str) -> None:
    """The files the `BAD` cases name, written into ``tmp`` (``src``: the good source mesh, for links to it;
    ``device``: a character device)."""
    Vs, _, F = pair
    (tmp / "empty.off").write_bytes(b"")
    (tmp / "garbage.off").write_bytes(bytes(range(256)) * 8)
    (tmp / "cloud.ply").write_text(
        "ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\n"
        "property float z\nend_header\n0 0 0\n1 0 0\n0 1 0\n"
    )
    (tmp / "cloud.obj").write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\n")
    Vn = Vs.copy()
    Vn[5] = np.nan
    write_off(tmp / "nan.off", Vn, F)
    write_off(tmp / "huge.off", Vs * 1e200, F)
    write_off(tmp / "tiny.off", Vs * 1e-200, F)
    Fo = F.copy()
    Fo[3, 1] = len(Vs) + 7
    write_off(tmp / "range.off", Vs, Fo)
    header = (
        f"ply\nformat ascii 1.0\nelement vertex {len(Vs)}\nproperty double x\nproperty double y\n"
        f"property double z\nelement face {len(Fo)}\nproperty list uchar int vertex_indices\nend_header\n"
    )
    (tmp / "range.ply").write_text(
        header
        + "".join(f"{x:.17g} {y:.17g} {z:.17g}\n" for x, y, z in Vs)
        + "".join(f"3 {a} {b} {c}\n" for a, b, c in Fo)
    )
    text = write_off(tmp / "short.off", Vs, F).read_text().splitlines()
    (tmp / "short.off").write_text("\n".join(text[:-10]) + "\n")  # the header announces 10 faces more
    (tmp / "twogon.off").write_text("\n".join(text[:-1] + ["2 0 1"]) + "\n")
    trimesh.Trimesh(Vs, F, process=False).export(tmp / "soup.stl")
    ico = trimesh.creation.icosphere(subdivisions=3)
    write_off(tmp / "sphere.off", ico.vertices, ico.faces)
    (tmp / "past.vts").write_text(f"1\n2\n{len(Vs) + 5}\n")
    (tmp / "ok.vts").write_text("1\n2\n3\n")
    (tmp / "ok2.vts").write_text("3\n2\n1\n")
    (tmp / "nan.vts").write_text("1\nnan\n3\n")
    (tmp / "map.txt").write_text("0 1\n2 3\n")
    (tmp / "bad_map.txt").write_text("0 1\n2 x\n")
    (tmp / "frac_map.txt").write_text("0 1\n2 1.5\n")
    (tmp / "ragged_map.txt").write_text("0 1\n2\n")
    os.link(src, tmp / "hard.off")
    (tmp / "link_to_src.json").symlink_to(src)
    (tmp / "link_to_null.json").symlink_to(device)
    (tmp / "link_loop.json").symlink_to(tmp / "link_loop.json")
    os.mkfifo(tmp / "fifo.json")
    os.mkfifo(tmp / "pipe.off")
    (tmp / "readonly.json").write_text("keep me\n")
    (tmp / "readonly.json").chmod(0o444)
    (tmp / "previous.json").write_text("previous result\n")
    (tmp / "adir").mkdir()


# id: (argument list, words the error line must hold). {src}, {tgt}: the good pair, {srcdir}: their folder; {t}: the
# test's tmp_path; {dev}: a character device (see `char_device`). A `match` without -o gets "-o {t}/out.json", and one
# without a radius "--radius 0.2".
BAD = {
    # the meshes
    "missing file": ("match {t}/nope.off {tgt}", "no such file"),
    "empty file": ("match {t}/empty.off {tgt}", "empty file"),
    "source is a pipe": ("match {t}/pipe.off {tgt}", "not a regular file"),
    "ground truth is a folder": ("match {src} {tgt} --ground-truth {t}/adir", "is a directory"),
    "corrupt file": ("match {t}/garbage.off {tgt}", "garbage.off"),
    "point cloud ply": ("match {t}/cloud.ply {tgt}", "point cloud"),
    "point cloud obj": ("match {src} {t}/cloud.obj", "point cloud"),
    "nan coordinates": ("match {t}/nan.off {tgt}", "NaN"),
    "huge coordinates": ("match {t}/huge.off {tgt}", "coordinates as large as"),
    "tiny coordinates": ("match {src} {t}/tiny.off", "across"),
    "faces out of range": ("match {t}/range.ply {tgt}", "face indices out of range"),
    "faces out of range off": ("match {t}/range.off {tgt}", "face indices out of range"),
    "off announces more faces": ("match {t}/short.off {tgt}", "truncated"),
    "off face of two corners": ("match {t}/twogon.off {tgt}", "a face with 2 corner(s)"),
    "stl duplicate vertices, strict": ("match {t}/soup.stl {tgt} --strict", "soup.stl", "duplicate vertices"),
    "unknown extension": ("match {t}/bad_map.txt {tgt}", "bad_map.txt"),
    # options
    "radius gives one base": ("match {src} {tgt} --radius 0.95", "--radius"),
    "radius 0": ("match {src} {tgt} --radius 0", "radius"),
    "radius 1.5": ("match {src} {tgt} --radius 1.5", "radius"),
    "radius nan": ("match {src} {tgt} --radius nan", "radius=nan"),
    "radius inf": ("match {src} {tgt} --radius inf", "radius=inf"),
    "radius finer than the mesh": ("match {src} {tgt} --radius 1e-9", "finer than the mesh", "at least"),
    "radius not a number": ("match {src} {tgt} --radius abc", "argument --radius: invalid float value: 'abc'",
                            "see 'isojax match --help'"),
    "k 0": ("match {src} {tgt} --k 0", "k=0"),
    "k 1": ("match {src} {tgt} --k 1", "k=1: must be in 2..12"),
    "k 2.5": ("match {src} {tgt} --k 2.5", "argument --k: invalid int value: '2.5'"),
    "k x": ("match {src} {tgt} --k x", "argument --k: invalid int value: 'x'"),
    "seed -1": ("match {src} {tgt} --seed -1", "seed=-1: must be at least 0"),
    "n-bases 2": ("match {src} {tgt} --n-bases 2", "n_bases"),
    "n-bases above the vertex count": ("match {src} {tgt} --n-bases 1000000", "more than the mesh's 2,400 vertices"),
    "radius and n-bases": ("match {src} {tgt} --radius 0.1 --n-bases 40", "not allowed with"),
    "bad choice": ("match {src} {tgt} --sampling bogus", "invalid choice: 'bogus'"),
    "unknown flag": ("match {src} {tgt} --bogus", "unrecognized arguments: --bogus", "see 'isojax match --help'"),
    "no target": ("match {src}", "the following arguments are required: TARGET"),
    "no command": ("", "the following arguments are required: COMMAND", "see 'isojax --help'"),
    "unknown command": ("frobnicate", "invalid choice: 'frobnicate'"),
    "-o without a value": ("match {src} {tgt} --radius 0.2 -o", "argument -o/--output: expected one argument"),
    # the ground truth
    "vts past the mesh": ("match {src} {tgt} --ground-truth {t}/past.vts,{t}/ok.vts", "past the source mesh"),
    "vts missing": ("match {src} {tgt} --ground-truth {t}/ok.vts,{t}/nope.vts", "not found"),
    "vts second name empty": ("match {src} {tgt} --ground-truth {t}/ok.vts,",
                              "second (target) .vts file name is empty"),
    "vts first name empty": ("match {src} {tgt} --ground-truth ,{t}/ok.vts", "first (source) .vts file name is empty"),
    "vts nan": ("match {src} {tgt} --ground-truth {t}/nan.vts,{t}/ok.vts", "line 2: 'nan' is not a whole number"),
    "map 1.5": ("match {src} {tgt} --ground-truth {t}/frac_map.txt", "line 2: '1.5' is not a whole number"),
    "map ragged": ("match {src} {tgt} --ground-truth {t}/ragged_map.txt", "line 2 holds 1 number(s)"),
    "map not integers": ("match {src} {tgt} --ground-truth {t}/bad_map.txt", "bad_map.txt"),
    "map missing": ("match {src} {tgt} --ground-truth {t}/nope.txt", "not found"),
    "identity, vertex counts differ": ("match {src} {t}/sphere.off --ground-truth identity", "vertex counts"),
    # the output: never an input, only a regular file
    "output directory missing": ("match {src} {tgt} -o {t}/no/such/out.json", "does not exist"),
    "output is a directory": ("match {src} {tgt} -o {t}/adir", "is a directory"),
    "output is the source": ("match {src} {tgt} -o {src}", "the source mesh of this run", "never writes onto"),
    "output is the target by another path": ("match {src} {tgt} -o {srcdir}/../{srcdirname}/./tgt.off",
                                             "the target mesh of this run"),
    "output is a hard link to the source": ("match {src} {tgt} -o {t}/hard.off", "the source mesh"),
    "output links to the source": ("match {src} {tgt} -o {t}/link_to_src.json", "a symbolic link to",
                                   "the source mesh"),
    "output is the map": ("match {src} {tgt} --ground-truth {t}/map.txt -o {t}/map.txt", "the ground-truth file"),
    "output is the target vts": ("match {src} {tgt} --ground-truth {t}/ok.vts,{t}/ok2.vts -o {t}/ok2.vts",
                                 "the ground-truth file (target)"),
    "output is /dev/null": ("match {src} {tgt} -o {dev}", "a character device"),
    "output links to /dev/null": ("match {src} {tgt} -o {t}/link_to_null.json", "a symbolic link to {dev}"),
    "output is a fifo": ("match {src} {tgt} -o {t}/fifo.json", "a named pipe"),
    "output is a link loop": ("match {src} {tgt} -o {t}/link_loop.json", "cannot be used as an output file"),
    "output is read-only": ("match {src} {tgt} -o {t}/readonly.json", "read-only"),
    "output name too long": ("match {src} {tgt} -o {t}/" + "x" * 256, "File name too long"),
    "output name ends in a slash": ("match {src} {tgt} -o {t}/adir/", "not a file name"),
    "failed run keeps the existing output": ("match {src} {tgt} -o {t}/previous.json --radius 0.95", "--radius"),
    # the other commands
    "demo radius 1.5": ("demo -o {t}/demo.json --radius 1.5", "radius"),
    "demo seed -1": ("demo -o {t}/demo.json --seed -1", "seed=-1"),
    "demo output is /dev/null": ("demo -o {dev}", "a character device"),
    "demo unknown flag": ("demo --k 3", "unrecognized arguments: --k", "see 'isojax demo --help'"),
    "evaluate unknown flag": ("evaluate {t} -o {t}/report --bogus", "unrecognized arguments: --bogus",
                              "see 'isojax evaluate --help'"),
}


@pytest.fixture
def bad_files(pair, files, tmp_path, char_device):
    write_bad_files(tmp_path, pair, files["src.off"], char_device)
    return tmp_path


@pytest.mark.parametrize("case", list(BAD))
def test_bad_input(case, files, bad_files, char_device, capsys):
    t = bad_files
    template, *words = BAD[case]
    src = files["src.off"]
    fill = dict(src=src, tgt=files["tgt.off"], srcdir=src.parent, srcdirname=src.parent.name, t=t, dev=char_device)
    args = [a.format(**fill) for a in template.split()]
    words = [w.format(**fill) for w in words]
    if args[:1] == ["match"] and "-o" not in args:
        args += ["-o", str(t / "out.json")]
    if args[:1] == ["match"] and "--radius" not in args and "--n-bases" not in args:
        args += ["--radius", RADIUS]
    expect_error(capsys, args, [t, src.parent], *words)


def test_empty_output_name(files, tmp_path, capsys):
    expect_error(capsys, ["match", files["src.off"], files["tgt.off"], "-o", ""], [tmp_path, files["src.off"].parent],
                 "not a file name")


def test_match_without_output_prints_the_summary_and_writes_nothing(files, tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    code, out, err = run(capsys, "match", files["src.off"], files["tgt.off"], "--radius", RADIUS)
    assert code == 0 and "D_iso" in out and "wrote" not in out
    assert list(tmp_path.iterdir()) == []  # nothing written in the working folder


def test_internal_error_exits_1(files, tmp_path, capsys, monkeypatch):
    import isojax

    def broken(*args, **kwargs):
        raise RuntimeError("simulated bug")

    monkeypatch.setattr(isojax, "match", broken)
    out_path = tmp_path / "out.json"
    code, _, err = run(capsys, "match", files["src.off"], files["tgt.off"], "-o", out_path)
    assert code == 1 and "Traceback" in err and "simulated bug" in err
    assert not out_path.exists() and not list(tmp_path.glob(".*.tmp"))


@pytest.mark.parametrize(("fault", "words"), [
    (MemoryError(), ["out of memory", "fewer bases"]),
    (RuntimeError("Unable to initialize backend 'cuda': no CUDA device"), ["JAX cannot start its backend",
                                                                          "JAX_PLATFORMS"]),
    (PermissionError(13, "Permission denied", "/some/file"), ["/some/file: Permission denied"]),
], ids=["memory", "jax-backend", "os-error"])
def test_environment_faults_are_one_line_not_internal_errors(files, tmp_path, capsys, monkeypatch, fault, words):
    import isojax

    def broken(*args, **kwargs):
        raise fault

    monkeypatch.setattr(isojax, "match", broken)
    args = ["match", files["src.off"], files["tgt.off"], "-o", tmp_path / "out.json", "--radius", RADIUS]
    line = expect_error(capsys, args, [tmp_path, files["src.off"].parent], *words)
    assert "internal error" not in line


def test_subprocess_exit_status(files, tmp_path):
    """End to end: a real process exits with status 2, one stderr line and no traceback."""
    out_path = tmp_path / "out.json"
    (tmp_path / "garbage.off").write_bytes(b"OFF\n3 1 0\nnot numbers at all\n\x00\xff\n")
    watch = [tmp_path, files["tgt.off"].parent]
    before = snapshot(*watch)
    p = subprocess.run(
        [sys.executable, "-m", "isojax.cli", "match", str(tmp_path / "garbage.off"), str(files["tgt.off"]), "-o",
         str(out_path)],
        capture_output=True, text=True, timeout=120, env=ENV,
    )
    check_error(p.returncode, p.stdout, p.stderr, before, watch, ["garbage.off"])


# ---------------------------------------------------------------------------------------------------------------------
# Output through symbolic links, long names


def test_output_through_a_symbolic_link_replaces_the_file_it_names(files, tmp_path, capsys):
    real = tmp_path / "real.json"
    real.write_text("old\n")
    link = tmp_path / "link.json"
    link.symlink_to(real)
    dangling = tmp_path / "dangling.json"
    dangling.symlink_to(tmp_path / "new.json")
    for out in (link, dangling):
        code, _, _ = run(capsys, "match", files["src.off"], files["tgt.off"], "-o", out, "--radius", RADIUS, "-q")
        assert code == 0 and out.is_symlink()
        check_result_no_gt(json.loads(out.read_text()))
    assert json.loads(real.read_text())["radius"] == pytest.approx(0.2)
    assert not list(tmp_path.glob(".*.tmp"))


def test_a_long_legal_output_name(files, tmp_path, capsys):
    out_path = tmp_path / ("r" * 250 + ".json")  # 255 characters
    code, _, err = run(capsys, "match", files["src.off"], files["tgt.off"], "-o", out_path, "--radius", RADIUS, "-q")
    assert code == 0, err
    check_result_no_gt(assert_ok(code, out_path))


# ---------------------------------------------------------------------------------------------------------------------
# Progress, a closed stdout


def test_progress_lines_for_slow_stages_and_none_with_quiet(files, tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(isojax.cli.runtime, "PROGRESS_DELAY", 0.0)  # every stage counts as slow
    out_path = tmp_path / "out.json"
    args = ("match", files["src.off"], files["tgt.off"], "-o", out_path, "--radius", RADIUS)
    code, out, err = run(capsys, *args)
    assert code == 0 and "D_iso" in out
    lines = err.splitlines()
    assert lines and all(line.startswith("isojax: ") for line in lines), err
    done = [line for line in lines if ": done in " in line]
    for label in ("loading and checking the meshes", "maximum geodesic distance", "hypotheses at r and r/2",
                  "dense map"):
        assert any(label in line for line in done), err
    assert "Traceback" not in err
    code, out, err = run(capsys, *args, "-q")
    assert code == 0 and out == "" and err == ""


class _ClosedPipe:
    """A stdout whose reader has gone: every write and flush raises BrokenPipeError."""

    def write(self, text):
        raise BrokenPipeError(32, "Broken pipe")

    def flush(self):
        raise BrokenPipeError(32, "Broken pipe")


def test_a_closed_stdout_is_not_an_error(files, tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(sys, "stdout", _ClosedPipe())
    out_path = tmp_path / "out.json"
    code = main(["match", str(files["src.off"]), str(files["tgt.off"]), "-o", str(out_path), "--radius", RADIUS])
    err = capsys.readouterr().err
    assert code == 0 and err == ""  # no "Broken pipe" line: the run ends as it would have
    check_result_no_gt(assert_ok(code, out_path))


# ---------------------------------------------------------------------------------------------------------------------
# Real processes: a closed stdout pipe, signals, JAX_PLATFORMS

ENV = dict(os.environ, ISOJAX_COMPILE_CACHE="0")


def test_subprocess_closed_stdout_pipe(files, tmp_path):
    r, w = os.pipe()
    os.close(r)  # the reader is gone before isojax writes a byte
    out_path = tmp_path / "out.json"
    try:
        # The paper's preset: the pipe is what is tested, and its kernels compile in a fraction of the default's time.
        p = subprocess.run([sys.executable, "-m", "isojax", "match", str(files["src.off"]), str(files["tgt.off"]), "-o",
                            str(out_path), "--radius", RADIUS, "--preset", "paper"], stdout=w, stderr=subprocess.PIPE,
                           text=True, timeout=300, env=ENV)
    finally:
        os.close(w)
    # No "Broken pipe" error line: stderr holds at most progress lines (a first JIT compile can make a stage slow).
    assert p.returncode == 0, p.stderr
    assert all(line.startswith("isojax: ") and ": error:" not in line for line in p.stderr.splitlines()), p.stderr
    assert "Broken pipe" not in p.stderr and "Traceback" not in p.stderr
    check_result_no_gt(assert_ok(p.returncode, out_path))


# One process runs main() several times, each with a signal sent to itself at a chosen stage (deterministic, where a
# timed kill is not): plain, swallowed by library code, ignored from the start, and during the write of the result.
# The paper's preset: the signal handling is what is tested, and its kernels compile fast in a fresh process.
_DRIVER = r"""
import io, json, os, signal, sys, time
from isojax import _files, _timing
from isojax.cli import main

src, tgt, root = sys.argv[1:4]
results = {}

def scenario(name, sig, stage, swallow=False, ignore=False, during_write=False):
    folder = os.path.join(root, name)
    os.mkdir(folder)
    sent = []

    def send():
        if not sent:
            sent.append(1)
            os.kill(os.getpid(), sig)
            time.sleep(0.05)  # the handler runs here

    def listener(event, stage_name):
        if event == "start" and stage_name == stage:
            if swallow:
                try:
                    send()
                except BaseException:
                    pass  # what a careless library does
            else:
                send()

    real_fsync = os.fsync
    if during_write:
        def fsync(fd):
            send()
            real_fsync(fd)
        os.fsync = fsync
    old = signal.signal(sig, signal.SIG_IGN) if ignore else None
    sys.stdout, sys.stderr = io.StringIO(), io.StringIO()
    try:
        with _timing.stage_listener(listener):
            code = main(["match", src, tgt, "-o", os.path.join(folder, "out.json"), "--radius", "0.2", "-q",
                         "--preset", "paper"])
        err = sys.stderr.getvalue()
    finally:
        sys.stdout, sys.stderr = sys.__stdout__, sys.__stderr__
        os.fsync = real_fsync
        if ignore:
            signal.signal(sig, old)
    results[name] = dict(code=code, err=err, files=sorted(os.listdir(folder)))

scenario("sigint_at_load", signal.SIGINT, "load")
scenario("sigterm_at_greedy", signal.SIGTERM, "greedy")
scenario("sighup_at_spectral", signal.SIGHUP, "spectral")
scenario("sigterm_swallowed", signal.SIGTERM, "sampling", swallow=True)
scenario("sigint_swallowed", signal.SIGINT, "base_geodesics", swallow=True)
scenario("sigterm_during_write", signal.SIGTERM, None, during_write=True)
scenario("sighup_ignored", signal.SIGHUP, "sampling", ignore=True)

# A signal while JAX loads (where main defers signals, Signals.deferred): the block runs to its end, then the run stops.
cli_main = sys.modules["isojax.cli.main"]  # (isojax.cli.main the attribute is the function)
real_check, finished = cli_main.check_jax_platform, []
def check_jax_platform():
    os.kill(os.getpid(), signal.SIGINT)
    time.sleep(0.05)  # a handler that raised would raise here
    finished.append(1)
cli_main.check_jax_platform = check_jax_platform
scenario("sigint_while_jax_loads", signal.SIGINT, None)
cli_main.check_jax_platform = real_check
results["sigint_while_jax_loads"]["block_finished"] = bool(finished)
print(json.dumps(results))
"""


@pytest.fixture(scope="module")
def signalled(files, tmp_path_factory):
    root = tmp_path_factory.mktemp("signals")
    driver = root / "driver.py"
    driver.write_text(_DRIVER)
    p = subprocess.run([sys.executable, str(driver), str(files["src.off"]), str(files["tgt.off"]), str(root)],
                       capture_output=True, text=True, timeout=300, env=ENV)
    assert p.returncode == 0, p.stderr
    return json.loads(p.stdout.strip().splitlines()[-1])


@pytest.mark.parametrize(("scenario", "status", "name"), [
    ("sigint_at_load", 130, "SIGINT"), ("sigterm_at_greedy", 143, "SIGTERM"), ("sighup_at_spectral", 129, "SIGHUP"),
    ("sigterm_swallowed", 143, "SIGTERM"), ("sigint_swallowed", 130, "SIGINT"),
    ("sigterm_during_write", 143, "SIGTERM")])
def test_a_signal_stops_the_run_in_one_line_leaving_no_file(signalled, scenario, status, name):
    r = signalled[scenario]
    assert r["code"] == status, r
    assert r["err"] == f"isojax: interrupted by {name} before writing anything\n", r
    assert r["files"] == [], r  # no output, no temporary file


def test_a_signal_while_jax_loads_waits_for_the_import_then_stops_the_run(signalled):
    r = signalled["sigint_while_jax_loads"]  # a KeyboardInterrupt inside jaxlib's extension init aborted the process
    assert r["block_finished"] and r["code"] == 130 and r["files"] == [], r
    assert r["err"] == "isojax: interrupted by SIGINT before writing anything\n", r


def test_a_signal_ignored_from_the_start_stays_ignored(signalled):
    r = signalled["sighup_ignored"]  # nohup's SIGHUP
    assert r["code"] == 0 and r["err"] == "" and r["files"] == ["out.json"], r


def _handlers_installed(pid: int) -> bool:
    """Whether the process catches SIGTERM (Python alone does not: isojax's main has started)."""
    try:
        with open(f"/proc/{pid}/status") as f:
            caught = next(int(line.split()[1], 16) for line in f if line.startswith("SigCgt:"))
    except (OSError, StopIteration):
        return False
    return bool(caught >> (signal.SIGTERM - 1) & 1)


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc/PID/status")
@pytest.mark.parametrize("delay", [0.0, 0.3, 0.8])
def test_ctrl_c_in_the_first_second(files, tmp_path, delay):
    """SIGINT while isojax imports JAX, loads or compiles: status 130, one line, no traceback, no file."""
    _interrupt_at(files, tmp_path, delay)


def _interrupt_at(files, folder, delay: float) -> None:
    """An ``isojax match -q`` (no progress lines: a busy machine may make a stage slow enough for one) sent SIGINT
    ``delay`` s after its handlers are installed: status 130 and one line, or (finished first) a complete output."""
    out_path = folder / "out.json"
    p = subprocess.Popen([sys.executable, "-m", "isojax", "match", str(files["src.off"]), str(files["tgt.off"]), "-o",
                          str(out_path), "--radius", RADIUS, "-q"], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                         text=True, env=ENV)
    t0 = time.monotonic()
    while not _handlers_installed(p.pid) and p.poll() is None and time.monotonic() - t0 < 60:
        time.sleep(0.002)
    time.sleep(delay)
    p.send_signal(signal.SIGINT)
    out, err = p.communicate(timeout=120)
    if p.returncode == 0:  # the run finished before the signal (a fast machine): then it must be complete
        check_result_no_gt(assert_ok(0, out_path))
        return
    assert (p.returncode, err) == (130, "isojax: interrupted by SIGINT before writing anything\n"), (delay, err)
    assert out == "" and list(folder.iterdir()) == []


@pytest.mark.slow
@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc/PID/status")
def test_ctrl_c_while_jax_loads_and_compiles_exits_130(files, tmp_path):
    """SIGINT at every 0.05 s from 0.1 s to 1.7 s after the handlers: JAX being imported, half imported or compiling.
    A signal inside jaxlib's extension init used to abort the process before the line (now deferred,
    `isojax.cli.runtime.Signals.deferred`), and the interpreter's shutdown used to crash after it (status -11;
    `isojax.cli.console` now leaves with os._exit)."""
    for i, delay in enumerate(np.arange(0.1, 1.7, 0.05)):
        folder = tmp_path / str(i)
        folder.mkdir()
        _interrupt_at(files, folder, float(delay))


@pytest.mark.parametrize("value", ["cuda", "bogus"])
def test_jax_platforms_without_that_backend_is_an_environment_error(files, tmp_path, value):
    watch = [tmp_path, files["src.off"].parent]
    before = snapshot(*watch)
    p = subprocess.run([sys.executable, "-m", "isojax", "match", str(files["src.off"]), str(files["tgt.off"]), "-o",
                        str(tmp_path / "out.json")], capture_output=True, text=True, timeout=120,
                       env=dict(ENV, JAX_PLATFORMS=value))
    line = check_error(p.returncode, p.stdout, p.stderr, before, watch,
                       [f"JAX_PLATFORMS={value}: JAX cannot start that backend", "unset JAX_PLATFORMS"])
    assert "internal error" not in line
