"""The cotangent Laplacian against robust-laplacian's intrinsic-Delaunay (tufted cover) Laplacian (Sharp & Crane 2020)
in the default method's spectra, on clean meshes and on the defect battery's meshes (`isojax.eval.defects`).

    python benchmarks/bench_laplacian.py [--pairs N]   (the first N of 6 pairs, default 2)

Per Laplacian: how isometry-invariant the spectrum is (mean relative difference of the first 80 eigenvalues of the
two shapes of a pair), the dense error of the default method (honest protocol: target shuffled and moved, seed 0,
units of sqrt(target area)), and the seconds one Laplacian and its 80 eigenpairs take.
"""

from __future__ import annotations

import argparse
import sys
import time
import warnings
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import DATA  # noqa: E402

import isojax  # noqa: E402
from isojax.eval.defects import inject  # noqa: E402
from isojax.eval.groundtruth import VertexMap, load_vts_pair  # noqa: E402
from isojax.eval.metrics import dense_errors  # noqa: E402
from isojax.eval.protocol import shuffle_and_move  # noqa: E402
from isojax.geometry import laplacian  # noqa: E402

FAUST = DATA / "faust_5k_bcicp" / "vtx_5k"
TOSCA = DATA / "tosca_isometric_5k_bcicp" / "vtx_5k"
PAIRS = [(FAUST, "tr_reg_000", "tr_reg_001"), (TOSCA, "cat0", "cat2"), (FAUST, "tr_reg_002", "tr_reg_013"),
         (TOSCA, "dog0", "dog5"), (FAUST, "tr_reg_010", "tr_reg_015"), (TOSCA, "centaur0", "centaur2")]
DEFECTS = ("clean", "decimated", "remeshed", "noise")
_COTANGENT = laplacian.stiffness_and_mass


def _robust(mesh):
    if mesh.is_point_cloud:
        return _COTANGENT(mesh)
    import robust_laplacian

    L, M = robust_laplacian.mesh_laplacian(np.asarray(mesh.vertices), np.asarray(mesh.faces))
    return L.tocsr(), np.asarray(M.diagonal())


VARIANTS = {"cotangent": _COTANGENT, "robust (intrinsic Delaunay)": _robust}


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--pairs", type=int, default=2, help=f"the first N of {len(PAIRS)} pairs (default 2)")
    args = ap.parse_args()
    warnings.simplefilter("ignore")
    import trimesh

    rows = {}
    for folder, a, b in PAIRS[: args.pairs]:
        gt = load_vts_pair(folder / "corres" / f"{a}.vts", folder / "corres" / f"{b}.vts")
        m = trimesh.load(folder / f"{b}.off", process=False)
        geo_src = isojax.MeshGeodesics(isojax.load_mesh(folder / f"{a}.off"))
        for defect in DEFECTS:
            if defect == "clean":
                V, F, truth = np.asarray(m.vertices), np.asarray(m.faces), np.arange(len(m.vertices))
            else:
                d = inject(m.vertices, m.faces, defect, seed=0)
                V, F, truth = d.V, d.F, d.truth
            st = shuffle_and_move((V, F), seed=1)
            g = st.carry(VertexMap(gt.src, truth[gt.tgt], "gt"))
            for name, fn in VARIANTS.items():
                laplacian.stiffness_and_mass = fn
                laplacian._SPECTRA.clear()  # spectra are kept per mesh: each Laplacian solves its own
                try:
                    mesh_s, mesh_t = isojax.load_mesh(folder / f"{a}.off"), st.mesh
                    t = time.perf_counter()
                    s_t = laplacian.spectrum(mesh_t, 80)
                    secs = time.perf_counter() - t
                    s_s = laplacian.spectrum(mesh_s, 80)
                    inv = float(np.mean(np.abs(s_s.evals[1:] - s_t.evals[1:]) / s_s.evals[1:]))
                    r = isojax.match(isojax.MeshGeodesics(mesh_s), isojax.MeshGeodesics(mesh_t))
                    err = float(dense_errors(r.dense_map, geo_src, isojax.MeshGeodesics(mesh_t), g, sample=1000).mean())
                finally:
                    laplacian.stiffness_and_mass = _COTANGENT
                    laplacian._SPECTRA.clear()
                rows.setdefault((defect, name), []).append((inv, err, secs))
                print(f"  {a}->{b} {defect} {name}: eigenvalues {inv:.4f}, dense {err:.4f}, {secs:.2f} s", flush=True)
    print("\n| target | Laplacian | pairs | eigenvalue difference | dense error (sqrt area) | spectrum (s) |")
    print("|---|---|---:|---:|---:|---:|")
    for (defect, name), v in rows.items():
        v = np.array(v)
        print(f"| {defect} | {name} | {len(v)} | {v[:, 0].mean():.4f} | {v[:, 1].mean():.4f} | {v[:, 2].mean():.2f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
