"""Optional plots (matplotlib, imported only when a function here is called; ``pip install isojax[viz]``).

The core never imports this module.
"""

from __future__ import annotations

import numpy as np

__all__ = ["plot_correspondence", "plot_trace"]


def _pyplot():
    try:
        import matplotlib.pyplot as plt
    except ImportError as e:  # pragma: no cover - depends on the environment
        raise ImportError("isojax.viz needs matplotlib: pip install 'isojax[viz]'") from e
    return plt


def _frame(V):
    # Principal axes, so an upright body is drawn upright whatever its rigid motion.
    c = V.mean(0)
    _, _, Wt = np.linalg.svd(V - c, full_matrices=False)
    return lambda X: (np.asarray(X) - c) @ Wt.T


def plot_correspondence(result, source_vertices, target_vertices, *, errors=None, ax=None, max_points=4000,
                        title=None):
    """Both shapes side by side (2D projection on their principal axes) with a line per matched base pair.

    Args:
      result: a `MatchResult`.
      source_vertices, target_vertices: ``[nv, 3]`` vertex positions, in the input files' vertex order (the indices
        of ``result.matches``).
      errors: optional ``[c]`` per-match values (e.g. v_ground in units of r) that colour the lines.
      ax: a matplotlib Axes; a new figure if None.
      max_points: vertices drawn per shape (a random subset, for speed).
      title: the axes title.

    Returns:
      the Axes.
    """
    plt = _pyplot()
    if ax is None:
        _, ax = plt.subplots(figsize=(9, 5))
    Vs, Vt = np.asarray(source_vertices, float), np.asarray(target_vertices, float)
    fs, ft = _frame(Vs), _frame(Vt)
    Ps, Pt = fs(Vs)[:, [1, 0]], ft(Vt)[:, [1, 0]]
    shift = np.array([Ps[:, 0].max() - Pt[:, 0].min() + 0.15 * np.ptp(Ps[:, 0]), 0.0])
    Pt = Pt + shift
    rng = np.random.default_rng(0)
    for P in (Ps, Pt):
        sub = P[rng.choice(len(P), size=min(max_points, len(P)), replace=False)]
        ax.scatter(sub[:, 0], sub[:, 1], s=0.5, c="0.75", linewidths=0)
    m = result.matches
    a, b = Ps[m[:, 0]], Pt[m[:, 1]]
    cmap = plt.get_cmap("viridis")
    if errors is None:
        colors = cmap(np.linspace(0, 1, len(m)))
    else:
        e = np.asarray(errors, float)
        colors = plt.get_cmap("coolwarm")(np.clip(e / max(e.max(), 1e-12), 0, 1))
    for (x0, y0), (x1, y1), col in zip(a, b, colors, strict=True):
        ax.plot([x0, x1], [y0, y1], color=col, lw=0.8, alpha=0.8)
    ax.scatter(a[:, 0], a[:, 1], s=12, c=colors, zorder=3)
    ax.scatter(b[:, 0], b[:, 1], s=12, c=colors, zorder=3)
    ax.set_aspect("equal")
    ax.axis("off")
    ax.set_title(title or f"{len(m)} matched bases, D_iso = {result.d_iso:.3f} r")
    return ax


def plot_trace(result, ax=None):
    """D_iso per greedy sweep (units of r)."""
    plt = _pyplot()
    if ax is None:
        _, ax = plt.subplots(figsize=(4, 3))
    t = result.d_iso_trace[: result.n_sweeps + 1]
    ax.plot(np.arange(len(t)), t, marker="o")
    ax.set_xlabel("greedy sweep")
    ax.set_ylabel("D_iso (units of r)")
    return ax
