"""Tests of isojax.cli: ``isojax demo`` and ``isojax match`` in-process through `main`, every bad input's exit status 2
with one ``isojax: error:`` line and no output file, and one run through a real subprocess.

The meshes are the small generated demo pair (``resolution=40``, about 2k vertices) written to ``tmp_path`` files;
every match uses ``--radius 0.2`` so the jitted stages compile once per test session.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import trimesh

from isojax.cli import main
from isojax.demo import make_demo_pair

RADIUS = "0.2"
REQUIRED_KEYS = {
    "base_idx_src",
    "base_idx_tgt",
    "matches",
    "unmatched_source",
    "radius",
    "d_iso_initial",
    "d_iso",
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


def run(capsys, *args) -> tuple[int, str, str]:
    code = main([str(a) for a in args])
    cap = capsys.readouterr()
    return code, cap.out, cap.err


def assert_ok(code: int, out_path: Path) -> dict:
    assert code == 0
    d = json.loads(out_path.read_text())
    assert not list(out_path.parent.glob(".*.tmp")), "the temporary file was left behind"
    return d


def assert_bad_input(code: int, err: str, out_path: Path) -> str:
    """Exit 2, one stderr line ``isojax: error: ...``, no traceback, no output (or temporary) file."""
    assert code == 2, err
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith("isojax: error: "), err
    assert "Traceback" not in err
    assert not out_path.exists()
    assert not list(out_path.parent.glob(".*.tmp"))
    return lines[0]


def check_result(d: dict) -> None:
    check_result_no_gt(d)
    assert REQUIRED_KEYS <= d.keys()
    assert d["d_ground_floor"] <= d["d_ground"] + 1e-6


def check_result_no_gt(d: dict) -> None:
    assert REQUIRED_KEYS - {"d_ground", "v_ground_max", "d_ground_floor"} <= d.keys()
    assert d["d_iso"] <= d["d_iso_initial"] + 1e-6  # the greedy never increases D_iso
    src, tgt = set(d["base_idx_src"]), set(d["base_idx_tgt"])
    assert d["matches"] and all(s in src and t in tgt for s, t in d["matches"])
    assert len({s for s, _ in d["matches"]}) == len(d["matches"])
    assert set(d["unmatched_source"]) == src - {s for s, _ in d["matches"]}
    assert all(isinstance(v, float) and v >= 0 for v in d["timings"].values())
    assert d["timings"]["total"] >= max(v for k, v in d["timings"].items() if k != "total")


# ---------------------------------------------------------------------------------------------------------------------
# Commands that succeed


def test_help_version_and_usage_errors(capsys):
    code, out, _ = run(capsys, "--help")
    assert code == 0 and "match" in out and "demo" in out
    code, out, _ = run(capsys, "match", "--help")
    assert code == 0 and "--ground-truth" in out and "(default: 0.1)" in out  # defaults are read from MatchConfig
    code, out, _ = run(capsys, "--version")
    assert code == 0 and out.startswith("isojax ")
    assert run(capsys)[0] == 2  # no command
    assert run(capsys, "match", "a.off")[0] == 2  # no target
    assert run(capsys, "match", "a.off", "b.off", "-o", "x.json", "--sampling", "bogus")[0] == 2
    assert run(capsys, "match", "a.off", "b.off", "-o", "x.json", "--radius", "0.1", "--n-bases", "40")[0] == 2


def test_demo(tmp_path, capsys):
    out_path = tmp_path / "demo.json"
    code, out, err = run(capsys, "demo", "-o", out_path)
    d = assert_ok(code, out_path)
    check_result(d)
    assert d["ground_truth"] == "identity"
    assert "units of r = patch radius" in out
    assert f"{d['d_iso_initial']:.3f} -> {d['d_iso']:.3f}" in out
    assert f"{d['d_ground_initial']:.3f} -> {d['d_ground']:.3f}" in out
    assert f"{d['d_ground_floor']:.3f}" in out and "floor" in out and "v_iso*" in out and "v_ground*" in out
    assert d["description"] in out
    assert "Traceback" not in err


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
    assert f"{d['d_iso_initial']:.3f} -> {d['d_iso']:.3f}" in out and "D_ground" in out and "floor" in out
    assert err == ""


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
    code, _, err = run(capsys, *args)
    assert "2 connected components" in assert_bad_input(code, err, out_path) and "--largest-component" in err
    d = assert_ok(run(capsys, *args, "--largest-component")[0], out_path)
    check_result(d)
    assert max(d["base_idx_src"]) < len(Vs)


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
    code, _, err = run(capsys, *args)
    assert "non-manifold" in assert_bad_input(code, err, out_path) and "--allow-nonmanifold" in err
    code, _, err = run(capsys, *args, "--allow-nonmanifold")
    check_result_no_gt(assert_ok(code, out_path))
    assert err.startswith("isojax: warning:") and "non-manifold" in err and "Traceback" not in err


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


def write_bad_files(tmp: Path, pair) -> None:
    """The files the `BAD` cases name, written into ``tmp``."""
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
    trimesh.Trimesh(Vs, F, process=False).export(tmp / "soup.stl")
    ico = trimesh.creation.icosphere(subdivisions=3)
    write_off(tmp / "sphere.off", ico.vertices, ico.faces)
    (tmp / "past.vts").write_text(f"1\n2\n{len(Vs) + 5}\n")
    (tmp / "ok.vts").write_text("1\n2\n3\n")
    (tmp / "bad_map.txt").write_text("0 1\n2 x\n")


# id: (arguments after "match", words the error line must hold). {src}, {tgt}: the good pair; {t}: the test's tmp_path.
BAD = {
    "missing file": ("{t}/nope.off {tgt}", "no such file"),
    "empty file": ("{t}/empty.off {tgt}", "empty file"),
    "corrupt file": ("{t}/garbage.off {tgt}", "garbage.off"),
    "point cloud ply": ("{t}/cloud.ply {tgt}", "point cloud"),
    "point cloud obj": ("{src} {t}/cloud.obj", "point cloud"),
    "nan coordinates": ("{t}/nan.off {tgt}", "NaN"),
    "faces out of range": ("{t}/range.ply {tgt}", "face indices out of range"),
    "faces out of range off": ("{t}/range.off {tgt}", "range.off"),  # trimesh's OFF reader refuses it already
    "stl duplicate vertices": ("{t}/soup.stl {tgt}", "soup.stl"),
    "unknown extension": ("{t}/bad_map.txt {tgt}", "bad_map.txt"),
    "radius gives one base": ("{src} {tgt} --radius 0.95", "--radius"),
    "radius 0": ("{src} {tgt} --radius 0", "radius"),
    "radius 1.5": ("{src} {tgt} --radius 1.5", "radius"),
    "radius nan": ("{src} {tgt} --radius nan", "radius"),
    "k 0": ("{src} {tgt} --k 0", "k=0"),
    "n-bases 2": ("{src} {tgt} --n-bases 2", "n_bases"),
    "vts past the mesh": ("{src} {tgt} --ground-truth {t}/past.vts,{t}/ok.vts", "past the source mesh"),
    "vts missing": ("{src} {tgt} --ground-truth {t}/ok.vts,{t}/nope.vts", "not found"),
    "map not integers": ("{src} {tgt} --ground-truth {t}/bad_map.txt", "bad_map.txt"),
    "map missing": ("{src} {tgt} --ground-truth {t}/nope.txt", "not found"),
    "identity, vertex counts differ": ("{src} {t}/sphere.off --ground-truth identity", "vertex counts"),
    "output directory missing": ("{src} {tgt} -o {t}/no/such/out.json", "does not exist"),
    "output is a directory": ("{src} {tgt} -o {t}", "directory"),
}


@pytest.mark.parametrize("case", list(BAD))
def test_bad_input(case, pair, files, tmp_path, capsys):
    write_bad_files(tmp_path, pair)
    args, words = BAD[case]
    args = args.format(src=files["src.off"], tgt=files["tgt.off"], t=tmp_path).split()
    out_path = tmp_path / "out.json"
    if "-o" not in args:
        args += ["-o", out_path]
    if "--radius" not in args and "--n-bases" not in args:
        args += ["--radius", RADIUS]
    code, _, err = run(capsys, "match", *args)
    assert words in assert_bad_input(code, err, out_path)
    assert not (tmp_path / "no").exists()


def test_demo_bad_radius(tmp_path, capsys):
    out_path = tmp_path / "demo.json"
    code, _, err = run(capsys, "demo", "-o", out_path, "--radius", "1.5")
    assert "radius" in assert_bad_input(code, err, out_path)


def test_failed_run_keeps_existing_output(files, tmp_path, capsys):
    out_path = tmp_path / "out.json"
    out_path.write_text("previous result\n")
    code, _, err = run(capsys, "match", files["src.off"], files["tgt.off"], "-o", out_path, "--radius", "0.95")
    assert code == 2 and err.startswith("isojax: error:")
    assert out_path.read_text() == "previous result\n"
    assert not list(tmp_path.glob(".*.tmp"))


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


def test_subprocess_exit_status(files, tmp_path):
    """End to end: a real process exits with status 2, one stderr line and no traceback."""
    out_path = tmp_path / "out.json"
    (tmp_path / "garbage.off").write_bytes(b"OFF\n3 1 0\nnot numbers at all\n\x00\xff\n")
    p = subprocess.run(
        [
            sys.executable,
            "-m",
            "isojax.cli",
            "match",
            str(tmp_path / "garbage.off"),
            str(files["tgt.off"]),
            "-o",
            str(out_path),
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert p.returncode == 2, p.stderr
    assert p.stderr.strip().splitlines() == [p.stderr.strip()] and p.stderr.startswith("isojax: error: ")
    assert "Traceback" not in p.stderr and "garbage.off" in p.stderr
    assert p.stdout == "" and not out_path.exists()
