"""The loader's repairs (`isojax.geometry.repair`): each defect, on a small mesh made in code, is repaired as its
docstring says, warned about in exactly one line, recorded, refused with ``strict=True``, and matched in the file's
own vertex order. Each test fails without the repair it names (the repaired mesh is checked against an independent
count: trimesh's, or a plain loop)."""

from __future__ import annotations

import json
import warnings

import numpy as np
import pytest
import trimesh

import isojax
from isojax.errors import ComponentError, IsojaxWarning, MeshError, NonManifoldError
from isojax.eval.defects import DEFECTS, inject
from isojax.geometry.mesh import load_mesh


def ico(subdivisions: int = 2):
    m = trimesh.creation.icosphere(subdivisions=subdivisions)
    return np.asarray(m.vertices, np.float64), np.asarray(m.faces, np.int64)


def loaded(V, F, name="m.off", **kw):
    """``(mesh, warning lines)``, every warning recorded."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        mesh = load_mesh((V, F), name=name, **kw)
    return mesh, [str(w.message) for w in caught if issubclass(w.category, IsojaxWarning)]


def edge_face_counts(F) -> dict:
    """{sorted edge: number of faces}, by a plain loop (the reference for the vectorised counts)."""
    out: dict = {}
    for f in np.asarray(F).tolist():
        for i in range(3):
            e = tuple(sorted((f[i], f[(i + 1) % 3])))
            out[e] = out.get(e, 0) + 1
    return out


def assert_clean_surface(mesh):
    """Manifold, consistently wound, no degenerate face (trimesh's independent checks)."""
    t = trimesh.Trimesh(mesh.vertices, mesh.faces, process=False)
    assert max(edge_face_counts(mesh.faces).values()) <= 2
    assert t.is_winding_consistent
    assert (t.area_faces > 0).all()


def test_a_clean_closed_mesh_has_no_repairs():
    mesh, lines = loaded(*ico())
    assert mesh.repairs == () and lines == []


@pytest.mark.parametrize("defect", [d for d in DEFECTS if d not in ("decimated", "remeshed")])
def test_each_defect_is_repaired_with_exactly_its_warnings(defect):
    V, F = ico(3)
    d = inject(V, F, defect, seed=2)
    mesh, lines = loaded(d.V, d.F, name=f"{defect}.off")
    assert [r.kind for r in mesh.repairs] == list(d.kinds)
    assert lines == [r.message(f"{defect}.off") for r in mesh.repairs]
    for line, r in zip(lines, mesh.repairs, strict=True):
        assert line.startswith(f"{defect}.off: ") and "; " in line and "\n" not in line and r.count >= 1
    assert_clean_surface(mesh)
    # Every clean vertex (a hole's: every one its faces still use) is still matched, as itself: the file's own
    # order is kept.
    kept = np.unique(d.F) if defect == "hole" else d.truth
    assert (mesh.file_vertex[kept] >= 0).all()
    np.testing.assert_array_equal(mesh.vertices[mesh.file_vertex[kept]], d.V[kept])
    if defect not in ("hole", "noise"):
        assert np.isclose(mesh.area, load_mesh((V, F)).area, rtol=1e-9)


@pytest.mark.parametrize("defect", [d for d in DEFECTS if d not in ("decimated", "remeshed", "noise")])
def test_strict_refuses_each_defect_in_one_line(defect):
    V, F = ico(3)
    d = inject(V, F, defect, seed=2)
    if defect == "hole":  # a hole is no refusal; its unreferenced vertices are
        d = d._replace(kinds=("unreferenced_vertices",))
    with pytest.raises(MeshError) as err:
        load_mesh((d.V, d.F), name="x.off", strict=True)
    msg = str(err.value)
    assert msg.startswith("x.off: ") and "\n" not in msg and "strict" in msg


def test_degenerate_repeated_corner_is_dropped():
    V, F = ico(1)
    mesh, lines = loaded(V, np.vstack([F, [[0, 0, 1]]]))
    assert mesh.n_faces == len(F) and len(lines) == 1 and "1 degenerate faces" in lines[0]


def test_zero_area_t_junction_is_closed_not_slit():
    V, F = ico(2)
    d = inject(V, F, "zero_area", seed=0)
    mesh, _ = loaded(d.V, d.F)
    # Dropping the flat face alone would leave a slit of three boundary edges; the split closes it.
    assert len(mesh.boundary_edges) == 0 and mesh.n_faces == len(d.F)
    assert_clean_surface(mesh)


def test_seam_is_welded_and_both_copies_get_the_same_image():
    V, F = ico(3)
    d = inject(V, F, "seam", seed=1)
    mesh, lines = loaded(d.V, d.F)
    n = len(V)
    copies = np.arange(n, len(d.V))
    twins = [int(np.flatnonzero((V == d.V[c]).all(1))[0]) for c in copies]
    np.testing.assert_array_equal(mesh.file_vertex[copies], mesh.file_vertex[twins])
    assert mesh.n_vertices == n and len(mesh.boundary_edges) == 0
    assert f"{len(copies)} duplicate vertices" in lines[0] and "welded" in lines[0]


def test_interior_coincident_vertices_are_not_welded():
    V, F = ico(2)
    far = int(np.argmin(V @ V[0]))
    V[far] = V[0]
    mesh, lines = loaded(V, F)
    assert lines == [] and mesh.n_vertices == len(V)


def test_nonmanifold_edge_drops_the_flap_not_the_surface():
    V, F = ico(2)
    d = inject(V, F, "flap", seed=3)
    mesh, _ = loaded(d.V, d.F)
    assert mesh.n_faces == len(F) and len(mesh.boundary_edges) == 0
    np.testing.assert_array_equal(np.sort(mesh.faces, axis=1), np.sort(F, axis=1))
    assert mesh.file_vertex[len(V)] == -1  # the flap's own vertex has no image


def test_doubled_face_is_dropped_once():
    V, F = ico(1)
    mesh, lines = loaded(V, np.vstack([F, F[:1]]))
    assert mesh.n_faces == len(F) and "non-manifold edges" in lines[0]
    assert_clean_surface(mesh)


def test_nonmanifold_vertex_is_split_and_the_blob_dropped():
    V, F = ico(2)
    d = inject(V, F, "pinch", seed=4)
    mesh, lines = loaded(d.V, d.F)
    assert mesh.n_vertices == len(V) and mesh.n_faces == len(F)
    assert "non-manifold vertices" in lines[0] and "connected components" in lines[1]
    np.testing.assert_array_equal(mesh.vertex_index, np.arange(len(V)))


def test_two_spheres_touching_at_a_vertex_are_two_components():
    V, F = ico(1)
    far = int(np.argmin(V @ V[0]))
    W = np.delete(V + (V[0] - V[far]), far, axis=0)  # a second sphere, its far vertex on vertex 0 (and shared)
    new = np.where(np.arange(len(V)) < far, np.arange(len(V)) + len(V), np.arange(len(V)) - 1 + len(V))
    new[far] = 0
    mesh, lines = loaded(np.vstack([V, W]), np.vstack([F, new[F]]))
    assert [r.kind for r in mesh.repairs] == ["nonmanifold_vertices", "components"]
    assert mesh.n_faces == len(F)


def test_components_are_ranked_by_area_not_faces():
    V, F = ico(1)  # 80 faces, area ~ 12
    small = trimesh.creation.icosphere(subdivisions=3)  # 1280 faces, scaled to a tiny area
    W, G = np.asarray(small.vertices) * 0.01 + 5.0, np.asarray(small.faces) + len(V)
    mesh, lines = loaded(np.vstack([V, W]), np.vstack([F, G]))
    assert mesh.n_faces == len(F) and "matched the largest by area" in lines[0]
    mesh, _ = loaded(np.vstack([V, W]), np.vstack([F, G]), strict=True, largest_component=True)
    assert mesh.n_faces == len(F)
    with pytest.raises(ComponentError):
        load_mesh((np.vstack([V, W]), np.vstack([F, G])), strict=True)


def test_winding_is_made_consistent_keeping_the_majority():
    V, F = ico(3)
    d = inject(V, F, "flipped_patch", seed=5)
    assert not trimesh.Trimesh(d.V, d.F, process=False).is_winding_consistent
    mesh, lines = loaded(d.V, d.F)
    np.testing.assert_array_equal(mesh.faces, F)  # the flipped minority is turned back, the rest untouched
    assert "re-wound" in lines[0]


def test_unreferenced_vertex_gets_no_image():
    V, F = ico(1)
    mesh, lines = loaded(np.vstack([V, [[9.0, 9.0, 9.0]]]), F)
    assert mesh.file_vertex[len(V)] == -1 and mesh.n_vertices == len(V)
    assert mesh.to_file_order(np.arange(mesh.n_vertices))[-1] == -1
    assert lines == [f"m.off: 1 unreferenced vertices (used by no face), e.g. vertices {len(V)}; left them out (they "
                     "get no image: -1)"]


def test_boundaries_are_reported_and_kept():
    V, F = ico(2)
    mesh, lines = loaded(V, F[1:])
    assert len(mesh.boundary_edges) == 3
    assert lines == ["m.off: 1 boundary loops (3 boundary edges: holes or open borders); matched as an open surface "
                     "(geodesics go around them)"]


def test_strict_allow_nonmanifold_keeps_the_old_warning():
    V, F = ico(1)
    a, b = F[0, 0], F[0, 1]
    G = np.vstack([F, [[a, b, len(V)]]])
    W = np.vstack([V, (V[a] + V[b]) / 2 * 1.3])
    with pytest.raises(NonManifoldError):
        load_mesh((W, G), strict=True, largest_component=True)
    with pytest.warns(UserWarning, match="allow_nonmanifold=True"):
        mesh = load_mesh((W, G), strict=True, allow_nonmanifold=True)
    assert mesh.n_faces == len(G)


# ---------------------------------------------------------------------------------------------------------------------
# Point clouds


def sphere_points(n=800, seed=0):
    rng = np.random.default_rng(seed)
    X = rng.normal(size=(n, 3))
    return X / np.linalg.norm(X, axis=1, keepdims=True)


@pytest.mark.parametrize("ext", ["ply", "off", "obj"])
def test_point_cloud_files_are_read(tmp_path, ext):
    X = sphere_points(300)
    path = tmp_path / f"cloud.{ext}"
    if ext == "off":
        path.write_text(f"OFF\n{len(X)} 0 0\n" + "".join(f"{x:.17g} {y:.17g} {z:.17g}\n" for x, y, z in X))
    else:
        trimesh.PointCloud(X).export(path)
    mesh = load_mesh(path)
    assert mesh.is_point_cloud and mesh.n_vertices == 300
    np.testing.assert_allclose(mesh.vertices, X, atol=1e-6)


def test_point_cloud_geometry_on_a_sphere():
    X = sphere_points(2000)
    mesh, lines = loaded(X, None)
    assert lines == [] and mesh.is_point_cloud and mesh.n_faces == 0
    assert abs(mesh.area / (4 * np.pi) - 1) < 0.05  # robust-laplacian's areas
    from isojax.geometry.orientation import mesh_normals

    N = mesh_normals(mesh)
    assert np.mean(np.einsum("ij,ij->i", N, X) > 0.9) > 0.99  # outwards, consistently
    K = mesh.angle_defects / mesh.vertex_areas
    assert abs(np.median(K) - 1.0) < 0.1  # Gaussian curvature 1
    G = isojax.MeshGeodesics(mesh)
    d = G.rows([0])[0]
    true = np.arccos(np.clip(X @ X[0], -1, 1))
    far = true > 0.5
    assert np.median(np.abs(d[far] / true[far] - 1)) < 0.1


def test_point_cloud_graph_leaves_out_edges_across_touching_sheets():
    # Two parallel grids 0.4 spacings apart with the same normals (sheets that interpenetrate, as FAUST's arms and
    # body do: the normals' test alone keeps the edges between them), joined by nothing else.
    from isojax.geometry.pointcloud import surface_edges

    g = np.stack(np.meshgrid(np.arange(6.0), np.arange(6.0), indexing="ij"), -1).reshape(-1, 2)
    V = np.vstack([np.c_[g, np.zeros(36)], np.c_[g + 0.1, np.full(36, 0.4)]])
    N = np.tile([0.0, 0.0, 1.0], (72, 1))
    grid = [(i, j) for i in range(36) for j in range(i + 1, 36) if np.abs(g[i] - g[j]).sum() == 1]
    within = np.array(grid + [(i + 36, j + 36) for i, j in grid])
    across = np.array([(i, i + 36) for i in range(36)])
    e = surface_edges(V, N, np.unique(np.sort(np.vstack([within, across]), axis=1), axis=0))
    kept = {tuple(x) for x in e.tolist()}
    assert {tuple(x) for x in within.tolist()} <= kept  # the surface's edges all stay
    assert len(kept) - len(within) == 1  # of the 36 across, one: what keeps the graph connected
    tilted = np.array([(i, i + 1) for i in range(0, 30, 6)])  # along the sheet, though N disagrees with it a bit
    N2 = N.copy()
    N2[tilted[:, 0]] = [0.0, 0.5, np.sqrt(0.75)]
    assert {tuple(x) for x in surface_edges(V, N2, within).tolist()} == {tuple(x) for x in within.tolist()}


def test_point_cloud_duplicates_are_merged_and_mapped():
    X = sphere_points(500)
    Y = np.vstack([X, X[:3]])
    mesh, lines = loaded(Y, None)
    assert mesh.n_vertices == 500 and "3 duplicate points" in lines[0]
    np.testing.assert_array_equal(mesh.file_vertex[500:], mesh.file_vertex[:3])


def test_point_cloud_far_group_is_left_out():
    X = np.vstack([sphere_points(600), sphere_points(60, seed=1) * 0.1 + 10.0])
    mesh, lines = loaded(X, None)
    assert mesh.n_vertices == 600 and (mesh.file_vertex[600:] == -1).all()
    assert "2 separate groups of points" in lines[0] and "matched the largest by area" in lines[0]


def test_too_few_points_are_refused():
    with pytest.raises(MeshError, match="a point cloud of 5 distinct points"):
        load_mesh(sphere_points(5))


# ---------------------------------------------------------------------------------------------------------------------
# Matched in the file's own order, the repairs in the report


@pytest.mark.parametrize("defect", ["flap", "seam", "pinch"])
def test_an_appended_defect_leaves_the_map_of_the_clean_mesh(demo48, demo48_tracked, defect):
    """A defect that only adds to the file (a flap, a seam's copies, a pinched blob) is repaired back to the clean
    mesh, so the dense map is the clean one, in the file's order; the copies of a seam share their twins' images."""
    src, tgt = demo48
    d = inject(tgt.vertices, tgt.faces, defect, seed=0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", IsojaxWarning)
        r = isojax.match(src, (d.V, d.F), ground_truth=None)
    # As a target: every source vertex maps where it mapped on the clean target.
    np.testing.assert_array_equal(r.dense_map, demo48_tracked.dense_map)
    assert [x["kind"] for x in r.repairs] == list(d.kinds) and {x["mesh"] for x in r.repairs} == {"target"}
    report = json.loads(json.dumps(r.to_dict(dense=True)))
    assert isojax.MatchResult.from_dict(report).to_dict(dense=True) == report
