"""Trace, compile and run time of the tracked method's local ZoomOut (`isojax.tracked.dense.zoomout_local`) by how its
iterations are traced, on one FAUST 5K pair, in one process:

    python benchmarks/bench_zoomout.py

- unrolled: every iteration traced on its own (how isojax traced it before 0.3: the 15 iterations of the default
  schedule, each at its own k);
- width W: the iterations grouped by spectral size, one `lax.fori_loop` per group of widths within W columns (the
  columns past k masked); isojax uses `ZOOMOUT_WIDTH`.

Run time: the median of 8 calls each, the variants alternating. Every variant's map is compared with the unrolled one.
"""

from __future__ import annotations

import functools
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import DATA  # noqa: E402

import isojax  # noqa: E402
from isojax.eval.groundtruth import load_vts_pair  # noqa: E402
from isojax.geometry.laplacian import spectrum  # noqa: E402
from isojax.tracked import dense  # noqa: E402

STATIC = ("k_init", "k_final", "step", "batch")


def _lstsq(A, B):
    G = A.T @ A
    return jnp.linalg.solve(G + 1e-8 * jnp.trace(G) / G.shape[0] * jnp.eye(G.shape[0], dtype=G.dtype), A.T @ B)


@functools.partial(jax.jit, static_argnames=STATIC)
def unrolled(phi_s, mass_s, phi_t, nbrs, img0, sub, *, k_init=10, k_final=80, step=5, batch=512):
    img_sub, A = img0[sub], phi_s[sub]
    for k in range(k_init, k_final + 1, step):
        C = _lstsq(A[:, :k], phi_t[img_sub, :k])
        img_sub = dense._search(A[:, :k], phi_t[:, :k] @ C.T, nbrs[img_sub], batch)
    C = _lstsq(A[:, :k_final], phi_t[img_sub, :k_final])
    img = img0.at[sub].set(img_sub)
    img = dense._search(phi_s[:, :k_final], phi_t[:, :k_final] @ C.T, nbrs[img], batch)
    return img.astype(jnp.int32), dense.functional_map(phi_s, mass_s, phi_t, img, k_final)


def grouped(width: int):
    def f(*args, **kw):
        dense.ZOOMOUT_WIDTH = width  # read while tracing
        return dense.zoomout_local.__wrapped__(*args, **kw)

    return jax.jit(f, static_argnames=STATIC)


def main() -> int:
    folder = DATA / "faust_5k_bcicp" / "vtx_5k"
    if not folder.is_dir():
        print(f"{folder} not found: this benchmark needs the shared data set", file=sys.stderr)
        return 2
    ms, mt = isojax.load_mesh(folder / "tr_reg_000.off"), isojax.load_mesh(folder / "tr_reg_001.off")
    zo = dense.zoomout_inputs(spectrum(ms, 80), spectrum(mt, 80), mt, n_neighbors=128, n_subsample=2000, seed=0,
                              dtype=np.float32)
    gt = load_vts_pair(folder / "corres" / "tr_reg_000.vts", folder / "corres" / "tr_reg_001.vts")
    img0 = np.random.default_rng(0).integers(0, mt.n_vertices, zo.phi_src.shape[0]).astype(np.int32)
    img0[gt.src] = gt.tgt  # the true map where it is known, random elsewhere
    args = (zo.phi_src, zo.mass_src, zo.phi_tgt, zo.neighbors, jnp.asarray(img0), zo.subsample)
    shipped = dense.ZOOMOUT_WIDTH
    variants = {"unrolled": unrolled, **{f"width {w}": grouped(w) for w in (8, 16, 24, 40, 80)}}
    first, outs = {}, {}
    for name, f in variants.items():
        t0 = time.perf_counter()
        lowered = f.lower(*args)
        t1 = time.perf_counter()
        lowered.compile()
        first[name] = (t1 - t0, time.perf_counter() - t1)
        outs[name] = jax.block_until_ready(f(*args))
    runs = {name: [] for name in variants}
    for _ in range(8):
        for name, f in variants.items():
            t = time.perf_counter()
            jax.block_until_ready(f(*args))
            runs[name].append(time.perf_counter() - t)
    dense.ZOOMOUT_WIDTH = shipped
    ref = np.asarray(outs["unrolled"][0])
    print("| iterations traced | trace + lower (s) | compile (s) | run (ms) | run / unrolled | map = unrolled's |")
    print("|---|---:|---:|---:|---:|---:|")
    base = np.median(runs["unrolled"])
    for name in variants:
        mark = " (isojax)" if name == f"width {shipped}" else ""
        print(f"| {name}{mark} | {first[name][0]:.2f} | {first[name][1]:.2f} | {1000 * np.median(runs[name]):.0f} | "
              f"{np.median(runs[name]) / base:.2f} | {np.mean(np.asarray(outs[name][0]) == ref):.2%} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
