"""What ``isojax match`` and ``isojax demo`` print: a few human-readable lines from a report (`format_summary`)."""

from __future__ import annotations

import math

__all__ = ["format_summary"]

_FLIP_NOTE = "the map reverses orientation: likely a left/right symmetric flip"


def _f(x) -> str:
    return "n/a" if x is None or not math.isfinite(x) else f"{x:.3f}"


def _pct(x) -> str:
    return "n/a" if x is None or not math.isfinite(x) else f"{100 * x:.0f}%"


def format_summary(d: dict, header: str | None = None) -> str:
    """A few human-readable lines from a `MatchResult.to_dict` dictionary (what ``isojax match`` prints)."""
    lines = [header] if header else []
    lines += _tracked_summary(d) if d["method"] == "tracked" else _paper_summary(d)
    t = d["timings"]
    stages = sorted(((v, k) for k, v in t.items() if k not in ("total", "compile")), reverse=True)[:3]
    total = t.get("total", sum(t.values()))
    compiled = f", of which compiling {t['compile']:.2f} s" if t.get("compile", 0) >= 0.005 else ""
    lines.append(f"time: {total:.2f} s total{compiled}; " + ", ".join(f"{k} {v:.2f} s" for v, k in stages))
    return "\n".join(lines)


def _paper_summary(d: dict) -> list[str]:
    p = d["paper"]
    lines = [f"bases: {d['n_source_bases']} on the source, {d['n_target_bases']} on the target, patch radius r = "
             f"{d['radius']:.4g} of the maximum geodesic distance",
             "distances below are in units of r = patch radius (0 = perfect; 1 = off by one patch radius)"]
    if d["config"]["greedy"] == "off":
        how = "greedy off"
    else:
        sweeps = f"{p['n_sweeps']} sweep{'s' if p['n_sweeps'] != 1 else ''}"
        how = f"{d['config']['greedy']} greedy, {sweeps}, " + ("converged" if p["converged"] else "not converged")
    lines.append(f"  D_iso   (mean isometric distortion, Eq. 1)  {_f(p['d_iso_initial'])} -> {_f(d['d_iso'])}"
                 f" after greedy ({how})")
    lines.append(f"  v_iso*  (worst base distortion, Eq. 2)      {_f(p['v_iso_max_initial'])} -> {_f(d['v_iso_max'])}")
    if d["unmatched_source"]:
        lines.append(f"  {len(d['unmatched_source'])} source bases left unmatched (more source than target bases)")
    if p.get("n_shared_targets"):
        lines.append(f"  {p['n_shared_targets']} target bases are each matched by two or more source bases (the "
                     "paper's moves allow it; --moves swap keeps the map one-to-one)")
    o0, o = p["orientation_initial"], d["orientation"]
    lines.append(f"orientation: {_pct(o0)} -> {_pct(o)} of neighboring base triples keep their orientation")
    if o is not None and math.isfinite(o) and o < 0.5:
        lines.append(f"  note: {_FLIP_NOTE}")
    if "d_ground" in d:
        scored = f", {d['n_scored']} bases scored" if "n_scored" in d else ""
        lines.append(
            f"ground truth ({d['ground_truth']}{scored}): distance from each match to the true image, in units of r"
        )
        lines.append(f"  D_ground  (mean, Eq. 3)   {_f(d['d_ground_initial'])} -> {_f(d['d_ground'])}"
                     + ("  (a whole-body confusion: above 2 r)" if d.get("confused") else ""))
        lines.append(f"  v_ground* (worst, Eq. 4)  {_f(d['v_ground_max_initial'])} -> {_f(d['v_ground_max'])}")
        lines.append(f"  floor                     {_f(d['d_ground_floor'])}  (true image to its nearest target "
                     "base: the best any base map can reach)")
        if d.get("gt_extension_max", 0.0) > 0:
            lines.append(f"  (a partial map: true images of unlisted bases come from listed vertices up to "
                         f"{_f(d['gt_extension_max'])} r away)")
    return lines


def _tracked_summary(d: dict) -> list[str]:
    tr = d["tracked"]
    c = tr["choice"]
    n_h, n_s = len(tr["hypotheses"]), len(c["survivors"])
    cont = c.get("contenders", c["survivors"])
    winner = tr["hypotheses"][c["winner"]]
    lines = [f"bases: {d['n_source_bases']} on the source, each mapped to a target vertex; patch radius r = "
             f"{d['radius']:.4g} of the maximum geodesic distance",
             "distances below are in units of r = patch radius (0 = perfect; 1 = off by one patch radius)",
             f"hypotheses: {n_h} candidate maps tracked from r to r/2, {n_s} kept after the orientation check"
             + (f", the best {len(cont)} of them (on their trilaterated maps) finished by ZoomOut" if len(cont) < n_s
               else "")
             + f"; hypothesis {c['winner']} chosen at the dense level"
             + (f" over {c['runner_up']} by a margin of {c['margin']:.3f}" if c["runner_up"] >= 0 else ""),
             f"  D_iso   (mean isometric distortion, Eq. 1)  {_f(winner['d_iso_coarse'])} -> {_f(d['d_iso'])} (the "
             "winner base to base at r -> its images at the refined vertices)",
             f"  orientation: {_pct(d['orientation'])} of neighboring base triples keep their orientation",
             "dense map: every source vertex has a target vertex (--dense writes it, --export colours it)"]
    if tr["exact_isometry"]:
        lines.append("  an exact isometry (a relabelled copy): the map was snapped to it")
    if d.get("orientation") is not None and math.isfinite(d["orientation"]) and d["orientation"] < 0.5:
        lines.append(f"  note: {_FLIP_NOTE}")
    if "d_ground" in d:
        lines.append(f"ground truth ({d['ground_truth']}, {d.get('n_scored', '?')} bases scored): distance from each "
                     "image to the true image, in units of r")
        lines.append(f"  D_ground  (mean, Eq. 3)   {_f(d['d_ground'])}"
                     + ("  (a whole-body confusion: above 2 r)" if d.get("confused") else ""))
        lines.append(f"  v_ground* (worst, Eq. 4)  {_f(d['v_ground_max'])}")
        lines.append(f"  floor of a base map       {_f(d['d_ground_floor'])}  (true image to its nearest target "
                     "base; vertex-level images go below it)")
        if "dense_mean" in d:
            lines.append(f"  dense map: mean error {d['dense_mean']:.4f} sqrt(area), {_pct(d['dense_within_005'])} "
                         "of vertices within 0.05 (Princeton protocol)")
    return lines
