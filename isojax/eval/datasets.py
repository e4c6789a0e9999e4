"""Pose-pair datasets with ground truth, in the two layouts of ../shared/data (and of your own folders).

- **same connectivity**: a folder (searched recursively) of meshes; files with the same face array are poses of one
  shape and their ground truth is the identity (tosca_hires, jump, vlasic_*, dance_geomvideo, sumner_deftransfer).
- **.vts maps**: meshes with ``corres/NAME.vts`` beside them (and ``NAME.sym.vts`` for the left/right symmetric map);
  line i of ``A.vts`` matches line i of ``B.vts`` (tosca_isometric_5k_bcicp, faust_5k_bcicp).
"""

from __future__ import annotations

import hashlib
import re
from pathlib import Path
from typing import NamedTuple

import numpy as np

from ..errors import ConfigError, GroundTruthError, MeshFileError
from .groundtruth import VertexMap, load_vts_pair

__all__ = ["Pair", "Dataset", "open_dataset", "MESH_SUFFIXES"]

MESH_SUFFIXES = (".off", ".obj", ".ply", ".stl")


class Pair(NamedTuple):
    """One source/target pair of a dataset.

    Attributes:
      name: ``"SOURCE-TARGET"`` (file stems, with the sub-folder where stems repeat).
      source, target: mesh paths.
      ground_truth: the source -> target vertex map (file vertex order), or the string ``"identity"``.
      symmetric: the left/right symmetric map (source -> mirror image on the target), if the dataset has one.
      group: the shape (connectivity group or class) the pair belongs to.
    """

    name: str
    source: Path
    target: Path
    ground_truth: VertexMap | str
    symmetric: VertexMap | None
    group: str


def _natural_key(p: Path):
    return [int(t) if t.isdigit() else t for t in re.split(r"(\d+)", str(p))]


def _faces_digest(path: Path) -> str:
    """12 hex digits of SHA-1 over a mesh file's face array.

    Raises:
      MeshFileError: the file cannot be read as a triangle mesh (one line, never a parser's traceback).
    """
    import trimesh  # only for reading faces

    try:
        m = trimesh.load(path, process=False, maintain_order=True, force="mesh")
        F = np.asarray(m.faces, dtype=np.int64)
        if F.ndim != 2 or F.shape[0] == 0 or F.shape[1] != 3:
            raise ValueError(f"no triangles (faces of shape {F.shape})")
    except Exception as e:  # trimesh's parsers raise anything (IndexError, KeyError, ...) on corrupt input
        raise MeshFileError(f"{path.name}: cannot be read as a triangle mesh ({type(e).__name__}: "
                            f"{' '.join(str(e).split())[:120]})") from None
    return hashlib.sha1(np.ascontiguousarray(F).tobytes()).hexdigest()[:12]


class Dataset:
    """A folder of shapes and the pairs to match, in one of the two layouts (see the module docstring).

    Attributes:
      root: the folder.
      layout: ``"connectivity"`` or ``"vts"``.
      groups: ``{group: [paths]}`` shapes that may be paired (same face array, or same class name).
      unreadable: ``{path: reason}`` mesh files that could not be read to be grouped (same-connectivity layout);
        they are in no pair.
    """

    def __init__(self, root: Path, layout: str, groups: dict[str, list[Path]], corres: Path | None,
                 listed_pairs: list[tuple[str, str]] | None, unreadable: dict[Path, str] | None = None):
        self.root, self.layout, self.groups, self._corres, self._listed = root, layout, groups, corres, listed_pairs
        self.unreadable = dict(unreadable or {})

    @property
    def shapes(self) -> list[Path]:
        return [p for g in self.groups.values() for p in g]

    def _by_name(self, name: str) -> Path:
        matches = [p for p in self.shapes if p.stem == name or str(p.relative_to(self.root)) == name
                   or str(p) == name]
        if len(matches) != 1:
            raise ConfigError(f"{self.root}: pair entry {name!r} names {len(matches)} shapes; use a file stem or a "
                              "path relative to the dataset folder")
        return matches[0]

    def _group_of(self, p: Path) -> str:
        return next(g for g, ps in self.groups.items() if p in ps)

    def _pair(self, a: Path, b: Path) -> Pair:
        ga, gb = self._group_of(a), self._group_of(b)
        if self.layout == "connectivity":
            if ga != gb:
                raise GroundTruthError(f"{a.name}, {b.name}: different connectivity, so no identity ground truth; "
                                       "pair shapes of the same mesh")
            gt, sym = "identity", None
        else:
            c = self._corres
            gt = load_vts_pair(c / f"{a.stem}.vts", c / f"{b.stem}.vts")
            sa, sb = c / f"{a.stem}.vts", c / f"{b.stem}.sym.vts"
            sym = load_vts_pair(sa, sb) if sb.is_file() else None
        stems = [p.stem for p in self.shapes]

        def label(p):
            return p.stem if stems.count(p.stem) == 1 else f"{p.parent.name}/{p.stem}"

        return Pair(f"{label(a)}-{label(b)}", a, b, gt, sym, ga)

    def pairs(self, pairs_file=None, limit: int | None = None) -> list[Pair]:
        """The pairs to evaluate.

        ``pairs_file="all"``: every ordered pair within each group, self-pairs included (a group of 20 shapes gives
        400 pairs), group by group. Else from ``pairs_file`` (one ``SOURCE TARGET`` per line, file stems or paths
        relative to the folder) if given; else the dataset's own ``test_pairs.txt`` (pairs with both shapes
        present); else every unordered pair within each group, in natural file order. Groups take turns (round
        robin), so ``limit`` spreads over all shapes.
        """
        if pairs_file is not None and str(pairs_file) == "all":
            out = [self._pair(a, b) for g in self.groups.values() for a in g for b in g]
        elif pairs_file is not None:
            lines = Path(pairs_file).read_text().split("\n")
            named = [tuple(line.split()[:2]) for line in lines if line.strip() and not line.startswith("#")]
            if any(len(t) != 2 for t in named):
                raise ConfigError(f"{pairs_file}: every line must be 'SOURCE TARGET'")
            out = [self._pair(self._by_name(a), self._by_name(b)) for a, b in named]
        elif self._listed is not None:
            names = {p.stem: p for p in self.shapes}
            out = [self._pair(names[a], names[b]) for a, b in self._listed if a in names and b in names]
        else:
            per_group = [[(g[i], g[j]) for i in range(len(g)) for j in range(i + 1, len(g))]
                         for g in self.groups.values()]
            out = []
            for k in range(max((len(x) for x in per_group), default=0)):
                out += [self._pair(*x[k]) for x in per_group if k < len(x)]
        return out[:limit] if limit is not None else out

    def __repr__(self) -> str:
        return f"Dataset({self.root}, layout={self.layout!r}, {len(self.shapes)} shapes in {len(self.groups)} groups)"


def open_dataset(path) -> Dataset:
    """Read a dataset folder; the layout is found from its contents.

    A folder (or its one sub-folder) holding ``corres/`` is the ``.vts`` layout: shapes are the meshes beside
    ``corres/`` that have a ``.vts`` file, grouped by name without trailing digits (cat0, cat1 -> cat; FAUST's
    tr_reg_000 ... are one group, its maps being valid across subjects). Otherwise every mesh below the folder is read
    and grouped by face array.
    """
    root = Path(path)
    if not root.is_dir():
        raise ConfigError(f"{root}: dataset folder not found; pass a folder of meshes (same connectivity) or one with "
                          "corres/NAME.vts files")
    corres = next((c for c in [root / "corres", *sorted(root.glob("*/corres"))] if c.is_dir()), None)
    if corres is not None:
        shapes = sorted((p for p in corres.parent.iterdir() if p.suffix.lower() in MESH_SUFFIXES
                         and (corres / f"{p.stem}.vts").is_file()), key=_natural_key)
        groups: dict[str, list[Path]] = {}
        for p in shapes:
            groups.setdefault(re.sub(r"\d+$", "", p.stem), []).append(p)
        listed = None
        for tp in (corres.parent / "test_pairs.txt", root / "test_pairs.txt", corres.parent.parent / "test_pairs.txt"):
            if tp.is_file():
                listed = [tuple(line.split()[:2]) for line in tp.read_text().splitlines() if len(line.split()) >= 2]
                break
        layout = "vts"
    else:
        shapes = sorted((p for p in root.rglob("*") if p.suffix.lower() in MESH_SUFFIXES), key=_natural_key)
        groups, unreadable = {}, {}
        for p in shapes:
            try:
                groups.setdefault(_faces_digest(p), []).append(p)
            except MeshFileError as e:
                unreadable[p] = str(e)
        groups = {f"{ps[0].parent.name}/{ps[0].stem}": ps for ps in groups.values()}
        listed, layout = None, "connectivity"
    if not shapes:
        raise ConfigError(f"{root}: no meshes ({', '.join(MESH_SUFFIXES)}) found")
    return Dataset(root, layout, groups, corres, listed, unreadable if corres is None else None)

