"""MatchResult and its JSON report: a report read back and written again is the same file, digit for digit.

Reports hold distances in units of r while a `MatchResult` holds them normalised, and dividing ``y * r`` by r does not
give ``y`` back for every float: the round trip is checked over many generated results (random radii and distances),
not over one lucky value.
"""

from __future__ import annotations

import dataclasses
import json

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import isojax
from isojax._files import json_safe, json_text
from isojax.result import MatchResult, PaperDetails, TrackedDetails, in_units_of_r

radii = st.floats(min_value=1e-3, max_value=0.999, allow_nan=False)
distances = st.floats(min_value=0.0, max_value=3.0, allow_nan=False)


@st.composite
def results(draw) -> MatchResult:
    """A MatchResult of either method with arbitrary (normalised) distances."""
    tracked = draw(st.booleans())
    n = draw(st.integers(7, 12))
    m = draw(st.integers(7, 12))
    dist = lambda size: np.array(draw(st.lists(distances, min_size=size, max_size=size)))  # noqa: E731
    d = lambda: float(draw(distances))  # noqa: E731
    radius = draw(radii)
    perm = np.array(draw(st.lists(st.integers(-1, m - 1), min_size=n, max_size=n)), dtype=np.int64)
    base_idx_tgt = np.arange(m, dtype=np.int64) * 3
    truth = dict(ground_truth="identity", gt_extension_max=d(), d_ground=d(), v_ground_max=d(), confused=False,
                 d_ground_floor=d(), n_scored=int((perm >= 0).sum()), princeton_errors=dist(n).tolist())
    if tracked:
        truth.update(dense_mean=d(), dense_within_005=0.9)
        details = dict(tracked=TrackedDetails(
            hypotheses=[dict(pattern=i, signs=[1] * 6, sign_score=d(), d_iso_coarse=d(), d_iso_fine=d(),
                             orientation_fine=0.75, survived=i == 0, choice_score=0.0 if i == 0 else None)
                        for i in range(draw(st.integers(1, 3)))],
            choice=dict(winner=0, runner_up=-1, margin=0.0, scores={"0": 0.0}, terms={}, survivors=[0]),
            sign_scores=dist(64), exact_isometry=draw(st.booleans())))
        images = np.arange(n, dtype=np.int64) * 2
    else:
        truth.update(d_ground_initial=d(), v_ground_max_initial=d(), confused_initial=False)
        sweeps = draw(st.integers(0, 4))
        details = dict(paper=PaperDetails(
            perm=perm, perm_initial=perm[::-1].copy(), d_iso_initial=d(), v_iso_max_initial=d(),
            orientation_initial=0.5, d_iso_trace=dist(sweeps + 1), n_sweeps=sweeps, converged=True,
            signs=np.ones(6, np.float32), sign_scores=dist(64),
            candidates=[dict(pattern=i, signs=[1] * 6, sign_score=d(), d_iso_initial=d(), d_iso=d(),
                             orientation_initial=0.5, orientation=0.75) for i in range(draw(st.integers(1, 3)))],
            chosen=0))
        images = np.where(perm >= 0, base_idx_tgt[np.maximum(perm, 0)], -1)
    config = isojax.MatchConfig() if tracked else isojax.MatchConfig.paper(radius=0.1)
    return MatchResult(
        base_idx_src=np.arange(n, dtype=np.int64), base_idx_tgt=base_idx_tgt, images=images, radius=radius,
        d_iso=d(), v_iso_max=d(), orientation=0.75, dense_map=np.arange(20, dtype=np.int64) if tracked else None,
        ground_truth=truth, timings={"load": 0.25, "total": 1.5}, config=config,
        labels={"source": "a.off", "target": "b.off"}, **details)


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(results())
def test_a_report_read_back_writes_the_same_text(tmp_path_factory, result):
    path = tmp_path_factory.mktemp("report") / "out.json"
    dense = result.dense_map is not None
    text = json_text(result.to_dict(dense=dense))
    path.write_text(text)
    back = isojax.load_result(path)
    assert json_text(back.to_dict(dense=dense)) == text
    assert json_safe(back.to_dict(dense=dense)) == json.loads(text)
    # Read once more from the rewritten text: still the same (the second generation is as exact as the first).
    path.write_text(json_text(back.to_dict(dense=dense)))
    assert json_text(isojax.load_result(path).to_dict(dense=dense)) == text


def test_the_round_trip_is_exact_where_plain_division_is_not():
    # A value whose plain round trip (read y, store y * r, write (y * r) / r) loses its last digit.
    r, y = 0.1, 0.7103564027134656
    assert (y * r) / r != y
    d = in_units_of_r({"d_ground": y * r}, r, read={"d_ground": y})
    assert d["d_ground"] == y
    # A value changed after reading is converted afresh, not replaced by the stale one.
    assert in_units_of_r({"d_ground": 0.05}, r, read={"d_ground": y})["d_ground"] == 0.05 / r


def test_a_changed_result_reports_its_new_values(tmp_path):
    r = MatchResult(base_idx_src=np.arange(8), base_idx_tgt=np.arange(8), images=np.arange(8), radius=0.1,
                    d_iso=0.07103564027134656, v_iso_max=0.2, orientation=0.5, dense_map=None, ground_truth=None,
                    timings={}, config=isojax.MatchConfig.paper())
    path = tmp_path / "r.json"
    path.write_text(json_text(r.to_dict()))
    back = isojax.load_result(path)
    changed = dataclasses.replace(back, d_iso=0.02)
    assert changed.to_dict()["d_iso"] == 0.02 / 0.1


def test_every_field_means_the_same_for_both_methods(tmp_path):
    # The core is filled for both methods, with nothing in the other method's details.
    from isojax.demo import make_demo_pair

    p = make_demo_pair(resolution=40)
    src, tgt = (p.source_vertices, p.faces), (p.target_vertices, p.faces)
    for config in (isojax.MatchConfig(), isojax.MatchConfig.paper()):
        r = isojax.match(src, tgt, config, ground_truth="identity")
        assert r.method == config.method and (r.paper is None) == (config.method == "tracked")
        assert (r.tracked is None) == (config.method == "paper")
        assert len(r.images) == len(r.base_idx_src) and r.D_tgt.shape == (len(r.base_idx_tgt),) * 2
        assert np.isfinite([r.d_iso, r.v_iso_max, r.orientation]).all()
        if r.paper is not None:  # the paper maps bases to bases
            np.testing.assert_array_equal(r.images, r.base_idx_tgt[r.paper.perm])
        else:  # the tracked method maps them to vertices, those of its dense map
            np.testing.assert_array_equal(r.images, r.dense_map[r.base_idx_src])
        d = r.to_dict()
        assert ("paper" in d) == (r.paper is not None) and ("tracked" in d) == (r.tracked is not None)
        path = tmp_path / f"{config.method}.json"
        path.write_text(json_text(d))
        assert json_text(isojax.load_result(path).to_dict()) == path.read_text()


def test_a_report_reproduces_its_map(tmp_path, demo48, demo48_tracked):
    # Everything that changes a map is in the report's config: matching again with it gives the same map.
    path = tmp_path / "out.json"
    path.write_text(json_text(demo48_tracked.to_dict()))
    config = isojax.load_result(path).config
    assert config == demo48_tracked.config and config.tracked == isojax.TrackedOptions()
    again = isojax.match(demo48[0], demo48[1], config)
    np.testing.assert_array_equal(again.dense_map, demo48_tracked.dense_map)
    paper = isojax.match(demo48[0], demo48[1], isojax.MatchConfig.paper(seed=3, flips="orientation"))
    path.write_text(json_text(paper.to_dict()))
    again = isojax.match(demo48[0], demo48[1], isojax.load_result(path).config)
    np.testing.assert_array_equal(again.images, paper.images)
    np.testing.assert_array_equal(again.paper.perm, paper.paper.perm)
