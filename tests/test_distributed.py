"""isojax evaluate on a Dask cluster writes the same pairs.jsonl records as the in-process run."""

from __future__ import annotations

import json

import pytest
import trimesh

from isojax.cli import main
from isojax.demo import make_demo_pair
from isojax.eval.evaluation import run_evaluation

distributed = pytest.importorskip("distributed", reason="Dask is not installed (pip install 'isojax[dask]')")


def records(path):
    rows = [json.loads(line) for line in path.read_text().splitlines()]
    # Everything but the time a method took; keyed by pair and method (chunks finish in any order on a cluster).
    return {(r["pair"], r["method"]): {k: v for k, v in r.items() if k != "seconds"} for r in rows}


def test_a_two_worker_local_cluster_writes_the_same_records(tmp_path):
    pair = make_demo_pair(resolution=40)
    seq = tmp_path / "poses"
    seq.mkdir()
    for k, t in enumerate((0.0, 0.5, 1.0)):
        V = (1 - t) * pair.source_vertices + t * pair.target_vertices
        trimesh.Trimesh(V, pair.faces, process=False).export(seq / f"p{k}.off")
    kw = dict(pairs_file="all", progress=None)
    from isojax import MatchConfig

    cfg = MatchConfig.paper(radius=0.15)
    run_evaluation(seq, tmp_path / "here", config=cfg, cache_dir=tmp_path / "cache-here", **kw)
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=False, dashboard_address=None) as c, \
            distributed.Client(c) as client:
        run_evaluation(seq, tmp_path / "dask", config=cfg, cache_dir=tmp_path / "cache-dask", dask=client, **kw)
        # The command line on the same cluster, by its address (as `isojax evaluate --dask ADDRESS`).
        assert main(["evaluate", str(seq), "-o", str(tmp_path / "cli"), "--pairs", "all", "--radius", "0.15",
                     "--preset", "paper", "--quiet", "--dask", c.scheduler_address,
                     "--cache", str(tmp_path / "cache-dask")]) == 0
    here, there = records(tmp_path / "here" / "pairs.jsonl"), records(tmp_path / "dask" / "pairs.jsonl")
    assert len(here) == 9 * 4 and here == there
    assert records(tmp_path / "cli" / "pairs.jsonl") == here
    assert len(list((tmp_path / "cache-dask").glob("*.npz"))) == 6  # 3 shapes as sources, 3 shuffled targets
