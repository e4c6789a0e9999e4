"""Tests of isojax.eval.groundtruth: .vts (1-based) and MAP.txt reading, every error, the vertex-count check, the
extension of a partial map to every vertex (against brute force) and target reordering. Files are written to
``tmp_path``; one test reads the real FAUST .vts files when the shared data set is present."""

from __future__ import annotations

import os
import tempfile

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from isojax import GroundTruthError, IsojaxError
from isojax.eval.groundtruth import (
    VertexMap,
    ground_truth_files,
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
    with pytest.raises(GroundTruthError, match="is a directory"):
        load_pairs_file(tmp_path)  # a directory is not a file
    os.mkfifo(tmp_path / "pipe.vts")
    with pytest.raises(GroundTruthError, match="not a regular file"):
        read_vts(tmp_path / "pipe.vts")


@pytest.mark.parametrize("value", ["nan", "1.5", "inf", "-inf", "x", "0x10", "1e400"])
@pytest.mark.parametrize("reader", [read_vts, load_pairs_file])
def test_a_bad_value_is_named_with_its_line(tmp_path, reader, value):
    f = write(tmp_path / "bad.txt", f"# header\n1 2\n\n3 {value}\n")
    with pytest.raises(GroundTruthError) as info:
        reader(f)
    msg = str(info.value)
    assert msg.startswith(f"{f}: line 4: ") and repr(value) in msg and "not a whole number" in msg, msg


def test_ragged_lines_are_named(tmp_path):
    with pytest.raises(GroundTruthError, match=r"line 3 holds 1 number\(s\), the first entry 2"):
        load_pairs_file(write(tmp_path / "r.txt", "0 1\n2 3\n4\n"))


@pytest.mark.parametrize("spec", ["a.vts,", ",b.vts", ",", " ,b.vts"])
def test_an_empty_vts_name_is_named_as_such(tmp_path, monkeypatch, spec):
    monkeypatch.chdir(tmp_path)
    write(tmp_path / "a.vts", "1\n")
    write(tmp_path / "b.vts", "1\n")
    with pytest.raises(GroundTruthError, match=".vts file name is empty") as info:
        parse_ground_truth(spec, 5, 5)
    assert "not found" not in str(info.value)
    with pytest.raises(GroundTruthError, match="an empty name"):
        parse_ground_truth("", 5, 5)


def test_a_vts_pair_in_folders_with_commas(tmp_path):
    folder = tmp_path / "pose,1"
    folder.mkdir()
    a, b = write(folder / "a.vts", "1\n2\n"), write(folder / "b.vts", "2\n1\n")
    gt = parse_ground_truth(f"{a},{b}", 5, 5)  # the only split whose two files exist
    np.testing.assert_array_equal(gt.tgt, [1, 0])
    assert ground_truth_files(f"{a},{b}") == [str(a), str(b)]


def test_ground_truth_files_names_what_a_spec_reads(tmp_path):
    m = write(tmp_path / "MAP.txt", "0 0\n")
    assert ground_truth_files(None) == [] and ground_truth_files("identity") == []
    assert ground_truth_files(str(m)) == [str(m)] and ground_truth_files(m) == [str(m)]
    assert ground_truth_files("x.vts,y.vts") == ["x.vts", "y.vts"]
    assert ground_truth_files(("x.vts", "y.vts")) == ["x.vts", "y.vts"]
    assert ground_truth_files(VertexMap([0], [0], "m")) == []


# ---------------------------------------------------------------------------------------------------------------------
# VertexMap checks its arrays


@pytest.mark.parametrize(
    ("src", "tgt", "fragment"),
    [
        ([0, -1, 2], [0, 1, 2], "negative source vertex index -1"),
        ([0, 1, 2], [0, 1, -7], "negative target vertex index -7"),
        ([0, 1, 2], [0, 1], "3 source vertices but 2 target vertices"),
        ([], [], "no pairs"),
        ([[0, 1], [2, 3]], [0, 1], "shape (2, 2)"),
        ([0.5, 1.0], [0, 1], "0.5 is not a whole number"),
        ([0, np.nan], [0, 1], "is not a whole number"),
        (["a", "b"], [0, 1], "dtype <U1"),
        ([0, 1], [[0], [1, 2]], "not an array"),
        ([1e30, 1], [0, 1], "far too large"),
    ],
)
def test_vertex_map_refuses_what_would_wrap_round_or_break(src, tgt, fragment):
    with pytest.raises(GroundTruthError) as info:
        VertexMap(src, tgt, "mine")
    msg = str(info.value)
    assert msg.startswith("mine: ") and fragment in msg and "\n" not in msg, msg


def test_vertex_map_stores_int64_arrays_and_stays_a_tuple():
    gt = VertexMap([0, 2], np.array([1.0, 3.0]), "m")
    assert gt.src.dtype == gt.tgt.dtype == np.int64
    np.testing.assert_array_equal(gt.tgt, [1, 3])
    src, tgt, desc = gt  # still a NamedTuple
    assert desc == "m" and gt._fields == ("src", "tgt", "description")


# ---------------------------------------------------------------------------------------------------------------------
# Any bytes: a map or a GroundTruthError, never another exception

_TOKENS = ["0", "1", "2", "7", "-1", "1.0", "1.5", "nan", "inf", "1e30", "1e400", "x", "#", "# c", "", "  ", "\t",
           "99999999999999999999999", "\x00", "\u00e9", "1_0", "+3"]


def _text_like():
    line = st.lists(st.sampled_from(_TOKENS), max_size=4).map(" ".join)
    return st.lists(line, max_size=12).map(lambda lines: "\n".join(lines).encode("utf-8", "surrogatepass"))


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(a=st.one_of(st.binary(max_size=300), _text_like()), b=st.one_of(st.binary(max_size=300), _text_like()),
       n=st.integers(1, 10))
def test_fuzz_ground_truth_parsers(a, b, n):
    with tempfile.TemporaryDirectory() as d:
        pa, pb = os.path.join(d, "a.vts"), os.path.join(d, "b.vts")
        open(pa, "wb").write(a)
        open(pb, "wb").write(b)
        for call in (lambda: read_vts(pa), lambda: load_pairs_file(pa), lambda: parse_ground_truth(f"{pa},{pb}", n, n),
                     lambda: parse_ground_truth(pa, n, n)):
            try:
                out = call()
            except IsojaxError as e:
                assert "\n" not in str(e)
                continue
            if isinstance(out, VertexMap):
                assert out.src.min() >= 0 and out.tgt.min() >= 0 and len(out.src) == len(out.tgt) > 0


@settings(max_examples=100, deadline=None)
@given(src=st.lists(st.one_of(st.integers(-5, 10**20), st.floats(allow_nan=True)), max_size=6),
       tgt=st.lists(st.one_of(st.integers(-5, 10**20), st.floats(allow_nan=True)), max_size=6))
def test_fuzz_vertex_map(src, tgt):
    try:
        gt = VertexMap(src, tgt, "fuzz")
    except IsojaxError:
        return
    assert gt.src.dtype == np.int64 and gt.src.min() >= 0 and gt.tgt.min() >= 0 and len(gt.src) == len(gt.tgt)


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
