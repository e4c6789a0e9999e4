"""Tests of isojax.config: the paper's defaults, and the one validation path that checks every field's type,
finiteness and range (each rule shown to fire), normalising what it accepts."""

from __future__ import annotations

import dataclasses
import json

import jax.numpy as jnp
import numpy as np
import pytest

from isojax import ConfigError, MatchConfig, TrackedOptions
from isojax.config import _RULES, _TRACKED_RULES, ChoiceWeights, Seeds

NAN, INF = float("nan"), float("inf")

# field -> values that must be refused: wrong types (strings, floats for ints, bools for numbers), non-finite numbers,
# values out of range.
BAD = {
    "method": ["Paper", None, 1, "tracked "],
    "tracked": ["fast", 1, None, {"survivors": 0}, {"no_such_option": 1}, ChoiceWeights()],
    "radius": ["0.1", None, True, [0.1], NAN, INF, 0.0, 1.0, -0.1, 1.5],
    "n_bases": [2, 0, -5, 40.0, "40", True],
    "sampling": ["poisson", None, 0, "RANDOM"],
    "seed": [-1, 1.5, 0.0, "0", None, True],
    "k": [0, 1, 13, 6.0, "6", None, False],
    "sigma": [0.0, -1.0, 1e-9, 1e-300, 1e6, NAN, INF, "1"],
    "assignment_cost": ["l1", None],
    "curvature_weights": [(0.5,), (0.5, 0.5, 0.5), "ab", (NAN, 0.5), (0.5, INF), (-1.0, 1.0), ("a", "b"), (0.0, 0.0),
                          0.5, None],
    "assignment_solver": ["hungarian"],
    "greedy": ["on", True],
    "moves": ["both"],
    "flips": ["none"],
    "flip_candidates": [0, -1, 2.0, "4"],
    "neighbor_factor": [1.0, 0.5, NAN, INF, "2"],
    "max_neighbors": [0, 2.5, "24"],
    "max_ties": [0, 8.0],
    "max_sweeps": [0, 10**9, 20.0],
    "tol": [-1e-7, NAN, INF, "0"],
    "sign_chunk": [0, 8.0],
    "largest_component": ["no", "yes", 1, 0, None],
    "allow_nonmanifold": ["False", 1],
    "strict": ["yes", 0, None],
    "soft": ["on", True, None, "Refine"],
}


# TrackedOptions field -> values that must be refused.
BAD_TRACKED = {
    "hypotheses": [0, 2.5, "16", True, None],
    "survivors": [0, 1.0, None, -2],
    "refine_rounds": [-1, 11, 1.5, "2"],
    "fine_factor": [0.0, 1.0, NAN, "0.5"],
    "min_fine_bases": [2, 7.0],
    "min_orientation": [-0.1, 1.5, NAN],
    "same_factor": [-1.0, INF],
    "refine_scale": [0.0, -1.0, NAN],
    "refine_candidates": [0, 2.5],
    "trilateration_k": [0, 1.5],
    "trilateration_eps": [0.0, INF],
    "candidate_factor": [0.0, "1"],
    "n_eigenpairs": [1, 80.0],
    "choice_eigenpairs": [1, 80.0, "80"],
    "zoomout": [(10, 80), (80, 10, 5), (0, 80, 5), (10, 80, 0), "10,80,5", (10.5, 80, 5)],
    "zoomout_neighbors": [0, 1.5],
    "zoomout_reference": [0, 2.5, "5000", INF],
    "winner_reference": [0, 2.5, "5000", INF],
    "winner_neighbors": [0, 2.5, "256", None],
    "zoomout_subsample": [0, None],
    "spectral_k": [0, 40.0],
    "rigidity_radius": [0.0, NAN],
    "probes": [0, "2000"],
    "wks_energies": [1, 32.0],
    "weights": [{"spectral_residual": -1.0}, {"colour": 1.0}, "equal", {"spectral_residual": NAN},
                dict.fromkeys(ChoiceWeights().as_dict(), 0.0)],
    "cloud_weights": [{"curvature_median": -4.0}, {"colour": 1.0}, dict.fromkeys(ChoiceWeights().as_dict(), 0.0)],
    "cloud_survivors": [0, 8.0, None],
    "cloud_survivor_ratio": [0.9, NAN, "1.1", INF],
    "ambiguity_threshold": [-1.0, NAN, "1.1"],
    "ambiguity_repick": ["yes", 1],
    "zoomout_top": [0, 1.5, None],
    "zoomout_gap": [-0.1, "0.9", float("nan")],
    "zoomout_all": ["yes", 1],
    "zoomout_spread": ["yes", 1],
    "exact_isometry": ["yes", 1],
    "exact_tol": [-1e-5, NAN],
}


def test_every_field_has_a_rule_and_a_negative_test():
    names = {f.name for f in dataclasses.fields(MatchConfig)}
    assert set(_RULES) == names
    assert set(BAD) == names
    tracked = {f.name for f in dataclasses.fields(TrackedOptions)}
    assert set(_TRACKED_RULES) == tracked and set(BAD_TRACKED) == tracked


@pytest.mark.parametrize(("field", "value"), [(f, v) for f, vs in BAD_TRACKED.items() for v in vs],
                         ids=[f"{f}={v!r}" for f, vs in BAD_TRACKED.items() for v in vs])
def test_bad_tracked_options_are_refused_in_one_line_naming_the_option(field, value):
    with pytest.raises(ConfigError) as info:
        TrackedOptions(**{field: value})
    msg = str(info.value)
    assert msg.startswith(("tracked.", "weights")), msg
    assert "\n" not in msg and ": " in msg, msg
    # ... and the same through MatchConfig, from a dict as a report stores it.
    with pytest.raises(ConfigError):
        MatchConfig(tracked={field: value})


def test_a_config_round_trips_through_its_report_form():
    c = MatchConfig(radius=0.12, seed=3, tracked=TrackedOptions(survivors=2, zoomout=(10, 60, 10),
                                                                weights=ChoiceWeights(wks=0.0)))
    d = json.loads(json.dumps(c.to_dict()))
    assert d["tracked"]["survivors"] == 2 and d["tracked"]["weights"]["wks"] == 0.0
    assert MatchConfig.from_dict(d) == c and hash(MatchConfig.from_dict(d)) == hash(c)
    p = MatchConfig.paper(flips="orientation", curvature_weights=(0.25, 0.75))
    assert MatchConfig.from_dict(json.loads(json.dumps(p.to_dict()))) == p


def test_seeds_and_kernel_options_come_from_one_place():
    c = MatchConfig(seed=5)
    assert c.seeds == Seeds(source=5, target=6, fine_source=105, fine_target=106, subsample=5, probes=12)
    assert c.spectral_options().k == 6 and c.spectral_options(n_candidates=16).n_candidates == 16
    assert c.greedy_options()._asdict() == dict(tol=c.tol, mode=c.greedy, moves=c.moves, max_sweeps=c.max_sweeps,
                                                max_neighbors=c.max_neighbors, max_ties=c.max_ties)
    assert MatchConfig(k=2).n_hypotheses == 4  # at most the 2^k sign patterns


def test_the_papers_method_refuses_tracked_options():
    with pytest.raises(ConfigError, match="options of the tracked method"):
        MatchConfig.paper(tracked=TrackedOptions(survivors=2))


def test_the_default_is_the_tracked_method_and_the_preset_the_papers():
    c = MatchConfig()
    assert c.method == "tracked" and (c.tracked.hypotheses, c.tracked.survivors, c.tracked.refine_rounds) == (16, 4, 2)
    p = MatchConfig.paper()
    assert (p.method, p.radius, p.k, p.sigma, p.assignment_cost, p.greedy, p.moves, p.flips) == \
        ("paper", 0.1, 6, 1.0, "l2", "sequential", "paper", "paper")
    assert p == c.replace(method="paper") and MatchConfig.paper(radius=0.05).radius == 0.05


@pytest.mark.parametrize(("field", "value"), [(f, v) for f, vs in BAD.items() for v in vs],
                         ids=[f"{f}={v!r}" for f, vs in BAD.items() for v in vs])
def test_bad_values_are_refused_in_one_line_naming_the_field(field, value):
    with pytest.raises(ConfigError) as info:
        MatchConfig(**{field: value})
    msg = str(info.value)
    assert msg.startswith((f"{field}=", f"{field}.")), msg
    assert "\n" not in msg and ": " in msg, msg


def test_k_1_is_refused_with_a_message_about_k():
    with pytest.raises(ConfigError) as info:
        MatchConfig(k=1)
    msg = str(info.value)
    assert msg.startswith("k=1: must be in 2..12") and "flip_candidates" not in msg


def test_flip_candidates_at_most_2_to_the_k():
    assert MatchConfig.paper(k=2, flips="orientation").flip_candidates == 4  # the default fits every allowed k
    with pytest.raises(ConfigError, match=r"flip_candidates=5: must be at most 2\^k = 4 \(k=2\)"):
        MatchConfig.paper(k=2, flip_candidates=5)
    assert MatchConfig(k=2).tracked.hypotheses == 16  # the tracked method builds min(16, 2^k) hypotheses


def test_values_are_normalised_to_python_types():
    c = MatchConfig(radius=np.float32(0.25), k=np.int64(5), seed=np.uint8(3), sigma=jnp.float32(0.5), n_bases=40,
                    curvature_weights=[np.float64(0.25), 1], largest_component=np.bool_(True), max_sweeps=jnp.int32(7))
    assert type(c.radius) is float and c.radius == pytest.approx(0.25)
    assert type(c.k) is int and c.k == 5 and type(c.seed) is int and type(c.max_sweeps) is int
    assert type(c.sigma) is float and c.curvature_weights == (0.25, 1.0)
    assert c.largest_component is True
    json.dumps(dataclasses.asdict(c))  # what the report stores
    assert hash(c) == hash(MatchConfig(radius=0.25, k=5, seed=3, sigma=0.5, n_bases=40, curvature_weights=(0.25, 1.0),
                                       largest_component=True, max_sweeps=7))


def test_replace_validates_again():
    with pytest.raises(ConfigError, match="seed=-3"):
        MatchConfig().replace(seed=-3)


def test_a_new_field_without_a_rule_is_caught():
    @dataclasses.dataclass(frozen=True)
    class Extended(MatchConfig):
        extra: int = 1

    with pytest.raises(TypeError, match="extra"):
        Extended()


def test_target_counts_cover_the_same_part_of_the_surface():
    from isojax import TrackedOptions

    t = TrackedOptions()
    # a count of target vertices follows the target's resolution against the source's
    assert t.target_count(512, 5000, 5000) == 512 and t.target_count(512, 10000, 5000) == 1024
    assert t.target_count(128, 3000, 5000) == 80 and t.target_count(128, 60, 5000) == 8
    # ZoomOut's neighbourhoods: by default as the other counts; given at a reference resolution, coarser sources keep
    # the count and finer ones grow it
    assert t.zoomout_neighbor_count(15830, 15830) == t.zoomout_neighbor_count(5000, 5000) == 128
    assert t.zoomout_neighbor_count(20000, 5000) == 512 and t.zoomout_neighbor_count(5000, 20000) == 32
    r = t.replace(zoomout_reference=5000)
    assert r.zoomout_neighbor_count(5000, 5000) == r.zoomout_neighbor_count(3600, 3600) == 128
    assert r.zoomout_neighbor_count(20000, 5000) == 512 and r.zoomout_neighbor_count(3000, 5000) == 80
    assert r.zoomout_neighbor_count(15830, 15830) == 408 and r.zoomout_neighbor_count(27894, 27894) == 712
    assert r.zoomout_neighbor_count(5000, 20000) == 128  # a fine source against a coarse target: as at 5K
    assert t.zoomout_neighbor_count(100, 100) == 100  # never more than the target has
    # the winner's second ZoomOut: grown as zoomout_reference grows them, never below the choice's neighbourhoods
    w = t.replace(winner_reference=5000, winner_neighbors=128)
    off = w.replace(winner_reference=None)
    assert w.winner_neighbor_count(15830, 15830) == 408 and w.winner_neighbor_count(5000, 5000) == 128
    assert w.winner_neighbor_count(5000, 20000) == 128 and off.winner_neighbor_count(5000, 20000) == 32
    assert off.winner_neighbor_count(15830, 15830) == 128
    # a count of its own: at least winner_neighbors at the source's resolution, scaled as the other target counts
    c = w.replace(winner_neighbors=256)
    assert c.winner_neighbor_count(5000, 5000) == 256 and c.winner_neighbor_count(10000, 5000) == 512
    assert c.winner_neighbor_count(15830, 15830) == 408 and c.winner_neighbor_count(8431, 8431) == 256
    assert r.replace(winner_reference=10000).winner_neighbor_count(15830, 15830) == 408
