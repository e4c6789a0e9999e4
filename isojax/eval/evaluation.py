"""Honest evaluation over a dataset of pose pairs: isojax (Table 1's settings) and peer methods, same bases.

For each pair the target's vertices are shuffled and it is moved rigidly (the ``honest`` protocol), bases are sampled
on each shape independently, and every method is scored on the same base distance matrices with the same measures:
D_iso, v_iso*, D_ground, v_ground*, the floor, the symmetric-aware D_ground, the Princeton curve and the D_iso of the
ground-truth map itself. ``run_evaluation`` runs the pairs through `isojax.match_many`, chunk by chunk (pairs grouped
by source shape), appends each pair's records to pairs.jsonl as it finishes, and writes summary.md, pairs.md,
princeton.csv and princeton.png at the end (also when stopped by a signal; ``resume=True`` continues).
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import sys
import threading
from pathlib import Path

from .._files import atomic_write, json_safe
from ..config import MatchConfig
from ..errors import ConfigError
from .datasets import Dataset, open_dataset
from .distributed import run_on_dask
from .protocol import PROTOCOLS, ShapeCache
from .records import chunks_by_source, evaluate_chunk, methods
from .reports import write_reports

__all__ = ["run_evaluation", "Interrupted"]

class Interrupted(KeyboardInterrupt):
    """The run was stopped by SIGINT or SIGTERM; what had finished is in the report files.

    Attributes:
      signum: the signal.
    """

    def __init__(self, signum: int):
        super().__init__(signum)
        self.signum = signum


@contextlib.contextmanager
def _stop_on_signals():
    """SIGINT and SIGTERM raise `Interrupted` in the main thread (elsewhere: nothing changes)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def handler(signum, frame):
        raise Interrupted(signum)

    old = {s: signal.signal(s, handler) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield
    finally:
        for s, h in old.items():
            signal.signal(s, h)


def _read_records(path: Path) -> list[dict]:
    """The complete JSON lines of a pairs.jsonl (a torn last line, from a kill mid-write, is dropped)."""
    out = []
    for line in path.read_text().splitlines():
        try:
            out.append(json.loads(line))
        except json.JSONDecodeError:
            continue
    return out


def run_evaluation(dataset: Dataset | str | os.PathLike, out_dir, *, pairs_file=None, limit=None,
                   protocol: str = "honest", config: MatchConfig | None = None, seed: int = 0, peers=(),
                   progress=sys.stderr, resume: bool = False, cache_dir=None, dask=None) -> list[dict]:
    """Evaluate every pair of a dataset and write the report files.

    Records are appended to pairs.jsonl (and flushed) as each pair finishes; summary.md, pairs.md, princeton.csv
    and princeton.png are written at the end, also when SIGINT or SIGTERM stops the run (`Interrupted` is raised
    after them). A pair whose mesh cannot be read or matched is skipped (one stderr line, and listed with the reason
    in summary.md); the others go on.

    Args:
      dataset: a `Dataset` or a folder for `open_dataset`.
      out_dir: created if needed.
      pairs_file, limit: which pairs (see `Dataset.pairs`; ``"all"``: every ordered pair within each group).
      protocol: ``"honest"`` or ``"paper"`` (see `PROTOCOLS`).
      config: base `MatchConfig` (its radius, k, ...); the protocol sets the sampling rule.
      seed: seeds sampling, shuffles and motions: the same seed gives the same numbers.
      peers: names from `isojax.eval.peers.PEERS`.
      progress: a stream for the progress bar (tqdm) and the skip messages, or None.
      resume: keep the records of pairs.jsonl (a run stopped with the same options) and run only the missing pairs.
      cache_dir: geodesic cache folder (`isojax.geocache`), or None.
      dask: a ``dask.distributed.Client`` or a scheduler address: pairs run there, grouped by shape (see
        `isojax.eval.distributed`); needs ``cache_dir`` on a folder every worker can read and write.

    Returns:
      all the records of pairs.jsonl (distances in units of r).
    """
    from tqdm import tqdm

    if protocol not in PROTOCOLS:
        raise ConfigError(f"protocol {protocol!r} must be one of {', '.join(PROTOCOLS)}")
    ds = dataset if isinstance(dataset, Dataset) else open_dataset(dataset)
    if peers:
        from .peers import PEERS

        unknown = [p for p in peers if p not in PEERS]
        if unknown:
            raise ConfigError(f"unknown peer(s) {', '.join(unknown)}; choose from {', '.join(PEERS)}")
    proto = PROTOCOLS[protocol]
    config = (config or MatchConfig()).replace(sampling=proto["sampling"], seed=seed)
    pairs = ds.pairs(pairs_file=pairs_file, limit=limit)
    if not pairs and not ds.unreadable:
        raise ConfigError(f"{ds.root}: no pairs to evaluate")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    jsonl = out / "pairs.jsonl"
    stamp = dict(protocol=protocol, dataset=ds.root.name, seed=seed)
    rows = _resumed(jsonl, stamp, len(methods(config)) + 1 + len(peers)) if resume else []
    atomic_write(jsonl, "".join(json.dumps(json_safe(r)) + "\n" for r in rows))
    done = {r["pair"] for r in rows}
    todo = [p for p in pairs if p.name not in done]
    skipped = {str(p): f"unreadable mesh, not paired: {why}" for p, why in ds.unreadable.items()}
    for p, why in ds.unreadable.items():
        _say(progress, f"isojax: skipped {p.name}: {why}")
    title = f"{ds.root.name}, protocol {protocol}, seed {seed}"
    bar = tqdm(total=len(todo), file=progress, disable=progress is None, unit="pair", dynamic_ncols=True)
    try:
        with _stop_on_signals(), open(jsonl, "a") as f:
            if dask is not None:
                stream = run_on_dask(dask, chunks_by_source(todo), config, proto, seed, peers, cache_dir)
            else:
                cache = ShapeCache(seed, proto["shuffle"], proto["move"])
                stream = (x for chunk in chunks_by_source(todo)
                          for x in evaluate_chunk(chunk, cache, config, peers, cache_dir))
            for pair, records, reason in stream:
                bar.update()
                if records is None:
                    skipped[pair.name] = reason
                    bar.clear()
                    _say(progress, f"isojax: skipped pair {pair.name}: {reason}")
                    continue
                for r in records:
                    r.update(stamp)
                    f.write(json.dumps(json_safe(r)) + "\n")
                    rows.append(r)
                f.flush()
    finally:
        bar.close()
        write_reports(rows, out, title=title, skipped=skipped, jsonl=False)
    return rows


def _say(stream, line: str) -> None:
    if stream is not None:
        print(line, file=stream, flush=True)


def _resumed(jsonl: Path, stamp: dict, per_pair: int) -> list[dict]:
    """The records of the pairs a stopped run finished (every method's record present), checked to be this run's."""
    if not jsonl.is_file():
        return []
    rows = _read_records(jsonl)
    for r in rows:
        theirs = {k: r.get(k) for k in stamp}
        if theirs != stamp:
            raise ConfigError(f"{jsonl}: written by another run ({theirs}, this one: {stamp}); resume with the same "
                              "dataset, --protocol and --seed, or choose another -o folder")
    count: dict = {}
    for r in rows:
        count[r["pair"]] = count.get(r["pair"], 0) + 1
    return [r for r in rows if count[r["pair"]] >= per_pair]


