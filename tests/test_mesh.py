"""Tests of isojax.geometry.mesh: reading files and arrays, every validation check, and the mesh's derived quantities.

Meshes are made in code; files are written to ``tmp_path``. Vertex-order tests write OBJ/OFF with a writer of our own
(17 significant digits) so the arrays read back can be compared exactly with the arrays written.
"""

from __future__ import annotations

import os
import tempfile
import warnings
from pathlib import Path

import numpy as np
import pytest
import trimesh
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from isojax.errors import ComponentError, IsojaxError, IsojaxWarning, MeshError, MeshFileError, NonManifoldError
from isojax.geometry.mesh import Mesh, edge_graph, load_mesh

# ---------------------------------------------------------------------------------------------------------------------
# Small meshes and writers


def tetra() -> tuple[np.ndarray, np.ndarray]:
    """A closed tetrahedron: ``V`` [4, 3], ``F`` [4, 3], outward winding."""
    V = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]])
    F = np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]])
    return V, F


def strip(offset=(10.0, 0.0, 0.0)) -> tuple[np.ndarray, np.ndarray]:
    """An open strip of 4 triangles over 6 vertices (same face count as `tetra`, more vertices)."""
    V = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0], [0, 2, 0], [1, 2, 0]], dtype=float) + offset
    F = np.array([[0, 1, 2], [1, 3, 2], [2, 3, 4], [3, 5, 4]])
    return V, F


def fin() -> tuple[np.ndarray, np.ndarray]:
    """Three triangles sharing the edge (0, 1): one non-manifold edge."""
    V = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1]], dtype=float)
    F = np.array([[0, 1, 2], [0, 1, 3], [0, 1, 4]])
    return V, F


def ico(subdivisions: int = 2) -> trimesh.Trimesh:
    return trimesh.creation.icosphere(subdivisions=subdivisions)


def stack(*parts: tuple[np.ndarray, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """Concatenate (V, F) parts into one disconnected mesh."""
    Vs, Fs, offset = [], [], 0
    for V, F in parts:
        Vs.append(V)
        Fs.append(F + offset)
        offset += len(V)
    return np.concatenate(Vs), np.concatenate(Fs)


def permuted(V: np.ndarray, F: np.ndarray, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """The same surface with its vertices stored in a random order."""
    perm = np.random.default_rng(seed).permutation(len(V))  # new vertex k is old vertex perm[k]
    inv = np.argsort(perm)
    return V[perm], inv[F]


def write_obj(path: Path, V, F) -> Path:
    lines = [f"v {x:.17g} {y:.17g} {z:.17g}" for x, y, z in V] + ["f " + " ".join(str(i + 1) for i in f) for f in F]
    path.write_text("\n".join(lines) + "\n")
    return path


def write_off(path: Path, V, F) -> Path:
    lines = ["OFF", f"{len(V)} {len(F)} 0"] + [f"{x:.17g} {y:.17g} {z:.17g}" for x, y, z in V]
    lines += [f"{len(f)} " + " ".join(str(i) for i in f) for f in F]
    path.write_text("\n".join(lines) + "\n")
    return path


def check_message(err: pytest.ExceptionInfo, name: str, *fragments: str) -> str:
    """The message is one line ``"{name}: {problem}; {fix}"`` and contains every fragment."""
    msg = str(err.value)
    assert "\n" not in msg, msg
    assert msg.startswith(f"{name}: "), msg
    assert "; " in msg, msg
    for frag in fragments:
        assert frag in msg, f"{frag!r} not in {msg!r}"
    return msg


# ---------------------------------------------------------------------------------------------------------------------
# Round trips and vertex order


@pytest.mark.parametrize("ext", ["off", "ply", "obj"])
def test_trimesh_export_round_trip(tmp_path, ext):
    m = ico()
    path = tmp_path / f"sphere.{ext}"
    m.export(path)
    mesh = load_mesh(path)
    assert mesh.name == os.fspath(path)
    np.testing.assert_allclose(mesh.vertices, m.vertices, atol=1e-7)  # OBJ/OFF export rounds to ~8 digits
    np.testing.assert_array_equal(mesh.faces, m.faces)
    np.testing.assert_array_equal(mesh.vertex_index, np.arange(len(m.vertices)))
    assert mesh.n_input_vertices == len(m.vertices)


def test_stl_has_no_shared_vertices_so_duplicates_are_welded(tmp_path):
    # trimesh's STL reader keeps 3 vertices per face even with process=False, so every corner is a duplicate.
    m = ico(1)
    path = tmp_path / "sphere.stl"
    m.export(path)
    assert len(trimesh.load(path, process=False).vertices) == 3 * len(m.faces)
    with pytest.raises(MeshError, match="duplicate vertices") as err:
        load_mesh(path, strict=True)
    n_dup = 3 * len(m.faces) - len(m.vertices)
    check_message(err, os.fspath(path), f"{n_dup} duplicate vertices", "STL", "merge_vertices")
    with pytest.warns(IsojaxWarning, match=f"{n_dup} duplicate vertices .*welded"):
        mesh = load_mesh(path)
    assert mesh.n_vertices == len(m.vertices) and mesh.n_input_vertices == 3 * len(m.faces)
    assert len(mesh.boundary_edges) == 0 and np.isclose(mesh.area, m.area)


@pytest.mark.parametrize("writer", [write_obj, write_off], ids=["obj", "off"])
def test_vertex_order_preserved_exactly(tmp_path, writer):
    V, F = permuted(ico().vertices, ico().faces, seed=1)
    path = writer(tmp_path / f"shuffled.{writer.__name__[-3:]}", V, F)
    mesh = load_mesh(path)
    np.testing.assert_array_equal(mesh.vertices, V)
    np.testing.assert_array_equal(mesh.faces, F)


def test_obj_unreferenced_vertex_is_not_silently_dropped(tmp_path):
    # trimesh's OBJ reader drops unreferenced vertices (shifting later indices) unless maintain_order=True.
    V, F = tetra()
    V = np.insert(V, 1, [5.0, 5.0, 5.0], axis=0)
    F = np.where(F >= 1, F + 1, F)
    path = write_obj(tmp_path / "unref.obj", V, F)
    with pytest.raises(MeshError, match="unreferenced") as err:
        load_mesh(path, strict=True)
    check_message(err, os.fspath(path), "1 unreferenced vertices", "vertices 1", "largest_component=True")
    mesh = load_mesh(path, strict=True, largest_component=True)
    np.testing.assert_array_equal(mesh.vertex_index, [0, 2, 3, 4])
    assert mesh.n_input_vertices == 5
    np.testing.assert_array_equal(mesh.vertices, V[mesh.vertex_index])
    np.testing.assert_array_equal(mesh.vertex_index[mesh.faces], F)


def test_quad_files_are_triangulated_by_trimesh(tmp_path):
    # A cube of 6 quads: trimesh fan-triangulates each quad, the 8 vertices keep their order.
    V = np.array([[x, y, z] for x in (0.0, 1.0) for y in (0.0, 1.0) for z in (0.0, 1.0)])
    quads = np.array([[0, 1, 3, 2], [4, 6, 7, 5], [0, 4, 5, 1], [2, 3, 7, 6], [0, 2, 6, 4], [1, 5, 7, 3]])
    for writer, ext in [(write_obj, "obj"), (write_off, "off")]:
        mesh = load_mesh(writer(tmp_path / f"cube.{ext}", V, quads))
        assert mesh.n_faces == 12
        np.testing.assert_array_equal(mesh.vertices, V)
        assert np.isclose(mesh.area, 6.0)


def test_array_trimesh_and_mesh_sources():
    V, F = tetra()
    mesh = load_mesh((V, F))
    assert mesh.name == "<array>"
    assert load_mesh([V.tolist(), F.tolist()]).n_faces == 4
    assert load_mesh(trimesh.Trimesh(V, F, process=False)).name == "<trimesh>"
    assert load_mesh(mesh) is mesh
    renamed = load_mesh(mesh, name="src")
    assert renamed.name == "src" and renamed.vertices is mesh.vertices
    assert load_mesh((V, F), name="mine.off").name == "mine.off"


def test_scene_of_meshes_is_concatenated(tmp_path):
    # trimesh reads a GLB as a Scene; its meshes are stacked in scene order (here two components).
    scene = trimesh.Scene([trimesh.Trimesh(*tetra(), process=False), trimesh.Trimesh(*strip(), process=False)])
    path = tmp_path / "scene.glb"
    scene.export(path)
    with pytest.raises(ComponentError):
        load_mesh(path, strict=True)
    mesh = load_mesh(path, strict=True, largest_component=True)
    big = strip() if load_mesh(strip()).area > load_mesh(tetra()).area else tetra()
    np.testing.assert_allclose(mesh.vertices, big[0])


def test_arrays_are_read_only_float64_int64():
    mesh = load_mesh(tetra())
    assert mesh.vertices.dtype == np.float64 and mesh.vertices.flags.c_contiguous
    assert mesh.faces.dtype == np.int64 and mesh.vertex_index.dtype == np.int64
    for a in (mesh.vertices, mesh.faces, mesh.vertex_index, mesh.edges, mesh.edge_lengths, mesh.face_areas):
        with pytest.raises(ValueError):
            a[0] = 0
    V, F = tetra()
    load_mesh((V, F))
    assert V.flags.writeable and F.flags.writeable  # the caller's arrays are copied, not frozen


def test_float_faces_with_whole_values_are_accepted():
    V, F = tetra()
    np.testing.assert_array_equal(load_mesh((V, F.astype(float))).faces, F)


# ---------------------------------------------------------------------------------------------------------------------
# Every validation check fires, with the name and a fix in the message


def test_file_missing(tmp_path):
    path = tmp_path / "nope.off"
    with pytest.raises(MeshFileError) as err:
        load_mesh(path)
    check_message(err, os.fspath(path), "no such file", "check the path")


def test_file_is_directory(tmp_path):
    with pytest.raises(MeshFileError) as err:
        load_mesh(tmp_path)
    check_message(err, os.fspath(tmp_path), "directory", "OFF")


def test_file_special(tmp_path, char_device):
    os.mkfifo(tmp_path / "pipe.off")  # reading it would block forever
    (tmp_path / "dev.off").symlink_to(char_device)
    for path in (tmp_path / "pipe.off", tmp_path / "dev.off"):
        with pytest.raises(MeshFileError) as err:
            load_mesh(path)
        check_message(err, os.fspath(path), "not a regular file")


def test_file_empty(tmp_path):
    path = tmp_path / "empty.obj"
    path.touch()
    with pytest.raises(MeshFileError) as err:
        load_mesh(path)
    check_message(err, os.fspath(path), "0 bytes", "re-export")


def test_file_holds_no_geometry(tmp_path):
    path = tmp_path / "comment.obj"
    path.write_text("# nothing but a comment\n")
    with pytest.raises(MeshFileError) as err:
        load_mesh(path)
    check_message(err, os.fspath(path), "no geometry")


@pytest.mark.parametrize("fname", ["mesh.xyzw", "mesh"])
def test_file_unknown_format(tmp_path, fname):
    path = tmp_path / fname
    path.write_text("OFF\n3 1 0\n0 0 0\n1 0 0\n0 1 0\n3 0 1 2\n")
    with pytest.raises(MeshFileError) as err:
        load_mesh(path)
    check_message(err, os.fspath(path), "convert it to OFF")


@pytest.mark.parametrize(
    ("fname", "content"),
    [
        (
            "truncated.ply",
            "ply\nformat binary_little_endian 1.0\nelement vertex 100\nproperty float x\nend_header\n\x01",
        ),
        ("out_of_range.obj", "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 9\n"),
    ],
)
def test_file_corrupt(tmp_path, fname, content):
    path = tmp_path / fname
    path.write_text(content)
    with pytest.raises(MeshFileError) as err:
        load_mesh(path)
    check_message(err, os.fspath(path), "trimesh could not read it", "valid OFF, PLY, OBJ or STL")


# ---------------------------------------------------------------------------------------------------------------------
# OFF, read by isojax itself: counts must match, polygons are fan-triangulated, every problem names its line

TRI = "0 0 0\n1 0 0\n0 1 0\n"


@pytest.mark.parametrize(
    ("content", "fragments"),
    [
        ("this is not\nan OFF file\n", ["line 1: it starts with 'this', not the OFF keyword"]),
        ("OFF\n3 2 0\n" + TRI + "3 0 1 2\n", ["announces 3 vertices and 2 faces", "3 vertex and 1 face lines",
                                             "truncated"]),
        ("OFF\n5 1 0\n" + TRI + "3 0 1 2\n", ["announces 5 vertices", "truncated"]),
        ("OFF\n3 1 0\n" + TRI + "3 0 1 2\n3 0 2 1\n", ["line 7: 1 more line(s) after the 3 vertices and 1 faces"]),
        ("OFF\n3 1 0\n" + TRI + "2 0 1\n", ["line 6: a face with 2 corner(s)"]),
        ("OFF\n3 1 0\n" + TRI + "4 0 1 2\n", ["line 6: the face announces 4 corners but lists 3"]),
        ("OFF\n3 1 0\n0 0 0\n1 x 0\n0 1 0\n3 0 1 2\n", ["line 4: 'x' is not a number"]),
        ("OFF\n3 1 0\n0 0 0\n1 0\n0 1 0\n3 0 1 2\n", ["line 4: a vertex line holds 2 value(s)"]),
        ("OFF\n3 1 0\n" + TRI + "3 0 1 2.5\n", ["line 6: face corners must be whole-number vertex indices"]),
        ("OFF\n4 1 0\n" + TRI + "0 0 1\n4 0 1 2 \u00b2\n", ["line 7: face corners must be whole-number"]),
        ("nOFF\n3\n3 1 0\n" + TRI + "3 0 1 2\n", ["'nOFF' variant"]),
        ("OFF\n3 1 0\n" + TRI + "x 0 1 2\n", ["line 6: a face line must start with its number of corners"]),
        ("OFF\n3 1 0\n" + TRI + "3 0 1 99999999999999999999999\n", ["far too large"]),
        ("OFF\nthree 1 0\n" + TRI + "3 0 1 2\n", ["line 2: the counts line"]),
        ("OFF\n3 -1 0\n" + TRI, ["the counts line"]),
        ("OFF\n", ["not followed by the counts line"]),
        ("# only a comment\n\n", ["no header"]),
        ("OFF BINARY\n3 1 0\n", ["binary OFF"]),
        ("4OFF\n3 1 0\n", ["'4OFF' variant"]),
        ("OFF\n0 0 0\n", ["announces no vertices"]),
    ],
    ids=["no-keyword", "fewer-faces", "fewer-vertices", "extra-lines", "2-gon", "short-face", "bad-coordinate",
         "short-vertex", "fractional-corner", "unicode-digit-corner", "n-d", "bad-corner-count", "huge-index",
         "bad-counts", "negative-count",
         "no-counts", "only-comments", "binary", "4d", "no-vertices"],
)
def test_off_problems_are_named(tmp_path, content, fragments):
    path = tmp_path / "bad.off"
    path.write_text(content)
    with pytest.raises(MeshFileError) as err:
        load_mesh(path)
    check_message(err, os.fspath(path), "not a valid OFF file", "re-export it", *fragments)


@pytest.mark.parametrize("k", [4, 5, 6, 8])
def test_off_polygons_are_fan_triangulated(tmp_path, k):
    # A convex k-gon lifted into a cone (so the surface is one piece): k - 2 triangles fanned from the first corner.
    angles = 2 * np.pi * np.arange(k) / k
    V = np.c_[np.cos(angles), np.sin(angles), np.zeros(k)]
    V = np.concatenate([V, [[0.0, 0.0, 1.0]]])
    sides = [[i, (i + 1) % k, k] for i in range(k)]
    path = tmp_path / "cone.off"
    path.write_text("OFF\n" + f"{k + 1} {k + 1} 0\n" + "".join(f"{x:.17g} {y:.17g} {z:.17g}\n" for x, y, z in V)
                    + f"{k} " + " ".join(str(i) for i in range(k - 1, -1, -1)) + " 255 0 0\n"  # base, with a colour
                    + "".join(f"3 {a} {b} {c}\n" for a, b, c in sides))
    mesh = load_mesh(path)
    assert mesh.n_faces == (k - 2) + k
    np.testing.assert_array_equal(mesh.vertices, V)
    base = mesh.faces[: k - 2]
    np.testing.assert_array_equal(base[:, 0], k - 1)  # all from the first corner listed
    np.testing.assert_allclose(mesh.face_areas[: k - 2].sum(), 0.5 * k * np.sin(2 * np.pi / k))  # the polygon's area
    assert len(mesh.boundary_edges) == 0


@pytest.mark.parametrize(
    "content",
    [
        "OFF 3 1 0\n" + TRI + "3 0 1 2\n",  # counts on the keyword line
        "3 1 0\n" + TRI + "3 0 1 2\n",  # no keyword (it is optional)
        "# made by hand\nOFF # keyword\n\n3 1 0 # counts\n0 0 0\n1 0 0 # v1\n\n0 1 0\n3 0 1 2 # face\n",
        "COFF\n3 1\n0 0 0 255 0 0 255\n1 0 0 0 255 0 255\n0 1 0 0 0 255 255\n3 0 1 2 1 1 1\n",
        "off\r\n3 1 0\r\n0 0 0\r\n1 0 0\r\n0 1 0\r\n3 0 1 2\r\n",
    ],
    ids=["counts-on-keyword-line", "no-keyword", "comments-blank-lines", "coff-colours", "crlf-lowercase"],
)
def test_off_variants_are_read(tmp_path, content):
    path = tmp_path / "ok.off"
    path.write_text(content)
    mesh = load_mesh(path)
    np.testing.assert_array_equal(mesh.vertices, [[0, 0, 0], [1, 0, 0], [0, 1, 0]])
    np.testing.assert_array_equal(mesh.faces, [[0, 1, 2]])


def test_off_tables_and_ragged_lines_read_alike(tmp_path):
    # A file that is one table of numbers is read by NumPy's parser, anything else line by line: the same mesh.
    table = "OFF\n4 2 0\n0 0 0\n1 0 0\n0 1 0\n1 1 0\n3 0 1 2\n3 1 3 2\n"
    ragged = "OFF\n4 2 0\n0 0 0\n1 0 0 9 9 9\n0 1 0\n1 1 0\n3 0 1 2\n3 1 3 2 255 0 0\n"
    meshes = []
    for name, content in (("table", table), ("ragged", ragged)):
        (tmp_path / f"{name}.off").write_text(content)
        meshes.append(load_mesh(tmp_path / f"{name}.off"))
    np.testing.assert_array_equal(meshes[0].vertices, meshes[1].vertices)
    np.testing.assert_array_equal(meshes[0].faces, meshes[1].faces)
    np.testing.assert_array_equal(meshes[0].faces, [[0, 1, 2], [1, 3, 2]])


def test_off_face_out_of_range_is_check_4(tmp_path):
    path = tmp_path / "out_of_range.off"
    path.write_text("OFF\n3 1 0\n" + TRI + "3 0 1 9\n")
    with pytest.raises(MeshError) as err:
        load_mesh(path)
    check_message(err, os.fspath(path), "face indices out of range (min 0, max 9, but there are 3 vertices)")


def test_off_reader_matches_trimesh_on_the_real_meshes(data_dir):
    from isojax.geometry.mesh import _read_off

    files = sorted(data_dir.glob("**/*.off"))
    assert files
    for path in files[:: max(1, len(files) // 6)]:  # a few from each data set
        V, F = _read_off(path, str(path))
        ref = trimesh.load(path, process=False, maintain_order=True)
        np.testing.assert_array_equal(V, ref.vertices)
        np.testing.assert_array_equal(F, ref.faces)


# ---------------------------------------------------------------------------------------------------------------------
# Coordinates too large or too small for double precision


@pytest.mark.parametrize(("scale", "fragment"), [(1e60, "coordinates as large as 1e+60"),
                                                 (1e150, "coordinates as large as 1e+150"),
                                                 (1e300, "coordinates as large as 1e+300"),
                                                 (1e-60, "only 1e-60 across"), (1e-200, "only 1e-200 across")])
def test_extreme_coordinates_are_named(tmp_path, scale, fragment):
    V, F = tetra()
    path = write_off(tmp_path / "scaled.off", V * scale, F)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no overflow warnings on the way
        with pytest.raises(MeshError) as err:
            load_mesh(path)
    check_message(err, os.fspath(path), fragment, "rescale the mesh")
    assert "degenerate" not in str(err.value)


def test_moderate_scales_are_fine():
    V, F = tetra()
    for scale in (1e-20, 1e-3, 1e3, 1e20):
        assert np.isclose(load_mesh((V * scale, F)).area, (1.5 + np.sqrt(3) / 2) * scale**2)


# ---------------------------------------------------------------------------------------------------------------------
# Any bytes: a mesh or an IsojaxError, never another exception

_OFF_TOKENS = ["OFF", "COFF", "nOFF", "3", "4", "5", "0", "1", "2", "-1", "1.5", "nan", "inf", "1e400", "1e200", "x",
               "#", "", "99999999999999999999999", "BINARY", "255", "\u00b2", "\u0661", "1_0", "+2"]


def _off_like():
    line = st.lists(st.sampled_from(_OFF_TOKENS), max_size=6).map(" ".join)
    return st.lists(line, max_size=14).map(lambda lines: "\n".join(lines).encode())


def _tetra_off_mutated():
    base = ("OFF\n4 4 0\n0 0 0\n1 0 0\n0 1 0\n0 0 1\n3 0 2 1\n3 0 1 3\n3 0 3 2\n3 1 2 3\n").split(" ")
    return st.lists(st.tuples(st.integers(0, len(base) - 1), st.sampled_from(_OFF_TOKENS)), max_size=3).map(
        lambda edits: " ".join(tok if all(i != j for j, _ in edits) else dict(edits)[i]
                               for i, tok in enumerate(base)).encode())


@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(data=st.one_of(st.binary(max_size=400), _off_like(), _tetra_off_mutated()),
       ext=st.sampled_from(["off", "obj", "ply", "stl"]))
def test_fuzz_mesh_loader(data, ext):
    with tempfile.TemporaryDirectory() as d:
        path = os.path.join(d, f"fuzz.{ext}")
        open(path, "wb").write(data)
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", UserWarning)  # allow_nonmanifold's warning
                mesh = load_mesh(path, largest_component=True, allow_nonmanifold=True)
        except IsojaxError as e:
            assert "\n" not in str(e)
            return
        assert mesh.n_faces > 0 and np.isfinite(mesh.vertices).all()


@pytest.mark.parametrize(
    ("fname", "content"),
    [("points.obj", "v 0 0 0\nv 1 0 0\nv 0 1 0\n"), ("points.off", "OFF\n3 0 0\n0 0 0\n1 0 0\n0 1 0\n")],
)
def test_point_cloud_file_of_too_few_points(tmp_path, fname, content):
    path = tmp_path / fname
    path.write_text(content)
    with pytest.raises(MeshError) as err:
        load_mesh(path)
    check_message(err, os.fspath(path), "a point cloud of 3 distinct points", "at least 8")


@pytest.mark.parametrize(
    ("V", "F", "fragments"),
    [
        (tetra()[0], np.zeros((0, 3), dtype=int), ["point cloud of 4 distinct points", "at least 8"]),
        (tetra()[0], None, ["point cloud"]),
        (tetra()[0], np.array([[0, 1, 2, 3]]), ["shape (1, 4)", "triangulate_quads"]),
        (tetra()[0], np.array([0, 1, 2]), ["shape (3,)", "[m, 3]"]),
        (np.zeros((0, 3)), tetra()[1], ["no vertices", "[n, 3]"]),
        (tetra()[0][:, :2], tetra()[1], ["shape (4, 2)", "[n, 3]"]),
        ([[0, 0, 0], [1, 0]], tetra()[1], ["not an [n, 3] array", "[n, 3]"]),
        (np.array([["a", "b", "c"]] * 4), tetra()[1], ["dtype <U1", "float array"]),
        (tetra()[0], tetra()[1].astype(complex), ["dtype complex128", "integer array"]),
    ],
    ids=["no-faces", "faces-none", "quads", "faces-1d", "no-vertices", "V-2d", "V-ragged", "V-str", "F-complex"],
)
def test_not_a_triangle_mesh(V, F, fragments):
    with pytest.raises(MeshError) as err:
        load_mesh((V, F))
    check_message(err, "<array>", *fragments)


def test_nan_coordinates(tmp_path):
    V, F = tetra()
    V[2, 1] = np.nan
    V[3, 0] = np.inf
    with pytest.raises(MeshError) as err:
        load_mesh((V, F), name="src.off")
    check_message(err, "src.off", "2 of 4 vertices", "NaN or infinite", "vertices 2, 3", "fix or remove")
    path = write_off(tmp_path / "nan.off", V, F)
    with pytest.raises(MeshError) as err:
        load_mesh(path)
    check_message(err, os.fspath(path), "NaN or infinite")


@pytest.mark.parametrize(
    ("F", "fragments"),
    [
        (np.array([[0, 2, 1], [0, 1, 7]]), ["max 7", "4 vertices", "[0, 4)"]),
        (np.array([[0, 2, 1], [0, 1, -1]]), ["min -1", "4 vertices"]),
        (np.array([[1, 3, 2], [1, 2, 4], [1, 4, 3], [2, 3, 4]]), ["max 4", "1-based: subtract 1"]),
        (np.array([[0, 2, 1], [0, 1, 2.5]]), ["non-integer", "faces 1", "integer array"]),
        (np.array([[0, 2, 1], [0, 1, np.nan]]), ["non-integer", "faces 1"]),
    ],
    ids=["too-big", "negative", "one-based", "fractional", "nan"],
)
def test_face_indices(F, fragments):
    with pytest.raises(MeshError) as err:
        load_mesh((tetra()[0], F))
    check_message(err, "<array>", *fragments)


def test_degenerate_faces(tmp_path):
    V, F = tetra()
    F_rep = np.concatenate([F, [[0, 1, 1]]])
    with pytest.raises(MeshError) as err:
        load_mesh((V, F_rep), strict=True)
    check_message(err, "<array>", "1 degenerate faces", "faces 4", "nondegenerate_faces")
    # Zero area: a face over three collinear vertices (4 lies on the edge 0-1).
    V_col = np.concatenate([V, [[0.5, 0.0, 0.0]]])
    F_col = np.concatenate([F, [[0, 1, 4], [1, 0, 4]]])
    path = write_obj(tmp_path / "collinear.obj", V_col, F_col)
    with pytest.raises(MeshError) as err:
        load_mesh(path, strict=True)
    check_message(err, os.fspath(path), "2 degenerate faces", "faces 4, 5")


def test_duplicate_vertices(tmp_path):
    V, F = tetra()
    V = np.concatenate([V, V[:1]])  # vertex 4 sits on vertex 0
    F = F.copy()
    F[3] = [1, 2, 3]
    F[1] = [4, 1, 3]  # one face uses the copy, so nothing is unreferenced
    with pytest.raises(MeshError) as err:
        load_mesh((V, F), strict=True)
    msg = check_message(err, "<array>", "1 duplicate vertices", "(0, 4)", "merge_vertices", "changes vertex indices")
    assert "STL" not in msg
    path = write_off(tmp_path / "dup.off", V, F)
    with pytest.raises(MeshError) as err:
        load_mesh(path, strict=True, largest_component=True)  # duplicates are checked before components are chosen
    check_message(err, os.fspath(path), "duplicate vertices")


def test_interior_coincident_vertices_are_kept():
    # Two interior vertices at one position (a closed surface touching itself, as in some FAUST remeshings) are not a
    # seam: every edge still has two faces, so the mesh is accepted with both vertices kept.
    m = ico(2)
    V = m.vertices.copy()
    far = int(np.argmin(V @ V[0]))  # the vertex opposite vertex 0, not adjacent to it
    V[far] = V[0]
    mesh = load_mesh((V, m.faces))
    assert mesh.n_vertices == len(V)
    assert len(mesh.boundary_edges) == 0


def test_negative_zero_counts_as_duplicate():
    V, F = tetra()
    V = np.concatenate([V, [[-0.0, 0.0, 0.0]]])
    F = np.concatenate([F, [[4, 1, 2]]])
    with pytest.raises(MeshError, match="duplicate"):
        load_mesh((V, F), strict=True)


def test_unreferenced_vertices():
    V, F = tetra()
    V = np.concatenate([V, [[3.0, 3.0, 3.0], [4.0, 4.0, 4.0]]])
    with pytest.raises(MeshError) as err:
        load_mesh((V, F), name="tgt.ply", strict=True)
    check_message(err, "tgt.ply", "2 unreferenced vertices", "vertices 4, 5", "--largest-component")
    mesh = load_mesh((V, F), strict=True, largest_component=True)
    np.testing.assert_array_equal(mesh.vertex_index, np.arange(4))
    assert mesh.n_vertices == 4 and mesh.n_input_vertices == 6


def test_components_error(tmp_path):
    a = trimesh.creation.box()
    b = trimesh.creation.box()
    b.apply_translation([3.0, 0.0, 0.0])
    both = trimesh.util.concatenate([a, b])
    with pytest.raises(ComponentError) as err:
        load_mesh(both, strict=True)
    check_message(err, "<trimesh>", "2 connected components", "one connected surface", "largest_component=True")
    path = write_off(tmp_path / "target.off", both.vertices, both.faces)
    with pytest.raises(ComponentError) as err:
        load_mesh(path, strict=True)
    check_message(err, os.fspath(path), "2 connected components", "--largest-component")


def test_largest_component_keeps_the_right_vertices():
    box = trimesh.creation.box()
    sphere = ico(1)
    sphere.apply_translation([5.0, 0.0, 0.0])
    V, F = stack((box.vertices, box.faces), (sphere.vertices, sphere.faces))
    mesh = load_mesh((V, F), largest_component=True)
    np.testing.assert_array_equal(mesh.vertex_index, np.arange(8, 8 + 42))
    np.testing.assert_array_equal(mesh.vertices, sphere.vertices)
    np.testing.assert_array_equal(mesh.faces, sphere.faces)
    assert mesh.n_input_vertices == 50


def test_largest_component_with_interleaved_vertices():
    sphere = ico(1)
    box = trimesh.creation.box()
    box.apply_translation([5.0, 0.0, 0.0])
    V, F = permuted(*stack((sphere.vertices, sphere.faces), (box.vertices, box.faces)), seed=3)
    mesh = load_mesh((V, F), largest_component=True)
    kept_faces = np.isin(F, mesh.vertex_index).all(axis=1)
    assert kept_faces.sum() == 80
    assert np.all(np.diff(mesh.vertex_index) > 0)
    np.testing.assert_array_equal(mesh.vertices, V[mesh.vertex_index])
    np.testing.assert_array_equal(mesh.vertex_index[mesh.faces], F[kept_faces])  # faces keep their order too
    np.testing.assert_allclose(mesh.vertices.max(axis=0), sphere.vertices.max(axis=0))


def test_largest_component_ties():
    # The larger area wins (here the tetrahedron), whichever comes first.
    assert load_mesh(tetra()).area > load_mesh(strip()).area
    for parts in [(tetra(), strip()), (strip(), tetra())]:
        V, F = stack(*parts)
        mesh = load_mesh((V, F), largest_component=True)
        assert mesh.n_vertices == 4
        np.testing.assert_array_equal(mesh.vertices, tetra()[0])
    # Equal areas, faces and vertices: the component with the lowest vertex index wins.
    V2 = tetra()[0] + [5.0, 0.0, 0.0]
    V, F = stack((V2, tetra()[1]), tetra())
    mesh = load_mesh((V, F), largest_component=True)
    np.testing.assert_array_equal(mesh.vertex_index, np.arange(4))
    np.testing.assert_array_equal(mesh.vertices, V2)


def test_nonmanifold_edges():
    V, F = fin()
    with pytest.raises(NonManifoldError) as err:
        load_mesh((V, F), name="fin.obj", strict=True)
    check_message(err, "fin.obj", "1 non-manifold edges", "(0, 1)", "allow_nonmanifold=True")
    with pytest.warns(UserWarning, match=r"fin\.obj: 1 non-manifold edges .*\(0, 1\).*allow_nonmanifold=True"):
        mesh = load_mesh((V, F), name="fin.obj", strict=True, allow_nonmanifold=True)
    assert mesh.n_faces == 3
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        load_mesh(tetra())  # no warning for a manifold mesh


def test_nonmanifold_edges_are_named_in_input_indices():
    # A lone triangle (vertices 0-2) before the fin (3-7): the triangle is dropped, the edge is still named (3, 4).
    triangle = (np.array([[5.0, 0, 0], [6, 0, 0], [5, 1, 0]]), np.array([[0, 1, 2]]))
    V, F = stack(triangle, fin())
    with pytest.raises(NonManifoldError) as err:
        load_mesh((V, F), strict=True, largest_component=True)
    check_message(err, "<array>", "1 non-manifold edges", "(3, 4)")


def test_open_surface_is_allowed():
    m = ico(1)
    mesh = load_mesh((m.vertices, m.faces[1:]))
    assert len(mesh.boundary_edges) == 3
    np.testing.assert_array_equal(np.sort(mesh.boundary_edges.ravel()), np.sort(np.repeat(m.faces[0], 2)))


def test_file_index_must_be_integers():
    mesh = load_mesh(tetra())
    with pytest.raises(MeshError) as err:
        mesh.from_file_index(np.array([1.7, 2.0]), what="base vertex")
    check_message(err, "<array>", "base vertex indices have dtype float64 (e.g. 1.7), not integers")
    with pytest.raises(MeshError, match="index -1 is not a vertex"):
        mesh.from_file_index([0, -1])


def test_bad_source_type():
    with pytest.raises(MeshError) as err:
        load_mesh(42)
    check_message(err, "<input>", "int", "file path")


# ---------------------------------------------------------------------------------------------------------------------
# Derived quantities


def test_tetra_properties():
    mesh = load_mesh(tetra())
    np.testing.assert_array_equal(mesh.edges, [[0, 1], [0, 2], [0, 3], [1, 2], [1, 3], [2, 3]])
    r2 = np.sqrt(2.0)
    np.testing.assert_allclose(mesh.edge_lengths, [1, 1, 1, r2, r2, r2])
    np.testing.assert_allclose(mesh.face_areas, [0.5, 0.5, 0.5, np.sqrt(3) / 2])
    assert np.isclose(mesh.area, 1.5 + np.sqrt(3) / 2)
    np.testing.assert_allclose(mesh.vertex_areas.sum(), mesh.area)
    np.testing.assert_allclose(mesh.vertex_areas[0], 0.5)
    # Vertex 0 has three right angles; each other vertex 45 + 45 + 60 degrees.
    np.testing.assert_allclose(mesh.angle_defects, [np.pi / 2] + [2 * np.pi - (np.pi / 4 + np.pi / 4 + np.pi / 3)] * 3)
    assert mesh.boundary_edges.shape == (0, 2)
    assert mesh.n_vertices == 4 and mesh.n_faces == 4


def test_angle_defects_match_trimesh_and_gauss_bonnet():
    m = ico(2)
    mesh = load_mesh(m)
    np.testing.assert_allclose(mesh.angle_defects, m.vertex_defects, atol=1e-12)
    np.testing.assert_allclose(mesh.angle_defects.sum(), 4 * np.pi)  # chi = 2
    np.testing.assert_allclose(mesh.face_areas, m.area_faces)
    np.testing.assert_array_equal(mesh.edges, m.edges_unique[np.lexsort(m.edges_unique.T[::-1])])
    np.testing.assert_allclose(mesh.area, m.area)
    # Boundary vertices of an open mesh get 2*pi - sum too, as in trimesh.
    m_open = trimesh.Trimesh(m.vertices, m.faces[1:], process=False)
    np.testing.assert_allclose(load_mesh(m_open).angle_defects, m_open.vertex_defects, atol=1e-12)


def test_to_trimesh_round_trip():
    V, F = permuted(ico(1).vertices, ico(1).faces)
    t = load_mesh((V, F)).to_trimesh()
    np.testing.assert_array_equal(t.vertices, V)
    np.testing.assert_array_equal(t.faces, F)


def test_edge_graph_on_tetrahedron():
    mesh = load_mesh(tetra())
    G = edge_graph(mesh)
    V = tetra()[0]
    expected = np.zeros((4, 4))
    for i, j in [(0, 1), (0, 2), (0, 3), (1, 2), (1, 3), (2, 3)]:
        expected[i, j] = expected[j, i] = np.linalg.norm(V[i] - V[j])
    assert G.format == "csr" and G.dtype == np.float64 and G.shape == (4, 4)
    assert G.nnz == 12
    np.testing.assert_allclose(G.toarray(), expected)


def test_edge_graph_matches_mesh_edges_on_sphere():
    mesh = load_mesh(ico(2))
    G = edge_graph(mesh)
    assert (G != G.T).nnz == 0
    assert G.nnz == 2 * len(mesh.edges)
    np.testing.assert_allclose(np.asarray(G[mesh.edges[:, 0], mesh.edges[:, 1]]).ravel(), mesh.edge_lengths)


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), n_small=st.integers(1, 3))
def test_largest_component_vertex_index_maps_back(seed, n_small):
    """A shuffled mix of one sphere and a few tetrahedra: the sphere is found, and vertex_index maps it back."""
    sphere = ico(1)
    parts = [(sphere.vertices, sphere.faces)] + [
        (tetra()[0] + [3.0 * (k + 1), 0, 0], tetra()[1]) for k in range(n_small)
    ]
    V, F = permuted(*stack(*parts), seed=seed)
    mesh = load_mesh((V, F), largest_component=True)
    assert mesh.n_vertices == 42 and mesh.n_input_vertices == 42 + 4 * n_small
    np.testing.assert_array_equal(mesh.vertices, V[mesh.vertex_index])
    assert set(map(tuple, np.sort(mesh.vertex_index[mesh.faces], axis=1))) == set(
        map(tuple, np.sort(F[np.isin(F, mesh.vertex_index).all(axis=1)], axis=1))
    )


# ---------------------------------------------------------------------------------------------------------------------
# A real mesh


def test_real_mesh_jump(data_dir):
    path = data_dir / "jump" / "1.obj"
    mesh = load_mesh(path)
    assert mesh.n_vertices == 15830 and mesh.n_faces == 31660
    assert isinstance(mesh, Mesh)
    assert np.isclose(mesh.angle_defects.sum(), 0.0, atol=1e-8)  # genus 1: chi = 0
    assert len(mesh.boundary_edges) == 0
