"""Soft isometry against the paper's greedy and Gromov-Wasserstein peers, all on the SAME base distance matrices.

For each pose pair (honest protocol: the target shuffled and moved, bases sampled on each shape on its own, r = 0.1),
`isojax.match` gives the base distances D_src, D_tgt and the ground-truth distances. On those matrices:

  greedy        the paper: spectral cost, Hungarian, greedy (isojax's kernels; checked equal to match's map)
  soft-l1       soft_match, L1 loss, from the spectral cost, rounded      (+greedy: polished by the greedy;
                "uniform start": from the product coupling, as the GW peers start)
  soft-l2       the same with the squared loss                           (+greedy)
  soft-charb    Charbonnier loss (width 0.02), soft-thr: threshold surrogate (width 0.02, 64 thresholds)
  pot-egw       POT entropic GW (square loss, epsilon 1e-2), pot-gw: POT exact GW; ott-gw: OTT-JAX entropic GW

Reported per method: hard D_iso of the map and D_ground (units of r), confusions (D_ground > 2r: a whole-body flip),
how often its D_iso is at most the greedy's, and the warm time per pair (compiled once per padded size first).
Then 64 pairs in one vmapped `soft_match` call against a loop of single calls, and the time of one loss-tensor
product (the solver's work per outer step) against the number of bases.

    python benchmarks/bench_soft.py [--limit N] [--vmap-pairs 64] [--out FILE.jsonl] [--no-products]
    python benchmarks/bench_soft.py --limit 0          # the loss-product timing table alone
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import DATA, command_line, machine_line  # noqa: E402

import isojax  # noqa: E402
from isojax.eval.groundtruth import identity_map, truth_distances  # noqa: E402
from isojax.eval.peers import ott_gromov_wasserstein, run_peer  # noqa: E402
from isojax.eval.protocol import shuffle_and_move  # noqa: E402
from isojax.soft import soft_match, spectral_cost, tensor_product  # noqa: E402
from isojax.stages.assignment import linear_assignment  # noqa: E402
from isojax.stages.greedy import greedy  # noqa: E402

BUCKET = 16
SOFT = {
    "soft-l1": dict(loss="l1"),
    "soft-l1 uniform start": dict(loss="l1", start=None),
    "soft-l1+greedy": dict(loss="l1", polish=True),
    "soft-l2": dict(loss="l2"),
    "soft-l2+greedy": dict(loss="l2", polish=True),
    "soft-charb": dict(loss="charbonnier", width=0.02),
    "soft-thr": dict(loss="thresholds", width=0.02, n_thresholds=64),
}


def pose_pairs() -> list[tuple[str, Path, Path]]:
    """Same-connectivity pose pairs (identity ground truth): within each sequence the first frame against each later
    one and each frame against the next; TOSCA classes: the first pose against the others."""
    seqs = {"jump": ("1", "40", "80", "120", "160", "200"),
            "dance_geomvideo": ("1", "25", "50", "75", "100", "125", "150", "175", "200"),
            "vlasic_crane": tuple(f"mesh_{i:04d}" for i in range(0, 161, 20)),
            "vlasic_samba": tuple(f"mesh_{i:04d}" for i in range(0, 161, 20))}
    out = []
    for seq, names in seqs.items():
        f = [DATA / seq / f"{x}.obj" for x in names]
        out += [(seq, f[0], g) for g in f[1:]] + [(seq, a, b) for a, b in zip(f[1:-1], f[2:], strict=True)]
    for cls, ids in {"cat": (0, 1, 2, 3), "dog": (0, 1, 2, 3, 5), "wolf": (0, 1, 2), "centaur": (0, 1, 2, 5),
                     "horse": (0, 7, 10, 14)}.items():
        f = [DATA / "tosca_hires" / f"{cls}{i}.off" for i in ids]
        out += [("tosca_hires", f[0], g) for g in f[1:]]
    return out


def padded(result):
    return tuple(jnp.asarray(x) for x in isojax.pad_pair(result.D_src, result.D_tgt)[:4])


def paper_greedy(result):
    """The paper's method on the result's own matrices with isojax's public kernels."""
    Ds, Dt, ms, mt = padded(result)
    C = spectral_cost(Ds, Dt, ms, mt)
    p0 = linear_assignment(np.asarray(C), np.asarray(ms), np.asarray(mt))
    g = greedy(Ds, Dt, jnp.asarray(p0, jnp.int32), ms, mt, neighbor_cutoff=result.config.neighbor_cutoff(result.radius))
    return np.asarray(g.perm)[: len(result.D_src)]


def soft(result, start="spectral", **options):
    """`soft_match` on the result's padded matrices from the spectral cost (or ``start=None``: the product
    coupling, as the GW peers start)."""
    Ds, Dt, ms, mt = padded(result)
    init = spectral_cost(Ds, Dt, ms, mt) if start == "spectral" else None
    out = soft_match(Ds, Dt, ms, mt, init, neighbor_cutoff=result.config.neighbor_cutoff(result.radius), **options)
    return out._replace(perm=out.perm[: len(result.D_src)])


def timed(fn, *args, **kw):
    jax.block_until_ready(fn(*args, **kw))  # compile (or fill caches) first: warm times only
    t = time.perf_counter()
    out = jax.block_until_ready(fn(*args, **kw))
    return out, time.perf_counter() - t


def scores(perm, result, G):
    perm = np.asarray(perm)
    r = result.radius
    Ds, Dt = jnp.asarray(result.D_src), jnp.asarray(result.D_tgt)
    ok = perm >= 0
    return dict(d_iso=float(isojax.d_iso(Ds, Dt, jnp.asarray(perm))) / r,
                d_ground=float(G[np.flatnonzero(ok), perm[ok]].mean()) / r)


def run_pair(k, ds, a, b, peers):
    src = isojax.MeshGeodesics(isojax.load_mesh(a))
    moved = shuffle_and_move(b, seed=1000 + k)
    tgt = isojax.MeshGeodesics(moved.mesh)
    gt = moved.carry(identity_map(src.n_vertices))
    result = isojax.match(src, tgt, isojax.MatchConfig.paper(seed=k))
    G = truth_distances(gt, src, tgt, src.mesh.from_file_index(result.base_idx_src),
                        tgt.mesh.from_file_index(result.base_idx_tgt))[0]
    base = dict(dataset=ds, source=a.name, target=b.name, n=len(result.D_src), m=len(result.D_tgt))
    rows = []
    perm, t = timed(paper_greedy, result)
    if not np.array_equal(perm, result.paper.perm):
        print(f"warning: greedy on the matrices differs from match's map on {a.name}->{b.name}", file=sys.stderr)
    rows.append(dict(base, method="greedy", time=t, **scores(perm, result, G)))
    for name, opts in SOFT.items():
        out, t = timed(soft, result, **opts)
        rows.append(dict(base, method=name, time=t, **scores(out.perm, result, G),
                         d_iso_rounded=float(out.d_iso_rounded) / result.radius))
    for name in peers:
        if name == "ott-gw":
            ott_gromov_wasserstein(result.D_src, result.D_tgt)  # compile for this pair's sizes first
            p = ott_gromov_wasserstein(result.D_src, result.D_tgt)
            perm, t = p.perm, p.seconds
        else:
            p = run_peer({"pot-egw": "entropic-gw", "pot-gw": "gw"}[name], D_src=result.D_src,
                         D_tgt=result.D_tgt)
            perm, t = p.perm, p.seconds
        rows.append(dict(base, method=name, time=t, **scores(perm, result, G)))
    return result, rows


def summary(rows) -> str:
    greedy = {(r["source"], r["target"], r["dataset"]): r for r in rows if r["method"] == "greedy"}
    lines = ["| method | pairs | D_iso | D_iso <= greedy | D_ground | confused | D_ground, not confused "
             "| time / pair |", "|---|---:|---:|---:|---:|---:|---:|---:|"]
    for method in dict.fromkeys(r["method"] for r in rows):
        sel = [r for r in rows if r["method"] == method]
        d = np.array([r["d_iso"] for r in sel])
        g = np.array([r["d_ground"] for r in sel])
        se = d.std(ddof=1) / np.sqrt(len(d)) if len(d) > 1 else 0.0
        seg = g.std(ddof=1) / np.sqrt(len(g)) if len(g) > 1 else 0.0
        wins = np.mean([r["d_iso"] <= greedy[(r["source"], r["target"], r["dataset"])]["d_iso"] + 1e-6 for r in sel])
        lines.append(f"| {method} | {len(sel)} | {d.mean():.3f}r +- {se:.3f} | {wins:.0%} | {g.mean():.2f}r +- "
                     f"{seg:.2f} | {sum(g > 2.0)}/{len(sel)} | "
                     f"{f'{g[g <= 2.0].mean():.2f}r' if np.any(g <= 2.0) else '-'} | "
                     f"{1e3 * np.median([r['time'] for r in sel]):.0f} ms |")
    return "\n".join(lines)


def vmap_timing(results, n_pairs: int) -> str:
    """One vmapped soft_match over ``n_pairs`` padded pairs against a loop of single calls on the same arrays."""
    results = (results * (-(-n_pairs // len(results))))[:n_pairs]  # reuse pairs when there are fewer
    size = -(-max(max(len(r.D_src), len(r.D_tgt)) for r in results) // BUCKET) * BUCKET
    dt = jax.dtypes.canonicalize_dtype(np.float64)
    Ds, Dt, ms, mt = (np.zeros((n_pairs, size, size)), np.zeros((n_pairs, size, size)),
                      np.zeros((n_pairs, size), bool), np.zeros((n_pairs, size), bool))
    for i, r in enumerate(results):
        n, m = len(r.D_src), len(r.D_tgt)
        Ds[i, :n, :n], Dt[i, :m, :m], ms[i, :n], mt[i, :m] = r.D_src, r.D_tgt, True, True
    Ds, Dt, ms, mt = jnp.asarray(Ds, dt), jnp.asarray(Dt, dt), jnp.asarray(ms), jnp.asarray(mt)
    lines = [f"{n_pairs} pairs padded to {size} bases, {machine_line()}:", "",
             "| loss | loop of single calls | one vmapped call | speed-up | maps that differ |",
             "|---|---:|---:|---:|---:|"]
    for loss in ("l1", "l2"):
        def solve(a, b, c, d, loss=loss):
            return soft_match(a, b, c, d, spectral_cost(a, b, c, d), init_kind="cost", loss=loss)

        one = jax.jit(solve)
        many = jax.jit(jax.vmap(solve))

        def loop(one=one):
            return [one(Ds[i], Dt[i], ms[i], mt[i]).perm for i in range(n_pairs)]

        looped, t_loop = timed(loop)
        batched, t_vmap = timed(many, Ds, Dt, ms, mt)
        # Batched and single linear algebra (the embedding's eigh) may round differently; on a near-tie that can
        # send the annealing elsewhere, so count the maps that differ instead of expecting none.
        differ = sum(not np.array_equal(np.asarray(p), np.asarray(q)) for p, q in zip(looped, batched.perm,
                                                                                       strict=True))
        lines.append(f"| {loss} | {t_loop:.2f} s | {t_vmap:.2f} s | {t_loop / t_vmap:.1f}x | {differ}/{n_pairs} |")
    return "\n".join(lines)


def product_timing(sizes=(32, 64, 128, 256)) -> str:
    """Warm time of one loss-tensor product G(P) (the solver's work per outer step) against the number of bases."""
    lines = [f"one product G(P), n = m bases, warm median of 5, {machine_line()}:", "",
             "| n | " + " | ".join(f"{x} (ms)" for x in ("l1", "charbonnier", "thresholds (64)", "l2")) + " |",
             "|---:|" + "---:|" * 4]
    rng = np.random.default_rng(0)
    for n in sizes:
        X = rng.normal(size=(n, 3))
        D = jnp.asarray(np.linalg.norm(X[:, None] - X[None], axis=-1) / 4.0, jnp.float32)
        P = jnp.full((n, n), 1.0 / n, jnp.float32)
        cells = []
        for loss in ("l1", "charbonnier", "thresholds", "l2"):
            f = jax.jit(lambda P, D, loss=loss: tensor_product(P, D, D, loss=loss))
            jax.block_until_ready(f(P, D))
            times = []
            for _ in range(5):
                t = time.perf_counter()
                jax.block_until_ready(f(P, D))
                times.append(time.perf_counter() - t)
            cells.append(f"{1e3 * np.median(times):.2f}")
        lines.append(f"| {n} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--limit", type=int, default=None, help="first N pairs only")
    ap.add_argument("--vmap-pairs", type=int, default=64)
    ap.add_argument("--peers", nargs="*", default=["pot-egw", "pot-gw", "ott-gw"])
    ap.add_argument("--out", default=None, help="write one JSON line per pair and method")
    ap.add_argument("--no-products", action="store_true", help="skip the loss-product timing table")
    args = ap.parse_args(argv)
    if not DATA.is_dir():
        print(f"{DATA} not found: this benchmark needs the shared data set (set ISOJAX_DATA)", file=sys.stderr)
        return 2
    pairs = pose_pairs()[: args.limit]
    rows, results = [], []
    for k, (ds, a, b) in enumerate(pairs):
        result, pr = run_pair(k, ds, a, b, args.peers)
        results.append(result)
        rows += pr
        print(f"{ds:15s} {a.stem:>9s}->{b.stem:<9s} n={pr[0]['n']:2d}/{pr[0]['m']:2d} "
              + " ".join(f"{r['method']} {r['d_iso']:.3f}/{r['d_ground']:.2f}" for r in pr), flush=True)
    if args.out:
        with open(args.out, "w") as f:
            for row in rows:
                f.write(json.dumps(row) + "\n")
    if rows:
        print(f"\nhard D_iso and D_ground in units of r, +- one standard error; confused: D_ground > 2r; "
              f"{len(pairs)} pairs, {machine_line()}\n")
        print(summary(rows))
    if args.vmap_pairs and results:
        print()
        print(vmap_timing(results, args.vmap_pairs))
    if not args.no_products:
        print()
        print(product_timing())
    print(f"\nCommand: `{command_line()}`")
    return 0


if __name__ == "__main__":
    sys.exit(main())
