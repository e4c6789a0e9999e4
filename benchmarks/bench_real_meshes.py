"""Real meshes as they come (issue 14): the defect battery, point clouds and different resolutions, each matched by
the default method under the honest protocol (target shuffled and rigidly moved, bases sampled independently,
r = 0.1, default settings), and scored densely against ground truth on the target's surface.

    python benchmarks/bench_real_meshes.py defects       # each defect of isojax.eval.defects injected in the target
    python benchmarks/bench_real_meshes.py points        # point cloud vs point cloud, mesh vs point cloud, mesh vs mesh
    python benchmarks/bench_real_meshes.py resolution    # 5K source vs 3K (decimated) and 20K (remeshed) targets
    python benchmarks/bench_real_meshes.py shortcuts     # a point cloud's graph geodesics against its mesh's
    python benchmarks/bench_real_meshes.py substitute    # which estimate a confused cloud run goes wrong by

Dense error: mean over 1000 sampled source vertices of the geodesic distance on the target MESH from the true image
to the image, in units of sqrt(target area) (a point cloud is scored on the mesh its points come from). Confused:
D_ground at the bases above 2r. Needs the shared data set and the test extras (fast-simplification, pymeshlab).
"""

from __future__ import annotations

import sys
import time
import warnings
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import DATA  # noqa: E402

import isojax  # noqa: E402
from isojax.errors import IsojaxWarning  # noqa: E402
from isojax.eval.defects import DEFECTS, inject  # noqa: E402
from isojax.eval.groundtruth import VertexMap, load_vts_pair  # noqa: E402
from isojax.eval.metrics import dense_errors  # noqa: E402
from isojax.eval.protocol import shuffle_and_move  # noqa: E402
from isojax.eval.scoring import score_result  # noqa: E402

FAUST = DATA / "faust_5k_bcicp" / "vtx_5k"
TOSCA = DATA / "tosca_isometric_5k_bcicp" / "vtx_5k"
FAUST_PAIRS = [("tr_reg_000", "tr_reg_001"), ("tr_reg_002", "tr_reg_013"), ("tr_reg_004", "tr_reg_005"),
               ("tr_reg_006", "tr_reg_017"), ("tr_reg_008", "tr_reg_009"), ("tr_reg_010", "tr_reg_015"),
               ("tr_reg_012", "tr_reg_003"), ("tr_reg_014", "tr_reg_019")]
TOSCA_PAIRS = [("cat0", "cat2"), ("dog0", "dog5"), ("centaur0", "centaur2"), ("wolf0", "wolf2"), ("cat1", "cat3"),
               ("dog1", "dog3"), ("david0", "david1"), ("centaur1", "centaur4")]


def arrays(path):
    import trimesh

    m = trimesh.load(path, process=False)
    return np.asarray(m.vertices, np.float64), np.asarray(m.faces, np.int64)


def truth(folder, a, b) -> VertexMap:
    return load_vts_pair(folder / "corres" / f"{a}.vts", folder / "corres" / f"{b}.vts")


def run(source, target, gt: VertexMap, seed: int, surface=None, opts=None):
    """Match ``source`` (a path or arrays) against ``target`` (arrays) under the honest protocol, with tracked
    options ``opts`` (default: the defaults); score on ``surface`` (the target's mesh arrays, default: the target
    itself). Returns (dense error, confused, seconds, the repair warnings of the target)."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", IsojaxWarning)
        st = shuffle_and_move(target, seed=seed)
    lines = [str(w.message) for w in caught if issubclass(w.category, IsojaxWarning)]
    mesh_t = shuffle_and_move(surface, seed=seed).mesh if surface is not None else st.mesh
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", IsojaxWarning)
        src = isojax.load_mesh(source)
        t = time.perf_counter()
        r = isojax.match(src, st.mesh, isojax.MatchConfig(seed=seed, tracked=opts or isojax.TrackedOptions()))
        seconds = time.perf_counter() - t
    g = st.carry(gt)
    geo_s, geo_t = isojax.MeshGeodesics(src), isojax.MeshGeodesics(mesh_t)
    err = float(dense_errors(r.dense_map, geo_s, geo_t, g, sample=1000).mean())
    confused = bool(score_result(r, geo_s, geo_t, g).ground_truth["confused"])
    return err, confused, seconds, lines


def defects() -> None:
    """Each defect in the target of a FAUST and a TOSCA pair (seed 0); the hole also against the holed mesh repaired
    by hand (its unreferenced vertices removed with trimesh)."""
    import trimesh

    pairs = [(FAUST, *FAUST_PAIRS[0]), (TOSCA, *TOSCA_PAIRS[1])]
    table: dict = {}
    for folder, a, b in pairs:
        gt = truth(folder, a, b)
        V, F = arrays(folder / f"{b}.off")
        clean, _, _, _ = run(folder / f"{a}.off", (V, F), gt, 0)
        table.setdefault("clean", []).append((clean, clean, clean, []))
        for name in DEFECTS:
            d = inject(V, F, name, seed=0)
            err, _, _, lines = run(folder / f"{a}.off", (d.V, d.F), VertexMap(gt.src, d.truth[gt.tgt], "gt"), 0)
            hand = clean
            if name == "hole":  # by hand: the holed mesh without its unreferenced vertices (trimesh re-indexes)
                t = trimesh.Trimesh(d.V, d.F, process=False)
                used = np.unique(d.F)
                t.remove_unreferenced_vertices()
                new = np.full(len(d.V), -1)
                new[used] = np.arange(len(used))
                keep = new[gt.tgt] >= 0
                hand, _, _, _ = run(folder / f"{a}.off", (np.asarray(t.vertices), np.asarray(t.faces)),
                                    VertexMap(gt.src[keep], new[gt.tgt[keep]], "gt"), 0)
            table.setdefault(name, []).append((clean, err, hand, lines))
            print(f"  {a}->{b} {name}: dense {err:.4f} (clean {clean:.4f}, by hand {hand:.4f}); "
                  f"{len(lines)} warning(s)", flush=True)
    print("\n| defect | pairs | warnings (first pair) | dense error clean | defective | repaired by hand | "
          "max abs(defective - by hand) |")
    print("|---|---:|---|---:|---:|---:|---:|")
    for name, rows in table.items():
        c, e, h = (np.array([r[i] for r in rows]) for i in range(3))
        lines = "<br>".join(rows[0][3]) or "none"
        print(f"| {name} | {len(rows)} | {lines} | {c.mean():.4f} | {e.mean():.4f} | {h.mean():.4f} | "
              f"{np.abs(e - h).max():.4f} |")


def points(seeds=(0, 1, 2)) -> None:
    """Point cloud vs point cloud on 8 FAUST and 8 TOSCA pairs x 3 seeds (48 runs); mesh vs point cloud and mesh vs
    mesh on the first 4 pairs of each, seed 0 (for time)."""
    rows = []
    for label, folder, pairs in (("FAUST", FAUST, FAUST_PAIRS), ("TOSCA", TOSCA, TOSCA_PAIRS)):
        for i, (a, b) in enumerate(pairs):
            gt = truth(folder, a, b)
            Va, Fa = arrays(folder / f"{a}.off")
            Vb, Fb = arrays(folder / f"{b}.off")
            for mode in ("mesh-mesh", "mesh-points", "points-points") if i < 4 else ("points-points",):
                for seed in seeds if mode == "points-points" else seeds[:1]:
                    src = Va if mode == "points-points" else (Va, Fa)
                    tgt = (Vb, Fb) if mode == "mesh-mesh" else Vb
                    err, conf, secs, _ = run(src, tgt, gt, seed, surface=(Vb, Fb))
                    rows.append((label, mode, err, conf, secs))
                    print(f"  {label} {a}->{b} {mode} seed {seed}: dense {err:.4f}{' CONFUSED' if conf else ''} "
                          f"({secs:.1f} s)", flush=True)
    print("\n| dataset | source -> target | runs | dense error (sqrt area) | confused | s/pair |")
    print("|---|---|---:|---:|---:|---:|")
    for label in ("FAUST", "TOSCA", "both"):
        for mode in ("mesh-mesh", "mesh-points", "points-points"):
            sel = [r for r in rows if r[1] == mode and (label == "both" or r[0] == label)]
            e = np.array([r[2] for r in sel])
            print(f"| {label} | {mode} | {len(sel)} | {e.mean():.4f} | {sum(r[3] for r in sel)} | "
                  f"{np.mean([r[4] for r in sel]):.1f} |")


def _resampled(V, F, kind):
    if kind == "3K (decimated)":
        import fast_simplification

        W, G = fast_simplification.simplify(V, F, target_reduction=0.4)
    else:
        import pymeshlab

        ms = pymeshlab.MeshSet()
        ms.add_mesh(pymeshlab.Mesh(V, F))
        e = np.linalg.norm(V[F[:, 0]] - V[F[:, 1]], axis=1).mean()
        ms.meshing_isotropic_explicit_remeshing(iterations=3, targetlen=pymeshlab.PureValue(e / 1.85))
        m = ms.current_mesh()
        W, G = m.vertex_matrix(), m.face_matrix()
    return np.asarray(W, np.float64), np.asarray(G, np.int64)


def resolution() -> None:
    """5K source against its pair's target at 5K, 3K and about 20K (remeshed to half the mean edge length: 13K-20K
    vertices, printed per run), with the counts of target vertices scaled (the default) and fixed at their 5K values
    (what isojax did before)."""
    from scipy.spatial import cKDTree

    pairs = [(FAUST, *FAUST_PAIRS[0]), (FAUST, *FAUST_PAIRS[5]), (TOSCA, *TOSCA_PAIRS[1]), (TOSCA, *TOSCA_PAIRS[2])]
    table: dict = {}
    for folder, a, b in pairs:
        gt = truth(folder, a, b)
        V, F = arrays(folder / f"{b}.off")
        n_src = len(arrays(folder / f"{a}.off")[0])
        same, _, secs, _ = run(folder / f"{a}.off", (V, F), gt, 0)
        table.setdefault(("5K (same)", "-"), []).append((same, same, secs))
        print(f"  {a}->{b} 5K: dense {same:.4f} ({secs:.1f} s)", flush=True)
        for kind in ("3K (decimated)", "20K (remeshed)"):
            W, G = _resampled(V, F, kind)
            g = VertexMap(gt.src, cKDTree(W).query(V[gt.tgt])[1], "gt")
            for counts in ("scaled", "fixed"):
                ratio = len(W) / n_src
                opts = isojax.TrackedOptions() if counts == "scaled" else isojax.TrackedOptions(
                    zoomout_neighbors=max(1, round(128 / ratio)), refine_candidates=max(1, round(512 / ratio)))
                err, _, secs, _ = run(folder / f"{a}.off", (W, G), g, 0, opts=opts)
                table.setdefault((kind, counts), []).append((err, same, secs))
                print(f"  {a}->{b} {kind} ({len(W)} V) counts {counts}: dense {err:.4f} (5K {same:.4f}; "
                      f"{secs:.1f} s)", flush=True)
    print("\n| target | target counts | pairs | dense error | same-resolution dense error | mean difference | "
          "s/pair |")
    print("|---|---|---:|---:|---:|---:|---:|")
    for (kind, counts), rows in table.items():
        e, s, t = (np.array([r[i] for r in rows]) for i in range(3))
        print(f"| {kind} | {counts} | {len(rows)} | {e.mean():.4f} | {s.mean():.4f} | {(e - s).mean():+.4f} | "
              f"{t.mean():.1f} |")


def shortcuts(names=("tr_reg_001", "tr_reg_009", "tr_reg_002", "tr_reg_013", "tr_reg_003", "tr_reg_017",
                      "david1", "cat2")) -> None:
    """Where a point cloud's graph takes short cuts: Dijkstra from 60 random points on the cloud's graph against the
    same rows on the mesh the points come from, over pairs at least 5% of the diameter apart. Rows: the graph as
    built (its edges between points whose estimated normals face each other dropped), and the same graph with the
    mesh's own vertex normals in that test instead (what better normals would give; unreachable pairs counted)."""
    import scipy.sparse as sp
    from scipy.sparse import csgraph

    from isojax.geometry import pointcloud
    from isojax.geometry.orientation import vertex_normals

    print("| shape | normals in the edge test | edges | pairs > 10% short | pairs > 30% short | unreachable |")
    print("|---|---|---:|---:|---:|---:|")
    for name in names:
        folder = FAUST if name.startswith("tr_reg") else TOSCA
        V, F = arrays(folder / f"{name}.off")
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", IsojaxWarning)
            cloud = isojax.load_mesh(V, name=name)
        geo_m = isojax.MeshGeodesics(isojax.load_mesh((V, F), name=name))
        fi = cloud.to_file_index(np.arange(cloud.n_vertices))
        src = np.random.default_rng(0).choice(cloud.n_vertices, 60, replace=False)
        Rm = geo_m.rows(fi[src])[:, fi]  # absolute distances, as Dijkstra below
        far = Rm > 0.05 * geo_m.diameter
        built = cloud.cloud.edges
        all_edges = pointcloud.graph_edges(cloud.cloud.L, cloud.vertices)
        N = vertex_normals(V, F)[fi]
        true = pointcloud.surface_edges(cloud.vertices, N, all_edges)
        for label, edges in (("estimated (as built)", built), ("the mesh's", true)):
            w = np.linalg.norm(cloud.vertices[edges[:, 0]] - cloud.vertices[edges[:, 1]], axis=1)
            G = sp.coo_matrix((w, (edges[:, 0], edges[:, 1])), shape=(cloud.n_vertices,) * 2).tocsr()
            Rp = csgraph.dijkstra(G, directed=False, indices=src)
            ok = far & np.isfinite(Rp)
            rel = (Rp[ok] - Rm[ok]) / Rm[ok]
            print(f"| {name} | {label} | {len(edges)} | {np.mean(rel < -0.1):.2%} | {np.mean(rel < -0.3):.2%} | "
                  f"{np.mean(~np.isfinite(Rp[far])):.2%} |", flush=True)


def _substituted(cloud, mesh, part: str):
    """``cloud`` (a `Mesh` without faces, from ``mesh``'s vertices) with one part of its estimated geometry replaced
    by ``mesh``'s own: ``"normals"`` (the mesh's vertex normals), ``"laplacian"`` (its cotangent Laplacian and
    areas) or ``"graph"`` (its edges as the geodesic graph)."""
    import copy

    import scipy.sparse as sp

    from isojax.geometry.laplacian import cotangent_laplacian
    from isojax.geometry.orientation import vertex_normals

    k2m = mesh.file_vertex[cloud.vertex_index]  # cloud point -> mesh vertex
    g = copy.copy(cloud.cloud)
    if part == "normals":
        g._normals_and_neighbors = (vertex_normals(mesh.vertices, mesh.faces)[k2m], g._normals_and_neighbors[1])
    elif part == "laplacian":
        L = cotangent_laplacian(mesh.vertices, mesh.faces).tocsr()[k2m][:, k2m].tolil()
        L.setdiag(0)
        L = L.tocsr()
        g.L, g.mass = sp.csr_matrix(L - sp.diags(np.asarray(L.sum(axis=1)).ravel())), np.asarray(mesh.vertex_areas)[k2m]
    else:
        m2k = np.full(mesh.n_vertices, -1)
        m2k[k2m] = np.arange(len(k2m))
        e = m2k[np.asarray(mesh.edges)]
        g.edges = np.unique(np.sort(e[(e >= 0).all(axis=1)], axis=1), axis=0)
    g.__dict__.pop("angle_defects", None)
    out = cloud.replace()
    out.__dict__.pop("_edges_and_counts", None)
    out.__dict__["cloud"] = g
    return out


def substitute(seeds=(0, 1, 2)) -> None:
    """The 48 point-cloud runs of `points`; each confused one run again with one estimate of both clouds replaced by
    their meshes' (normals, Laplacian, geodesic graph): the estimate whose replacement ends the confusion is the one
    it went wrong by."""
    from isojax.eval.scoring import score_result

    parts = ("normals", "laplacian", "graph")
    fixed = dict.fromkeys(parts, 0)
    n_confused = 0
    for label, folder, pairs in (("FAUST", FAUST, FAUST_PAIRS), ("TOSCA", TOSCA, TOSCA_PAIRS)):
        for a, b in pairs:
            gt = truth(folder, a, b)
            Va, Fa = arrays(folder / f"{a}.off")
            Vb, Fb = arrays(folder / f"{b}.off")
            for seed in seeds:
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore", IsojaxWarning)
                    clouds = isojax.load_mesh(Va), shuffle_and_move(Vb, seed=seed)
                    meshes = isojax.load_mesh((Va, Fa)), shuffle_and_move((Vb, Fb), seed=seed).mesh
                g = clouds[1].carry(gt)
                row = {}
                for part in ("as estimated",) + parts:
                    s, t = clouds[0], clouds[1].mesh
                    if part != "as estimated":
                        s, t = _substituted(s, meshes[0], part), _substituted(t, meshes[1], part)
                    geo_s, geo_t = isojax.MeshGeodesics(s), isojax.MeshGeodesics(t)
                    r = isojax.match(geo_s, geo_t, isojax.MatchConfig(seed=seed))
                    row[part] = bool(score_result(r, geo_s, geo_t, g).ground_truth["confused"])
                    if not row["as estimated"]:
                        break
                n_confused += row["as estimated"]
                for part in parts:
                    fixed[part] += row["as estimated"] and not row.get(part, True)
                print(f"  {label} {a}->{b} seed {seed}: " + ", ".join(
                    f"{k} {'confused' if v else 'right'}" for k, v in row.items()), flush=True)
    print(f"\n{n_confused} of {len(seeds) * 16} cloud runs confused; the confusion ends with the mesh's "
          + ", ".join(f"{k} in {v}" for k, v in fixed.items()))


def main() -> int:
    if not DATA.is_dir():
        print(f"{DATA} not found: this benchmark needs the shared data set", file=sys.stderr)
        return 2
    parts = {"defects": defects, "points": points, "resolution": resolution, "shortcuts": shortcuts,
             "substitute": substitute}
    todo = sys.argv[1:] or list(parts)
    for p in todo:
        if p not in parts:
            print(f"unknown part {p!r}; choose from {', '.join(parts)}", file=sys.stderr)
            return 2
    for p in todo:
        print(f"## {p}", flush=True)
        parts[p]()
    return 0


if __name__ == "__main__":
    sys.exit(main())
