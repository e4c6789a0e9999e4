"""Plots and exports: both shapes in one frame, colours carried through a dense map, coloured PLY files."""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")  # this test file draws off screen; it never runs inside a notebook

import numpy as np
import pytest
import trimesh

import isojax
from isojax import viz
from isojax.eval.protocol import shuffle_and_move
from isojax.geometry.mesh import inverse_permutation


@pytest.fixture(scope="module")
def moved_pair(blob):
    moved = shuffle_and_move(blob, seed=3)
    return blob, moved.mesh, inverse_permutation(moved.order)  # the true dense map, source -> target


def test_kabsch_recovers_a_rigid_motion():
    from scipy.spatial.transform import Rotation

    rng = np.random.default_rng(0)
    P = rng.normal(size=(30, 3))
    R0 = Rotation.random(random_state=1).as_matrix()
    Q = (P - [1.0, 2.0, 3.0]) @ R0  # P = Q R0^T + t
    R, t = viz.kabsch(P, Q)
    np.testing.assert_allclose(Q @ R.T + t, P, atol=1e-10)
    assert np.linalg.det(R) == pytest.approx(1.0)


def test_transfer_through_the_true_map_reproduces_the_colours(moved_pair):
    src, tgt, dense = moved_pair
    colors = viz.surface_colors(src.vertices)
    assert colors.shape == (src.n_vertices, 3) and colors.min() >= 0.0 and colors.max() <= 1.0
    np.testing.assert_allclose(viz.transfer_colors(dense, colors, tgt.vertices)[dense], colors)
    half = dense.copy()
    half[::2] = dense[1::2][: len(half[::2])] if src.n_vertices % 2 == 0 else dense[0]
    out = viz.transfer_colors(half, colors, tgt.vertices)  # target vertices no one maps to still get a colour
    assert np.isfinite(out).all() and out.shape == (tgt.n_vertices, 3)


def test_export_pair_writes_coloured_ply_files_and_a_png(tmp_path, moved_pair):
    src, tgt, dense = moved_pair
    paths = viz.export_pair(dense, src, tgt, tmp_path / "out")
    assert [p.name for p in paths] == ["source.ply", "target.ply", "pair.png"]
    a = trimesh.load(paths[0], process=False)
    b = trimesh.load(paths[1], process=False)
    np.testing.assert_allclose(b.vertices, tgt.vertices, atol=1e-5)  # vertex order kept
    # each target vertex carries the colour of the source vertex that maps to it
    np.testing.assert_array_equal(b.visual.vertex_colors[dense], a.visual.vertex_colors)
    assert paths[2].read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert not list((tmp_path / "out").glob(".isojax-*"))


def test_plot_correspondence_draws_both_meshes(moved_pair, blob):
    src, tgt, _ = moved_pair
    res = isojax.match(src, tgt, isojax.MatchConfig.paper(radius=0.2))
    ax = viz.plot_correspondence(res, src, tgt)
    assert len(ax.collections) >= 2 and len(ax.lines) == len(res.matches)
