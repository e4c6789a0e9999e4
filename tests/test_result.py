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
from isojax.result import MatchResult, in_units_of_r

radii = st.floats(min_value=1e-3, max_value=0.999, allow_nan=False)
distances = st.floats(min_value=0.0, max_value=3.0, allow_nan=False)


@st.composite
def results(draw) -> MatchResult:
    """A MatchResult of either method with arbitrary (normalised) distances."""
    tracked = draw(st.booleans())
    n = draw(st.integers(7, 12))
    m = draw(st.integers(7, 12))
    dist = lambda size: np.array(draw(st.lists(distances, min_size=size, max_size=size)))  # noqa: E731
    radius = draw(radii)
    perm = np.array(draw(st.lists(st.integers(-1, m - 1), min_size=n, max_size=n)), dtype=np.int64)
    sweeps = draw(st.integers(0, 4))
    candidates = [dict(pattern=i, signs=[1] * 6, score=float(draw(distances)), d_iso_initial=float(draw(distances)),
                       d_iso=float(draw(distances)), orientation_initial=0.5, orientation=0.75)
                  for i in range(draw(st.integers(1, 3)))]
    truth = dict(ground_truth="identity", gt_extension_max=float(draw(distances)), d_ground=float(draw(distances)),
                 d_ground_initial=float(draw(distances)), v_ground_max=float(draw(distances)),
                 d_ground_floor=float(draw(distances)), confused=False, n_scored=int((perm >= 0).sum()),
                 princeton_errors=dist(n).tolist())
    if tracked:
        truth.update(dense_mean=float(draw(distances)), dense_within_005=0.9)
    config = isojax.MatchConfig() if tracked else isojax.MatchConfig.paper(radius=0.1)
    return MatchResult(
        base_idx_src=np.arange(n, dtype=np.int64), base_idx_tgt=np.arange(m, dtype=np.int64) * 3, perm=perm,
        perm_initial=perm[::-1].copy(), radius=radius, d_iso_initial=float(draw(distances)),
        d_iso=float(draw(distances)), v_iso_max_initial=float(draw(distances)), v_iso_max=float(draw(distances)),
        d_iso_trace=dist(sweeps + 1), n_sweeps=sweeps, converged=True, signs=np.ones(6, np.float32),
        sign_scores=dist(64), orientation_initial=0.5, orientation=0.75, candidates=candidates, chosen=0,
        ground_truth=truth, timings={"load": 0.25, "total": 1.5}, D_src=None, D_tgt=None, config=config,
        dense_map=np.arange(20, dtype=np.int64) if tracked else None,
        choice=dict(winner=0, runner_up=-1, margin=0.0, scores={"0": 0.0}, terms={}, survivors=[0]) if tracked
        else None,
        labels={"source": "a.off", "target": "b.off"})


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
    rng = np.random.default_rng(0)
    r = MatchResult(
        base_idx_src=np.arange(8), base_idx_tgt=np.arange(8), perm=np.arange(8), perm_initial=np.arange(8),
        radius=0.1, d_iso_initial=0.07103564027134656, d_iso=0.01, v_iso_max_initial=0.2, v_iso_max=0.1,
        d_iso_trace=rng.random(3), n_sweeps=2, converged=True, signs=np.ones(6, np.float32), sign_scores=rng.random(64),
        orientation_initial=0.5, orientation=0.5, candidates=[], chosen=0, ground_truth=None, timings={}, D_src=None,
        D_tgt=None, config=isojax.MatchConfig.paper())
    path = tmp_path / "r.json"
    path.write_text(json_text(r.to_dict()))
    back = isojax.load_result(path)
    changed = dataclasses.replace(back, d_iso=0.02)
    assert changed.to_dict()["d_iso"] == 0.02 / 0.1
