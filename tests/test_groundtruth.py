"""Tests of isojax.eval.groundtruth: .vts (1-based) and MAP.txt reading, every error, the vertex-count check, the
extension of a partial map to every vertex (against brute force) and target reordering. Files are written to
``tmp_path``; one test reads the real FAUST .vts files when the shared data set is present."""

from __future__ import annotations

import numpy as np
import pytest

from isojax import GroundTruthError
from isojax.eval.groundtruth import (
    VertexMap,
    identity_map,
    load_pairs_file,
    load_vts_pair,
    parse_ground_truth,
    read_vts,
    true_images,
)


def write(path, text: str):
    path.write_text(text)
    return path


# ---------------------------------------------------------------------------------------------------------------------
# .vts


def test_vts_is_one_based(tmp_path):
    f = write(tmp_path / "a.vts", "1\n5\n3\n")
    idx = read_vts(f)
    np.testing.assert_array_equal(idx, [0, 4, 2])
    assert idx.dtype == np.int64


def test_vts_takes_the_first_column_and_skips_comments_and_blank_lines(tmp_path):
    f = write(tmp_path / "b.vts", "# header\n2 7 9\n\n4 1 1\n  \n6 0 0\n")
    np.testing.assert_array_equal(read_vts(f), [1, 3, 5])


def test_vts_accepts_integral_floats(tmp_path):
    np.testing.assert_array_equal(read_vts(write(tmp_path / "c.vts", "1.0\n2e1\n")), [0, 19])


def test_vts_with_a_zero_index_is_rejected(tmp_path):
    f = write(tmp_path / "zero.vts", "3\n0\n2\n")
    with pytest.raises(GroundTruthError, match="1-based") as info:
        read_vts(f)
    assert "zero.vts" in str(info.value)


@pytest.mark.parametrize("as_tuple", [False, True])
def test_vts_pointing_past_the_mesh_raises(tmp_path, as_tuple):
    a = write(tmp_path / "src.vts", "1\n2\n10\n")  # 0-based 9: fine for 10 vertices
    b = write(tmp_path / "tgt.vts", "3\n11\n1\n")  # 0-based 10: past a 10-vertex target
    spec = (str(a), str(b)) if as_tuple else f"{a},{b}"
    gt = parse_ground_truth(spec, 10, 11)
    np.testing.assert_array_equal(gt.src, [0, 1, 9])
    np.testing.assert_array_equal(gt.tgt, [2, 10, 0])
    with pytest.raises(GroundTruthError, match="past the target mesh's 10 vertices") as info:
        parse_ground_truth(spec, 10, 10)
    assert "tgt.vts" in str(info.value) and "1-based" in str(info.value)
    with pytest.raises(GroundTruthError, match="past the source mesh's 9 vertices"):
        parse_ground_truth(spec, 9, 11)


def test_vts_pair_of_different_lengths_raises(tmp_path):
    a = write(tmp_path / "a.vts", "1\n2\n3\n")
    b = write(tmp_path / "b.vts", "1\n2\n")
    with pytest.raises(GroundTruthError, match="3 vs 2 lines") as info:
        load_vts_pair(a, b)
    assert "a.vts" in str(info.value) and "b.vts" in str(info.value)


MALFORMED = {
    "text": "hello world\n",
    "empty": "",
    "only_comments": "# nothing here\n\n",
    "ragged": "1 2\n3\n4 5\n",
    "fraction": "1\n2.5\n",
    "nan": "1\nnan\n",
    "inf": "1\ninf\n",
}


@pytest.mark.parametrize("kind", sorted(MALFORMED))
def test_malformed_vts_raises_with_the_file_name(tmp_path, kind):
    f = write(tmp_path / f"bad_{kind}.vts", MALFORMED[kind])
    with pytest.raises(GroundTruthError) as info:
        read_vts(f)
    assert f"bad_{kind}.vts" in str(info.value)


@pytest.mark.parametrize("kind", sorted(MALFORMED))
def test_malformed_map_raises_with_the_file_name(tmp_path, kind):
    f = write(
        tmp_path / f"bad_{kind}_MAP.txt", MALFORMED[kind].replace("\n", " 1\n") if kind == "ragged" else MALFORMED[kind]
    )
    with pytest.raises(GroundTruthError) as info:
        load_pairs_file(f)
    assert f"bad_{kind}_MAP.txt" in str(info.value)


@pytest.mark.parametrize("reader", [read_vts, load_pairs_file])
def test_huge_index_raises_ground_truth_error(tmp_path, reader):
    f = write(tmp_path / "huge.txt", "1 1\n1e30 2\n")
    with pytest.raises(GroundTruthError, match="huge.txt"):
        reader(f)


def test_binary_file_raises(tmp_path):
    f = tmp_path / "binary.vts"
    f.write_bytes(b"\xff\xfe\x00\x81\x82")
    with pytest.raises(GroundTruthError, match="binary.vts"):
        read_vts(f)


def test_missing_file_raises(tmp_path):
    with pytest.raises(GroundTruthError, match="not found") as info:
        read_vts(tmp_path / "nowhere.vts")
    assert "nowhere.vts" in str(info.value)
    with pytest.raises(GroundTruthError, match="not found"):
        load_pairs_file(tmp_path)  # a directory is not a file


# ---------------------------------------------------------------------------------------------------------------------
# MAP.txt and parse_ground_truth


def test_map_file_is_parsed(tmp_path):
    f = write(tmp_path / "MAP.txt", "# src tgt\n0 5\n3 2\n\n7 7\n")
    gt = load_pairs_file(f)
    np.testing.assert_array_equal(gt.src, [0, 3, 7])
    np.testing.assert_array_equal(gt.tgt, [5, 2, 7])
    assert gt.description == "MAP.txt"
    gt2 = parse_ground_truth(str(f), 8, 8)
    np.testing.assert_array_equal(gt2.tgt, gt.tgt)
    with pytest.raises(GroundTruthError, match="past the target"):
        parse_ground_truth(f, 8, 7)


def test_map_file_with_three_columns_raises(tmp_path):
    with pytest.raises(GroundTruthError, match="found 3 columns"):
        load_pairs_file(write(tmp_path / "MAP3.txt", "0 1 2\n3 4 5\n"))


def test_map_file_with_a_negative_index_raises(tmp_path):
    with pytest.raises(GroundTruthError, match="negative vertex index -1") as info:
        load_pairs_file(write(tmp_path / "MAPneg.txt", "0 1\n-1 4\n"))
    assert "MAPneg.txt" in str(info.value)


def test_map_path_with_a_comma_in_its_folder(tmp_path):
    folder = tmp_path / "pair,1"
    folder.mkdir()
    f = write(folder / "MAP.txt", "0 1\n2 3\n")
    gt = parse_ground_truth(f, 5, 5)
    np.testing.assert_array_equal(gt.tgt, [1, 3])


def test_parse_ground_truth_specs():
    assert parse_ground_truth(None, 5, 5) is None
    gt = parse_ground_truth("identity", 6, 6)
    np.testing.assert_array_equal(gt.src, np.arange(6))
    np.testing.assert_array_equal(gt.tgt, np.arange(6))
    with pytest.raises(GroundTruthError, match="equal vertex counts"):
        parse_ground_truth("identity", 6, 7)
    vm = VertexMap(np.array([0, 1]), np.array([4, 8]), "mine")
    assert parse_ground_truth(vm, 2, 9) is vm
    with pytest.raises(GroundTruthError, match="mine: target vertex 8 is past"):
        parse_ground_truth(vm, 2, 8)
    with pytest.raises(GroundTruthError, match="pass 'identity'"):
        parse_ground_truth(42, 2, 2)


def test_identity_map():
    gt = identity_map(4)
    np.testing.assert_array_equal(gt.src, np.arange(4))
    np.testing.assert_array_equal(gt.tgt, np.arange(4))
    gt.tgt[0] = 99
    assert gt.src[0] == 0  # two separate arrays


# ---------------------------------------------------------------------------------------------------------------------
# true_images and target reordering


def test_true_images_extend_a_partial_map_by_the_nearest_listed_vertex(blob, geo_blob, blob_all_pairs):
    rng = np.random.default_rng(0)
    nv = blob.n_vertices
    listed = rng.choice(nv, 60, replace=False)
    gt = VertexMap(listed, rng.integers(0, 5000, 60), "partial")
    images, reach = true_images(gt, geo_blob)
    D = blob_all_pairs[listed]  # [60, nv]
    nearest = np.argmin(D, axis=0)
    np.testing.assert_array_equal(images, gt.tgt[nearest])
    np.testing.assert_allclose(reach, D.min(axis=0) / geo_blob.diameter, rtol=1e-12, atol=1e-15)
    np.testing.assert_array_equal(reach[listed], 0.0)
    np.testing.assert_array_equal(images[listed], gt.tgt)
    some = np.array([5, 600, 17, 5])
    sub_images, sub_reach = true_images(gt, geo_blob, some)
    np.testing.assert_array_equal(sub_images, images[some])
    np.testing.assert_array_equal(sub_reach, reach[some])


def test_true_images_of_a_complete_map(blob, geo_blob):
    order = np.random.default_rng(1).permutation(blob.n_vertices)
    gt = VertexMap(order, order + 1000, "complete, shuffled lines")
    images, reach = true_images(gt, geo_blob, np.array([0, 3, 641]))
    np.testing.assert_array_equal(images, [1000, 1003, 1641])
    np.testing.assert_array_equal(reach, 0.0)


def test_true_images_keep_the_first_of_repeated_entries(geo_blob):
    gt = VertexMap(np.array([10, 20, 10]), np.array([1, 2, 3]), "repeated")
    images, _ = true_images(gt, geo_blob, np.array([10, 20]))
    np.testing.assert_array_equal(images, [1, 2])


def test_permuted_target_is_consistent_with_a_shuffled_target():
    rng = np.random.default_rng(2)
    V_tgt = rng.normal(size=(50, 3))
    gt = VertexMap(rng.integers(0, 40, 30), rng.integers(0, 50, 30), "map")
    order = rng.permutation(50)  # new vertex a is old vertex order[a]
    V_new = V_tgt[order]
    moved = gt.permuted_target(order)
    np.testing.assert_array_equal(V_new[moved.tgt], V_tgt[gt.tgt])
    np.testing.assert_array_equal(moved.src, gt.src)
    assert "shuffled" in moved.description
    back = moved.permuted_target(np.argsort(order))
    np.testing.assert_array_equal(back.tgt, gt.tgt)


# ---------------------------------------------------------------------------------------------------------------------
# Real files


def test_faust_vts_files_fit_their_meshes(data_dir):
    folder = data_dir / "faust_5k_bcicp" / "vtx_5k"
    counts = {}
    for line in (data_dir / "MANIFEST.tsv").read_text().splitlines()[1:]:
        cols = line.split("\t")
        counts[cols[0]] = int(cols[3])
    a, b = folder / "corres" / "tr_reg_000.vts", folder / "corres" / "tr_reg_001.vts"
    n_a, n_b = counts["faust_5k_bcicp/vtx_5k/tr_reg_000.off"], counts["faust_5k_bcicp/vtx_5k/tr_reg_001.off"]
    gt = parse_ground_truth(f"{a},{b}", n_a, n_b)
    assert len(gt.src) == len(gt.tgt) == 5000
    assert gt.src.min() >= 0 and gt.src.max() < n_a and gt.tgt.max() < n_b
    raw = np.loadtxt(a, dtype=np.int64)
    np.testing.assert_array_equal(gt.src, raw - 1)
    with pytest.raises(GroundTruthError, match="past"):
        parse_ground_truth(f"{a},{b}", int(gt.src.max()), n_b)
