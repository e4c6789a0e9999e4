"""Tests of geometry.sampling: the Sec. 3 invariants (bases more than r apart, patches of radius r cover the surface),
each rule's choice of the next base against a reference, seeding, the count search and the errors.

Distances are checked against Floyd-Warshall on a graph built from the faces (`blob_all_pairs`), never against the
library's own rows.
"""

from __future__ import annotations

import numpy as np
import pytest

from isojax import ConfigError, MeshGeodesics, load_mesh, sample_bases
from isojax.geometry.sampling import bases_for_count, bases_from_vertices, min_radius

RULES = ["random", "lowest", "fps"]
RADIUS = 0.15


@pytest.fixture(scope="module")
def blob_bases(geo_blob):
    return {rule: sample_bases(geo_blob, RADIUS, rule=rule, seed=3) for rule in RULES}


@pytest.mark.parametrize("rule", RULES)
def test_bases_are_more_than_r_apart_and_cover_the_surface(rule, blob_bases, geo_blob, blob_all_pairs):
    b = blob_bases[rule]
    r_abs = RADIUS * geo_blob.diameter
    assert b.rule == rule and b.radius == RADIUS and b.n == len(b.base_idx) >= 10
    assert b.base_idx.dtype == np.int64 and len(np.unique(b.base_idx)) == b.n
    D = blob_all_pairs[np.ix_(b.base_idx, b.base_idx)]
    off = D[~np.eye(b.n, dtype=bool)]
    assert off.min() > r_abs * (1 + 1e-9), "two bases lie within r of each other"
    cover = blob_all_pairs[b.base_idx].min(axis=0)
    assert cover.max() <= r_abs * (1 + 1e-9), "some vertex is farther than r from every base"


@pytest.mark.parametrize("rule", RULES)
def test_patches_are_exactly_the_vertices_within_r(rule, blob_bases, geo_blob, blob_all_pairs):
    b = blob_bases[rule]
    r_abs = RADIUS * geo_blob.diameter
    assert b.patch_indptr.shape == (b.n + 1,) and b.patch_indptr[0] == 0
    assert b.patch_indptr[-1] == len(b.patch_indices)
    for i, base in enumerate(b.base_idx):
        row = blob_all_pairs[base]
        expected = np.flatnonzero(row <= r_abs)
        near_edge = np.abs(row - r_abs) <= 1e-9 * r_abs  # rounding between two Dijkstra codes may differ there
        got = np.sort(b.patch(i))
        assert set(got) ^ set(expected) <= set(np.flatnonzero(near_edge))
        assert base in got


def test_lowest_takes_the_lowest_unmarked_vertex(blob_bases, geo_blob, blob_all_pairs):
    b = blob_bases["lowest"]
    assert b.base_idx[0] == 0
    r_abs = RADIUS * geo_blob.diameter
    marked = np.zeros(len(blob_all_pairs), bool)
    expected = []
    while not marked.all():
        v = int(np.flatnonzero(~marked)[0])
        expected.append(v)
        marked |= blob_all_pairs[v] <= r_abs
    np.testing.assert_array_equal(b.base_idx, expected)


def test_lowest_ignores_the_seed(geo_blob, blob_bases):
    np.testing.assert_array_equal(
        sample_bases(geo_blob, RADIUS, rule="lowest", seed=99).base_idx, blob_bases["lowest"].base_idx
    )


def test_fps_takes_the_farthest_vertex(blob_bases, geo_blob, blob_all_pairs):
    b = blob_bases["fps"]
    for k in range(1, b.n):
        mind = blob_all_pairs[b.base_idx[:k]].min(axis=0)
        assert mind[b.base_idx[k]] == pytest.approx(mind.max(), rel=1e-12)


@pytest.mark.parametrize("rule", ["random", "fps"])
def test_seeded_choices_are_deterministic_and_seeds_differ(rule, geo_blob, blob_bases):
    again = sample_bases(geo_blob, RADIUS, rule=rule, seed=3)
    np.testing.assert_array_equal(again.base_idx, blob_bases[rule].base_idx)
    np.testing.assert_array_equal(again.patch_indices, blob_bases[rule].patch_indices)
    other = sample_bases(geo_blob, RADIUS, rule=rule, seed=4)
    assert not np.array_equal(other.base_idx[:3], again.base_idx[:3])


def test_random_first_base_is_spread_over_the_mesh(geo_blob):
    firsts = {int(sample_bases(geo_blob, 0.4, rule="random", seed=s).base_idx[0]) for s in range(12)}
    assert len(firsts) >= 10


@pytest.mark.parametrize("rule", RULES)
@pytest.mark.parametrize("count", [15, 30, 50])
def test_bases_for_count_lands_near_the_count(rule, count, geo_blob):
    b = bases_for_count(geo_blob, count, rule=rule, seed=1)
    assert abs(b.n - count) <= max(1, 0.1 * count), f"asked for {count}, got {b.n} (radius {b.radius:.4f})"
    # the result is an ordinary sampling at the radius found
    np.testing.assert_array_equal(sample_bases(geo_blob, b.radius, rule=rule, seed=1).base_idx, b.base_idx)


@pytest.fixture(scope="module")
def waist_first_capsule(capsule, all_pairs):
    """The capsule with its vertices reordered so that vertex 0 has the smallest eccentricity (on its waist)."""
    ecc = all_pairs(capsule).max(axis=1)
    c = int(np.argmin(ecc))
    order = np.r_[c, np.delete(np.arange(capsule.n_vertices), c)]
    inv = np.empty_like(order)
    inv[order] = np.arange(len(order))
    mesh = load_mesh((capsule.vertices[order], inv[capsule.faces]), name="capsule.off")
    return MeshGeodesics(mesh), ecc[c]


def test_a_radius_giving_one_base_raises_config_error(waist_first_capsule):
    geo, ecc = waist_first_capsule
    radius = 0.5 * (ecc / geo.diameter + 1.0)  # vertex 0's ball covers everything: one base
    assert radius < 1.0
    with pytest.raises(ConfigError, match="smaller radius") as info:
        sample_bases(geo, radius, rule="lowest")
    assert "capsule.off" in str(info.value) and "1 base" in str(info.value)
    assert sample_bases(geo, radius, rule="lowest", min_bases=1).n == 1


def test_min_bases_is_enforced(geo_blob, blob_bases):
    n = blob_bases["lowest"].n
    assert sample_bases(geo_blob, RADIUS, rule="lowest", min_bases=n).n == n
    with pytest.raises(ConfigError, match="smaller radius"):
        sample_bases(geo_blob, RADIUS, rule="lowest", min_bases=n + 1)


@pytest.mark.parametrize("radius", [0.0, -0.1, 1.0, 1.5])
def test_radius_out_of_range_raises(geo_blob, radius):
    with pytest.raises(ConfigError, match=r"\(0, 1\)"):
        sample_bases(geo_blob, radius)


def test_unknown_rule_raises(geo_blob):
    with pytest.raises(ConfigError, match="'random', 'lowest' or 'fps'"):
        sample_bases(geo_blob, RADIUS, rule="poisson")


def test_bases_for_count_below_min_raises(geo_blob):
    with pytest.raises(ConfigError, match="at least"):
        bases_for_count(geo_blob, 1)


# ---------------------------------------------------------------------------------------------------------------------
# Nonsense refused: a radius finer than the mesh, more bases than vertices, float or 2-D base vertices


@pytest.mark.parametrize("radius", [1e-9, 1e-4])
def test_a_radius_finer_than_the_mesh_is_refused(geo_blob, radius):
    r_min = min_radius(geo_blob)
    assert r_min == pytest.approx(np.median(geo_blob.mesh.edge_lengths) / geo_blob.diameter)
    with pytest.raises(ConfigError, match="finer than the mesh") as info:
        sample_bases(geo_blob, radius)
    msg = str(info.value)
    suggested = float(msg.split("use a radius of at least ")[1].split()[0])
    assert suggested >= r_min and sample_bases(geo_blob, suggested).n > 10  # the suggestion is accepted
    with pytest.raises(ConfigError, match="finer than the mesh"):
        bases_from_vertices(geo_blob, [0, 5, 9], radius)


def test_n_bases_above_the_vertex_count_is_refused(geo_blob):
    with pytest.raises(ConfigError, match="n_bases=1000000 is more than the mesh's 642 vertices"):
        bases_for_count(geo_blob, 10**6)


def test_n_bases_that_cannot_be_reached_warns(geo_blob):
    with pytest.warns(UserWarning, match=r"n_bases=600 asked, \d+ bases found .*the finest radius"):
        b = bases_for_count(geo_blob, 600)
    assert b.radius >= min_radius(geo_blob) and b.n < 600


@pytest.mark.parametrize(
    ("base_idx", "fragment"),
    [(np.array([1.7, 5.2, 9.9]), "dtype float64"), (np.array([[0, 5], [9, 20]]), "shape (2, 2)"),
     (np.array([True, False]), "dtype bool"), (np.array([0, -3, 5]), "base vertex -3 is out of range")],
    ids=["float", "2-d", "bool", "negative"],
)
def test_given_base_vertices_are_refused_not_truncated(geo_blob, base_idx, fragment):
    with pytest.raises(ConfigError) as info:
        bases_from_vertices(geo_blob, base_idx, RADIUS)
    assert fragment in str(info.value)
