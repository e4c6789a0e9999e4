"""The defect battery on real meshes, from the command line (slow): every defect of `isojax.eval.defects` injected
into a FAUST target, matched with default settings: exit 0, exactly the expected warning lines, the dense map in the
file's own order and length, and its dense error within 0.01 of the clean mesh's. Point clouds: FAUST and TOSCA
vertices with the faces removed, against each other and against a mesh."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import trimesh

from isojax.cli import main
from isojax.eval.defects import DEFECTS, inject
from isojax.eval.groundtruth import VertexMap, load_vts_pair

pytestmark = pytest.mark.slow

FAUST = ("faust_5k_bcicp", "vtx_5k")
# Dense errors of the CLI's maps against the ground truth differ from the clean mesh's by at most this (sqrt area).
TOLERANCE = 0.01


def write_off(path: Path, V, F=None) -> Path:
    F = np.zeros((0, 3), dtype=int) if F is None else F
    lines = [f"OFF\n{len(V)} {len(F)} 0\n"] + [f"{x:.17g} {y:.17g} {z:.17g}\n" for x, y, z in V]
    lines += [f"3 {a} {b} {c}\n" for a, b, c in F]
    path.write_text("".join(lines))
    return path


def independent_kinds(V, F) -> list[str]:
    """The repair kinds a mesh needs, found by trimesh and plain NumPy (not by isojax's loader), in its order."""
    t = trimesh.Trimesh(V, F, process=False)
    e = np.sort(np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]]), axis=1)
    _, counts = np.unique(e, axis=0, return_counts=True)
    kinds = []
    if (t.area_faces <= 0).any():
        kinds.append("degenerate_faces")
    if (counts > 2).any():
        kinds.append("nonmanifold_edges")
    if len(np.unique(F)) < len(V):
        kinds.append("unreferenced_vertices")
    if _face_components(F) > 1:
        kinds.append("components")
    if not t.is_winding_consistent:
        kinds.append("winding")
    if (counts == 1).any():
        kinds.append("boundaries")
    return kinds


def _face_components(F) -> int:
    """Connected components of faces joined across every shared edge, however many faces share it (trimesh's
    face_adjacency joins only edges of exactly two faces, so a part hanging on a non-manifold edge would count)."""
    import scipy.sparse as sp
    from scipy.sparse.csgraph import connected_components

    e = np.sort(np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]]), axis=1)
    _, edge_id = np.unique(e, axis=0, return_inverse=True)
    face = np.tile(np.arange(len(F)), 3)
    incidence = sp.coo_matrix((np.ones(len(face)), (face, edge_id.ravel())), shape=(len(F), edge_id.max() + 1))
    return connected_components(incidence @ incidence.T, directed=False)[0]


def run_cli(capsys, *args) -> tuple[int, str, str]:
    capsys.readouterr()
    code = main([str(a) for a in args])
    out = capsys.readouterr()
    return code, out.out, out.err


def dense_error(report_path: Path, source: Path, target, gt: VertexMap) -> float:
    import isojax
    from isojax.eval.metrics import dense_errors

    d = json.loads(report_path.read_text())
    geo_s = isojax.MeshGeodesics(isojax.load_mesh(source))
    geo_t = isojax.MeshGeodesics(isojax.load_mesh(target))
    return float(dense_errors(np.asarray(d["dense_map"]), geo_s, geo_t, gt, sample=1000).mean())


@pytest.fixture(scope="module")
def faust_pair(data_dir, tmp_path_factory):
    folder = data_dir.joinpath(*FAUST)
    src, tgt = folder / "tr_reg_000.off", folder / "tr_reg_001.off"
    gt = load_vts_pair(folder / "corres" / "tr_reg_000.vts", folder / "corres" / "tr_reg_001.vts")
    m = trimesh.load(tgt, process=False)
    return src, tgt, np.asarray(m.vertices), np.asarray(m.faces), gt


@pytest.fixture(scope="module")
def clean_error(faust_pair, tmp_path_factory):
    src, tgt, _, _, gt = faust_pair
    out = tmp_path_factory.mktemp("clean") / "out.json"
    assert main(["match", str(src), str(tgt), "-o", str(out), "--dense", "-q"]) == 0
    return dense_error(out, src, tgt, gt)


@pytest.mark.parametrize("defect", list(DEFECTS))
def test_defect_battery_from_the_command_line(defect, faust_pair, clean_error, tmp_path, capsys):
    src, _, V, F, gt = faust_pair
    d = inject(V, F, defect, seed=0)
    target = write_off(tmp_path / f"{defect}.off", d.V, d.F)
    before = target.read_bytes()
    out = tmp_path / "out.json"
    code, _, err = run_cli(capsys, "match", src, target, "-o", out, "--dense", "-q")
    assert code == 0, err
    report = json.loads(out.read_text())
    expected = list(d.kinds) if defect not in ("decimated", "remeshed") else independent_kinds(d.V, d.F)
    assert [r["kind"] for r in report["repairs"]] == expected
    assert err.splitlines() == [f"isojax: warning: {target}: {r['found']}; {r['action']}" for r in report["repairs"]]
    assert target.read_bytes() == before  # the input file is never changed
    n_source = len(trimesh.load(src, process=False).vertices)
    assert len(report["dense_map"]) == n_source  # the source file's own order and length
    truth = VertexMap(gt.src, d.truth[gt.tgt], "gt")
    keep = np.isin(truth.tgt, np.unique(d.F))  # a hole's removed vertices have no true image left
    err_defect = dense_error(out, src, target, VertexMap(truth.src[keep], truth.tgt[keep], "gt"))
    assert abs(err_defect - clean_error) <= TOLERANCE, (err_defect, clean_error)


# FAUST tr_reg_000 -> tr_reg_001 as clouds is matched and written, but not accurately yet (unshuffled, it confused
# the whole body, dense error 0.62; docs/results.md section 7, issue 14 open): its accuracy is not asserted.
@pytest.mark.parametrize(("dataset", "a", "b", "accurate"), [(FAUST, "tr_reg_000", "tr_reg_001", False),
                                                             (("tosca_isometric_5k_bcicp", "vtx_5k"), "dog0", "dog5",
                                                              True)])
@pytest.mark.parametrize("mode", ["points-points", "mesh-points"])
def test_point_clouds_from_the_command_line(dataset, a, b, accurate, mode, data_dir, tmp_path, capsys):
    folder = data_dir.joinpath(*dataset)
    gt = load_vts_pair(folder / "corres" / f"{a}.vts", folder / "corres" / f"{b}.vts")
    src = folder / f"{a}.off"
    if mode == "points-points":
        src = write_off(tmp_path / "src_points.off", trimesh.load(src, process=False).vertices)
    tgt = write_off(tmp_path / "tgt_points.off", trimesh.load(folder / f"{b}.off", process=False).vertices)
    out = tmp_path / "out.json"
    code, _, err = run_cli(capsys, "match", src, tgt, "-o", out, "--dense", "-q")
    assert code == 0, err
    assert all(line.startswith("isojax: warning:") and "duplicate points" in line for line in err.splitlines())
    assert len(json.loads(out.read_text())["dense_map"]) == len(trimesh.load(src, process=False).vertices)
    # Scored on the target's mesh (the points are its vertices): the target for a point-cloud pair is 0.04.
    if accurate:
        assert dense_error(out, folder / f"{a}.off", folder / f"{b}.off", gt) <= 0.04
