"""Plots (matplotlib, imported only when a function here is called). The method's modules never import this one.

Both shapes are drawn in ONE frame: the target is rotated onto the source by the rigid motion that best fits the
matched base vertices (Kabsch, no reflection), and both are projected on the source's principal plane. A correct map
then draws as parallel lines between like parts, a left/right flip as crossing lines, whatever pose or rigid motion
the target file has.
"""

from __future__ import annotations

import numpy as np

__all__ = ["plot_correspondence", "plot_transfer", "plot_trace", "kabsch", "surface_colors", "transfer_colors",
           "export_pair"]


def _pyplot():
    try:
        import matplotlib.pyplot as plt
    except ImportError as e:  # pragma: no cover - matplotlib is a dependency; this is for stripped installs
        raise ImportError("isojax.viz needs matplotlib: pip install matplotlib") from e
    return plt


def kabsch(P: np.ndarray, Q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The rotation R (det +1) and translation t minimising sum |R q_i + t - p_i|^2 over matched ``[c, 3]`` points.

    Returns:
      ``(R [3, 3], t [3])``; apply as ``Q @ R.T + t``.
    """
    P, Q = np.asarray(P, float), np.asarray(Q, float)
    cp, cq = P.mean(0), Q.mean(0)
    U, _, Vt = np.linalg.svd((Q - cq).T @ (P - cp))
    d = np.sign(np.linalg.det(Vt.T @ U.T)) or 1.0
    R = Vt.T @ np.diag([1.0, 1.0, d]) @ U.T
    return R, cp - cq @ R.T


def _as_mesh(x, name: str):
    """A `Mesh` of anything `load_mesh` takes (a `Mesh` or `MeshGeodesics` as it is)."""
    from .geometry.mesh import load_mesh

    x = getattr(x, "mesh", x)  # a MeshGeodesics
    return x if hasattr(x, "vertex_index") else load_mesh(x, name=name)


def _draw_mesh(ax, P2, depth, F, shade, color, max_faces):
    """Faces of a projected mesh, far to near (painter's order), shaded by ``shade`` [f] in [0, 1]; ``color`` is one
    RGB for the whole mesh or ``[nv, 3]`` per-vertex colours."""
    from matplotlib.collections import PolyCollection

    keep = np.arange(len(F))
    if len(F) > max_faces:
        keep = np.random.default_rng(0).choice(len(F), max_faces, replace=False)
    order = keep[np.argsort(depth[F[keep]].mean(1))]
    color = np.asarray(color, float)
    base = color[F[order]].mean(1) if color.ndim == 2 else color[None, :]
    colors = np.clip(base * (0.45 + 0.55 * shade[order, None]), 0, 1)
    ax.add_collection(PolyCollection(P2[F[order]], facecolors=colors, edgecolors="none", zorder=1))


def _view(Vs):
    """Projection onto the source's principal axes: the longest vertical, the second horizontal, the third the view
    direction, each signed to agree with the file's nearest coordinate axis (files are usually drawn y-up or z-up)
    and right-handed, so the source is never drawn mirrored."""
    c = Vs.mean(0)
    _, _, W = np.linalg.svd(Vs - c, full_matrices=False)
    W *= np.sign(W[np.arange(3), np.argmax(np.abs(W), axis=1)])[:, None]
    W[2] = np.cross(W[0], W[1])
    return lambda X: (X - c) @ W.T


def _side_by_side(ax, Vs, Fs, Vt, Ft, color_src, color_tgt, max_faces):
    """Both shapes shaded in the source's view, the target to the right; returns their projections ``[nv, 3]``."""
    proj = _view(Vs)
    Ps, Pt = proj(Vs), proj(Vt)
    shift = np.array([0.0, Ps[:, 1].max() - Pt[:, 1].min() + 0.25 * np.ptp(Ps[:, 1]), 0.0])
    Pt = Pt + shift
    light = np.array([0.0, 0.0, 1.0])  # toward the viewer
    for P, F, col in ((Ps, Fs, color_src), (Pt, Ft, color_tgt)):
        if len(F) == 0:  # a point cloud: its points, far to near
            order = np.argsort(P[:, 2])
            c = np.asarray(col, float)
            ax.scatter(P[order, 1], P[order, 0], s=2.0, c=c[order] if c.ndim == 2 else [c], linewidths=0, zorder=1)
            continue
        n = np.cross(P[F[:, 1]] - P[F[:, 0]], P[F[:, 2]] - P[F[:, 0]])
        n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-300)
        _draw_mesh(ax, P[:, [1, 0]], P[:, 2], F, np.abs(n @ light), col, max_faces)
    allp = np.concatenate([Ps, Pt])[:, [1, 0]]
    lo, hi = allp.min(0), allp.max(0)
    pad = 0.03 * (hi - lo).max()
    ax.set_xlim(lo[0] - pad, hi[0] + pad)
    ax.set_ylim(lo[1] - pad, hi[1] + pad)
    ax.set_aspect("equal")
    ax.axis("off")
    return Ps, Pt


def plot_correspondence(result, source, target, *, errors=None, ax=None, max_faces: int = 40000, title=None):
    """Both shapes side by side in one frame, shaded, with a line per matched base pair.

    Args:
      result: a `MatchResult` (its matches are in the input files' vertex order).
      source, target: the two meshes (anything `isojax.load_mesh` takes: ``(V, F)``, a path, a `Mesh`, ...), in
        the same vertex order as the files matched.
      errors: optional ``[c]`` per-match values (e.g. v_ground in units of r) that colour the lines (coolwarm);
        by default lines are coloured by their source position, so a good map shows a smooth rainbow both sides.
      ax: a matplotlib Axes; a new figure if None.
      max_faces: faces drawn per shape at most (a random subset beyond that, for speed).
      title: the axes title.

    Returns:
      the Axes.
    """
    plt = _pyplot()
    if ax is None:
        _, ax = plt.subplots(figsize=(10, 5.5))
    ms, mt = _as_mesh(source, "source"), _as_mesh(target, "target")
    Vs, Fs, Vt, Ft = ms.vertices, ms.faces, mt.vertices, mt.faces
    m = result.matches
    a, b = ms.from_file_index(m[:, 0], what="matched vertex"), mt.from_file_index(m[:, 1], what="matched vertex")
    R, t = kabsch(Vs[a], Vt[b]) if len(m) >= 3 else (np.eye(3), Vs.mean(0) - Vt.mean(0))
    Vt = Vt @ R.T + t  # the target in the source's frame
    Ps, Pt = _side_by_side(ax, Vs, Fs, Vt, Ft, (0.55, 0.62, 0.75), (0.75, 0.66, 0.55), max_faces)
    pa, pb = Ps[a][:, [1, 0]], Pt[b][:, [1, 0]]
    if errors is None:
        key = Ps[a][:, 0] + 0.3 * Ps[a][:, 1]
        colors = plt.get_cmap("turbo")(np.argsort(np.argsort(key)) / max(len(key) - 1, 1))
    else:
        e = np.asarray(errors, float)
        colors = plt.get_cmap("coolwarm")(np.clip(e / max(float(np.nanmax(e)), 1e-12), 0, 1))
    for p, q, col in zip(pa, pb, colors, strict=True):
        ax.plot([p[0], q[0]], [p[1], q[1]], color=col, lw=0.9, alpha=0.85, zorder=2)
    ax.scatter(pa[:, 0], pa[:, 1], s=14, c=colors, edgecolors="k", linewidths=0.3, zorder=3)
    ax.scatter(pb[:, 0], pb[:, 1], s=14, c=colors, edgecolors="k", linewidths=0.3, zorder=3)
    if title is None:
        title = f"{len(m)} matched bases, D_iso = {result.d_iso / result.radius:.3f} r (target aligned by the matches)"
        if np.isfinite(result.orientation) and result.orientation < 0.5:
            title += (f"\norientation kept by {result.orientation:.0%} of base triples: likely a mirror flip "
                      "(the target is then turned to face away)")
    ax.set_title(title, fontsize=9)
    return ax


def surface_colors(V) -> np.ndarray:
    """``[nv, 3]`` RGB in [0, 1]: each vertex's position in the shape's principal frame, scaled to the unit cube (a
    smooth colouring in which left and right, top and bottom, front and back all differ)."""
    P = _view(np.asarray(V, float))(np.asarray(V, float))
    lo, hi = P.min(0), P.max(0)
    return 0.1 + 0.8 * (P - lo) / np.maximum(hi - lo, 1e-300)


def transfer_colors(dense_map, colors_src, target_vertices) -> np.ndarray:
    """Colours carried from source to target through a dense map: each target vertex hit by the map takes the mean
    colour of its preimages; every other target vertex takes the colour of the nearest hit vertex (in 3D).

    Args:
      dense_map: ``[nv_src]`` target vertex of each source vertex (indices into ``target_vertices``).
      colors_src: ``[nv_src, 3]``; target_vertices: ``[nv_tgt, 3]``.
    """
    from scipy.spatial import cKDTree

    dense_map = np.asarray(dense_map, dtype=np.int64)
    nt = len(target_vertices)
    counts = np.bincount(dense_map, minlength=nt)
    out = np.stack([np.bincount(dense_map, weights=c, minlength=nt) for c in np.asarray(colors_src, float).T], 1)
    hit = np.flatnonzero(counts)
    out[hit] /= counts[hit, None]
    miss = np.flatnonzero(counts == 0)
    if len(miss) and len(hit):
        _, nearest = cKDTree(np.asarray(target_vertices)[hit]).query(np.asarray(target_vertices)[miss])
        out[miss] = out[hit[nearest]]
    return out


def plot_transfer(dense_map, source, target, *, ax=None, max_faces: int = 40000, title=None):
    """A colouring of the source carried to the target through a dense map, both drawn in one frame (the target
    aligned to the source through the map): a good map colours like parts alike, a flip swaps the colours.

    Args:
      dense_map: ``[nv_src]`` target vertex of each source vertex, both in the input files' vertex order
        (`MatchResult.dense_map`).
      source, target: the meshes (anything `isojax.load_mesh` takes), in the files' vertex order.
    """
    plt = _pyplot()
    if ax is None:
        _, ax = plt.subplots(figsize=(10, 5.5))
    ms, mt = _as_mesh(source, "source"), _as_mesh(target, "target")
    Vs, Fs, Vt, Ft = ms.vertices, ms.faces, mt.vertices, mt.faces
    img = mt.from_file_index(np.asarray(dense_map)[ms.vertex_index], what="dense image")
    colors = surface_colors(Vs)
    sub = np.random.default_rng(0).choice(len(Vs), min(len(Vs), 4000), replace=False)
    R, t = kabsch(Vs[sub], Vt[img[sub]])
    _side_by_side(ax, Vs, Fs, Vt @ R.T + t, Ft, colors, transfer_colors(img, colors, Vt), max_faces)
    ax.set_title(title or "a colouring of the source carried to the target by the dense map", fontsize=9)
    return ax


def export_pair(dense_map, source, target, out_dir, *, names=("source", "target")) -> list:
    """Write the pair coloured through a dense map: ``NAME.ply`` for each shape (vertex colours; MeshLab and
    Polyscope show them) and ``pair.png`` (`plot_transfer`), each atomically.

    Returns:
      the paths written.
    """
    from pathlib import Path

    import trimesh
    from matplotlib.figure import Figure

    from ._files import atomic_write
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    ms, mt = _as_mesh(source, names[0]), _as_mesh(target, names[1])
    img = mt.from_file_index(np.asarray(dense_map)[ms.vertex_index], what="dense image")
    cs = surface_colors(ms.vertices)
    ct = transfer_colors(img, cs, mt.vertices)
    paths = []
    for mesh, col, name in ((ms, cs, names[0]), (mt, ct, names[1])):
        rgba = np.concatenate([np.round(255 * np.clip(col, 0, 1)), np.full((len(col), 1), 255)], 1).astype(np.uint8)
        tm = trimesh.PointCloud(mesh.vertices, colors=rgba) if mesh.is_point_cloud else \
            trimesh.Trimesh(mesh.vertices, mesh.faces, vertex_colors=rgba, process=False)
        path = out / f"{name}.ply"
        atomic_write(path, tm.export(file_type="ply"))
        paths.append(path)
    fig = Figure(figsize=(10, 5.5))
    plot_transfer(dense_map, ms, mt, ax=fig.add_subplot())
    fig.tight_layout()
    atomic_write(out / "pair.png", writer=lambda tmp: fig.savefig(tmp, dpi=110, format="png"))
    return [*paths, out / "pair.png"]


def plot_trace(result, ax=None):
    """D_iso per greedy sweep (units of r) of a result of the paper's method."""
    plt = _pyplot()
    if ax is None:
        _, ax = plt.subplots(figsize=(4, 3))
    t = np.asarray(result.paper.d_iso_trace) / result.radius
    ax.plot(np.arange(len(t)), t, marker="o")
    ax.set_xlabel("greedy sweep")
    ax.set_ylabel("D_iso (units of r)")
    return ax
