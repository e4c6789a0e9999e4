"""The evaluation's report files from its records: summary.md (Table 1's columns per method and dataset), pairs.md
(one row per pair), princeton.csv and princeton.png (the Princeton protocol's curves, at the bases and densely).
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from .._files import atomic_write, json_safe
from .metrics import princeton_curve

__all__ = ["write_reports", "summary_markdown", "pairs_markdown"]


def write_reports(rows: list[dict], out: Path, title: str = "", *, skipped: dict | None = None,
                  jsonl: bool = True) -> None:
    """summary.md, pairs.md (one row per pair), princeton.csv and princeton.png from the records of
    `run_evaluation` (and pairs.jsonl with ``jsonl=True``); ``skipped``: ``{pair or mesh: reason}``."""
    out = Path(out)
    if jsonl:
        atomic_write(out / "pairs.jsonl", "".join(json.dumps(json_safe(r)) + "\n" for r in rows))
    atomic_write(out / "summary.md", summary_markdown(rows, title, skipped))
    atomic_write(out / "pairs.md", pairs_markdown(rows, title))
    if not rows:
        return
    methods = list(dict.fromkeys(r["method"] for r in rows))
    curves = {m: princeton_curve([e for r in rows if r["method"] == m for e in r.get("princeton_errors", [])])
              for m in methods}
    for m in methods:  # dense methods: the Princeton curve of every vertex, beside the one at the bases
        errs = [e for r in rows if r["method"] == m for e in r.get("dense_errors", [])]
        if errs:
            curves[f"{m} dense"] = princeton_curve(errs)
    methods = list(curves)
    t = next(iter(curves.values()))[0]
    lines = ["threshold_sqrt_area," + ",".join(f'"{m}"' for m in methods)]
    lines += [f"{t[i]:.3f}," + ",".join(f"{curves[m][1][i]:.4f}" for m in methods) for i in range(len(t))]
    atomic_write(out / "princeton.csv", "\n".join(lines) + "\n")
    _plot_princeton(curves, out / "princeton.png", title)


def _plot_princeton(curves, path: Path, title: str) -> None:
    # A bare Figure (no pyplot) draws with Agg and leaves the user's matplotlib backend alone.
    from matplotlib.figure import Figure

    fig = Figure(figsize=(6, 4.5))
    ax = fig.add_subplot()
    for m, (t, f) in curves.items():
        ax.plot(t, f, label=m, lw=1.5, ls="--" if m == "ground-truth map" else "-")
    ax.set_xlabel("geodesic error / sqrt(target area)")
    ax.set_ylabel("fraction of matches")
    ax.set_title(f"Princeton protocol (at the base vertices; 'dense': at every vertex)\n{title}", fontsize=9)
    ax.set_ylim(0, 1.01)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="lower right")
    fig.tight_layout()
    atomic_write(path, writer=lambda tmp: fig.savefig(tmp, dpi=120, format="png"))


def summary_markdown(rows: list[dict], title: str = "", skipped: dict | None = None) -> str:
    """Table 1's columns, averaged over pairs, one row per method (and per dataset when there are several)."""
    lines = [f"# Evaluation: {title}", "",
             "Units of r (patch radius). Initial = spectral embedding + Hungarian; after = after greedy. Floor = mean "
             "over all source bases of the distance from the true image to the nearest target base (the best any base "
             "map can reach; one number per pair, the same for every method). Confused: D_ground > 2r (whole-body "
             "confusion); mirror: of those, orientation < 0.5; flipped "
             "(with a symmetric ground truth): closer to the symmetric map than to the true one; symmetric-aware "
             "D_ground: the lower of the direct and the symmetric whole-map errors, averaged over the pairs that have "
             "a symmetric ground truth only. isojax (the default, tracked method) and dense peers map each source "
             "base to a target VERTEX, so they can go below the floor; their dense error is the Princeton error of "
             "every vertex's image (geodesic distance to the true image / sqrt(target area), 1000 sampled vertices a "
             "pair).", ""]
    header = ("| dataset | method | pairs | initial D_ground, v_ground* | initial D_iso, v_iso* | D_ground, v_ground* "
              "| D_iso, v_iso* | floor | sym-aware D_ground | confused (mirror) | flipped | dense error, within 0.05 "
              "| s/pair |")
    lines += [header, "|" + "---|" * (header.count("|") - 1)]
    datasets = list(dict.fromkeys(r.get("dataset", "") for r in rows))
    for ds in datasets:
        for m in dict.fromkeys(r["method"] for r in rows):
            sel = [r for r in rows if r["method"] == m and r.get("dataset", "") == ds]
            if not sel:
                continue

            def mean(key, sel=sel):
                vals = [r[key] for r in sel if key in r and r[key] is not None]
                return float(np.mean(vals)) if vals else float("nan")

            def cell(a, b, fmt="{:.3f}"):
                x, y = mean(a), mean(b)
                return "-" if math.isnan(x) else f"{fmt.format(x)}r, {fmt.format(y)}r"

            conf = [r for r in sel if r.get("confused")]
            mirror = [r for r in conf if (r.get("orientation") or 1.0) < 0.5]
            flipped = [r for r in sel if r.get("flipped")]
            has_sym = any("flipped" in r for r in sel)
            symaware = f"{mean('d_ground_symaware'):.3f}r" if has_sym else "-"
            n_flipped = f"{len(flipped)}/{len(sel)}" if has_sym else "-"
            dense = "-" if math.isnan(mean("dense_mean")) else \
                f"{mean('dense_mean'):.4f}, {100 * mean('dense_within_005'):.1f}%"
            lines.append(
                f"| {ds} | {m} | {len(sel)} | {cell('d_ground_initial', 'v_ground_max_initial')} | "
                f"{cell('d_iso_initial', 'v_iso_max_initial')} | {cell('d_ground', 'v_ground_max')} | "
                f"{cell('d_iso', 'v_iso_max')} | {mean('d_ground_floor'):.3f}r | {symaware} | "
                f"{len(conf)}/{len(sel)} ({len(mirror)}) | {n_flipped} | {dense} | {mean('seconds'):.2f} |"
            )
    flagged = [r for r in rows if r.get("ambiguous") is not None]
    if flagged:
        lines += ["", "## Flagged picks", "", "Pairs whose pick the default method flagged ambiguous (its map's "
                  "curvature disagreement at or above `TrackedOptions.ambiguity_threshold` times the shapes' own "
                  "spread: a possible symmetric flip), beside the confused ones (D_ground > 2r).", "",
                  "| dataset | method | pairs | flagged | confused | confused and flagged | right but flagged |",
                  "|---|---|---:|---:|---:|---:|---:|"]
        for key in dict.fromkeys((r.get("dataset", ""), r["method"]) for r in flagged):
            sel = [r for r in flagged if (r.get("dataset", ""), r["method"]) == key]
            conf = [r for r in sel if r.get("confused")]
            lines.append(f"| {key[0]} | {key[1]} | {len(sel)} | {sum(bool(r['ambiguous']) for r in sel)} | "
                         f"{len(conf)} | {sum(bool(r['ambiguous']) for r in conf)} | "
                         f"{sum(bool(r['ambiguous']) for r in sel if not r.get('confused'))} |")
    lines += ["", f"One row per pair: pairs.md ({len({r['pair'] for r in rows})} pairs)."]
    repairs = {(x["file"], x["found"], x["action"]): x for r in rows for x in r.get("repairs", [])}
    if repairs:
        lines += ["", f"## Repairs ({len(repairs)})", "", "What the loader repaired in the meshes (`isojax.load_mesh`; "
                  "vertex indices in each file's own order).", "", "| mesh | what was found | what isojax did |",
                  "|---|---|---|"]
        lines += [f"| {f} | {found.replace('|', '/')} | {action.replace('|', '/')} |"
                  for f, found, action in repairs]
    if skipped:
        lines += ["", f"## Skipped ({len(skipped)})", "", "| pair or mesh | reason |", "|---|---|"]
        lines += [f"| {k} | {v.replace('|', '/')} |" for k, v in skipped.items()]
    return "\n".join(lines) + "\n"


def pairs_markdown(rows: list[dict], title: str = "") -> str:
    """One row per pair: D_ground (and D_iso) of each method, units of r, in the order the pairs finished."""
    methods = list(dict.fromkeys(r["method"] for r in rows))
    by_pair: dict = {}
    for r in rows:
        by_pair.setdefault(r["pair"], {})[r["method"]] = r

    def cell(r):
        if r is None:
            return "-"
        dg, di = r.get("d_ground"), r.get("d_iso")
        flag = " (confused)" if r.get("confused") else ""
        return f"{dg:.3f}r, {di:.3f}r{flag}" if dg is not None and di is not None else "-"

    lines = [f"# Per pair: {title}", "", "D_ground, D_iso after greedy, units of r; confused: D_ground > 2r.", "",
             "| pair | floor | " + " | ".join(methods) + " |", "|" + "---|" * (len(methods) + 2)]
    for name, ms in by_pair.items():
        floor = next(iter(ms.values())).get("d_ground_floor")
        lines.append(f"| {name} | {'-' if floor is None else f'{floor:.3f}r'} | "
                     + " | ".join(cell(ms.get(m)) for m in methods) + " |")
    return "\n".join(lines) + "\n"
