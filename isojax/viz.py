"""Plots (matplotlib, imported only when a function here is called). The method's modules never import this one.

Both shapes are drawn in ONE frame: the target is rotated onto the source by the rigid motion that best fits the
matched base vertices (Kabsch, no reflection), and both are projected on the source's principal plane. A correct map
then draws as parallel lines between like parts, a left/right flip as crossing lines, whatever pose or rigid motion
the target file has.
"""

from __future__ import annotations

import numpy as np

__all__ = ["plot_correspondence", "plot_trace", "kabsch"]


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


def _mesh_arrays(x, name: str):
    """``(V, F, to_local)`` of anything `load_mesh` takes; ``to_local`` maps file-order vertex indices to rows of V."""
    from .mesh import load_mesh

    mesh = load_mesh(x, name=name) if not hasattr(x, "vertex_index") else x
    return mesh.vertices, mesh.faces, lambda idx: mesh.from_file_index(idx, what="matched vertex")


def _draw_mesh(ax, P2, depth, F, shade, color, max_faces):
    """Faces of a projected mesh, far to near (painter's order), shaded by ``shade`` [f] in [0, 1]."""
    from matplotlib.collections import PolyCollection

    keep = np.arange(len(F))
    if len(F) > max_faces:
        keep = np.random.default_rng(0).choice(len(F), max_faces, replace=False)
    order = keep[np.argsort(depth[F[keep]].mean(1))]
    base = np.asarray(color, float)
    colors = np.clip(base[None, :] * (0.45 + 0.55 * shade[order, None]), 0, 1)
    ax.add_collection(PolyCollection(P2[F[order]], facecolors=colors, edgecolors="none", zorder=1))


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
    Vs, Fs, local_s = _mesh_arrays(source, "source")
    Vt, Ft, local_t = _mesh_arrays(target, "target")
    m = result.matches
    a, b = local_s(m[:, 0]), local_t(m[:, 1])
    R, t = kabsch(Vs[a], Vt[b]) if len(m) >= 3 else (np.eye(3), Vs.mean(0) - Vt.mean(0))
    Vt = Vt @ R.T + t  # the target in the source's frame
    # The source's principal axes: the longest vertical, the second horizontal, the third the view direction, each
    # signed to agree with the file's nearest coordinate axis (files are usually drawn y-up or z-up).
    c = Vs.mean(0)
    _, _, W = np.linalg.svd(Vs - c, full_matrices=False)
    W *= np.sign(W[np.arange(3), np.argmax(np.abs(W), axis=1)])[:, None]
    W[2] = np.cross(W[0], W[1])  # a right-handed view, so the source is never drawn mirrored
    proj = lambda X: (X - c) @ W.T  # noqa: E731
    Ps, Pt = proj(Vs), proj(Vt)
    width = np.ptp(Ps[:, 1])
    shift = np.array([0.0, Ps[:, 1].max() - Pt[:, 1].min() + 0.25 * width, 0.0])
    Pt = Pt + shift
    light = np.array([0.0, 0.0, 1.0])  # toward the viewer
    for P, F, col in ((Ps, Fs, (0.55, 0.62, 0.75)), (Pt, Ft, (0.75, 0.66, 0.55))):
        n = np.cross(P[F[:, 1]] - P[F[:, 0]], P[F[:, 2]] - P[F[:, 0]])
        n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-300)
        _draw_mesh(ax, P[:, [1, 0]], P[:, 2], F, np.abs(n @ light), col, max_faces)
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
    allp = np.concatenate([Ps, Pt])[:, [1, 0]]
    lo, hi = allp.min(0), allp.max(0)
    pad = 0.03 * (hi - lo).max()
    ax.set_xlim(lo[0] - pad, hi[0] + pad)
    ax.set_ylim(lo[1] - pad, hi[1] + pad)
    ax.set_aspect("equal")
    ax.axis("off")
    if title is None:
        title = f"{len(m)} matched bases, D_iso = {result.d_iso / result.radius:.3f} r (target aligned by the matches)"
        if np.isfinite(result.orientation) and result.orientation < 0.5:
            title += (f"\norientation kept by {result.orientation:.0%} of base triples: likely a mirror flip "
                      "(the target is then turned to face away)")
    ax.set_title(title, fontsize=9)
    return ax


def plot_trace(result, ax=None):
    """D_iso per greedy sweep (units of r)."""
    plt = _pyplot()
    if ax is None:
        _, ax = plt.subplots(figsize=(4, 3))
    t = np.asarray(result.d_iso_trace) / result.radius
    ax.plot(np.arange(len(t)), t, marker="o")
    ax.set_xlabel("greedy sweep")
    ax.set_ylabel("D_iso (units of r)")
    return ax
