"""The geodesic cache on disk: content keys, what a file holds, and corrupt files recomputed with a warning."""

from __future__ import annotations

import numpy as np
import pytest

import isojax
from isojax.geometry.geocache import CacheWarning, GeodesicCache, mesh_key
from isojax.geometry.shapes import prepare_shape

CONFIG = isojax.MatchConfig.paper(radius=0.2)
JOBS = [("source", None), ("target", 0.2)]


def test_the_key_follows_the_content(small_blob):
    V, F = small_blob.vertices, small_blob.faces
    assert mesh_key(small_blob) == mesh_key(isojax.load_mesh((V.copy(), F.copy())))  # same content, same key
    moved = V.copy()
    moved[3, 0] += 1e-9
    assert mesh_key(isojax.load_mesh((moved, F))) != mesh_key(small_blob)
    assert mesh_key(isojax.load_mesh((V, F[:, [1, 2, 0]]))) != mesh_key(small_blob)  # same surface, other faces


def test_a_cached_shape_is_what_was_computed(small_blob, tmp_path):
    cache = GeodesicCache(tmp_path)
    first = prepare_shape(isojax.MeshGeodesics(small_blob), JOBS, CONFIG, cache)
    assert cache.path(mesh_key(small_blob)).is_file()
    stored = cache.load(mesh_key(small_blob), small_blob.n_vertices)
    assert stored.diameter == first.diameter and set(stored.bases) == set(first.bases)
    fresh = isojax.MeshGeodesics(small_blob)
    np.testing.assert_array_equal(stored.rows, fresh.rows(stored.sources))  # rows exactly as Dijkstra gives them
    for spec, b in first.bases.items():
        np.testing.assert_array_equal(stored.bases[spec].base_idx, b.base_idx)
        np.testing.assert_array_equal(stored.bases[spec].patch_indices, b.patch_indices)


@pytest.mark.parametrize("damage", ["truncate", "garbage", "flip_a_row_byte", "other_mesh"])
def test_a_corrupt_file_is_recomputed_with_a_warning(small_blob, blob, tmp_path, damage):
    cache = GeodesicCache(tmp_path)
    want = prepare_shape(isojax.MeshGeodesics(small_blob), JOBS, CONFIG, cache)
    path = cache.path(mesh_key(small_blob))
    data = bytearray(path.read_bytes())
    if damage == "truncate":
        data = data[: len(data) // 2]
    elif damage == "garbage":
        data = bytearray(b"not a zip file at all" * 10)
    elif damage == "flip_a_row_byte":  # inside the stored float64 rows: the zip may not notice, the checksum does
        data[len(data) // 2] ^= 0x10
    else:  # another mesh's valid file under this key
        prepare_shape(isojax.MeshGeodesics(blob), JOBS, CONFIG, cache)
        data = bytearray(cache.path(mesh_key(blob)).read_bytes())
    path.write_bytes(bytes(data))
    with pytest.warns(CacheWarning, match="corrupt geodesic cache file"):
        got = prepare_shape(isojax.MeshGeodesics(small_blob), JOBS, CONFIG, cache)
    assert got.diameter == want.diameter
    for spec, b in want.bases.items():
        np.testing.assert_array_equal(got.bases[spec].base_idx, b.base_idx)
    np.testing.assert_array_equal(got.rows, want.rows)
    # ... and the file was replaced by a good one.
    assert cache.load(mesh_key(small_blob), small_blob.n_vertices) is not None


def test_an_unwritable_cache_folder_is_a_warning(small_blob, tmp_path):
    (tmp_path / "file").write_text("x")
    with pytest.warns(CacheWarning, match="cannot write"):
        prepare_shape(isojax.MeshGeodesics(small_blob), JOBS, CONFIG, GeodesicCache(tmp_path / "file" / "sub"))


def test_the_tracked_methods_spectra_and_fine_bases_are_cached_too(small_blob, tmp_path, monkeypatch):
    from isojax.geometry import laplacian
    from isojax.geometry.sampling import bases_key
    from isojax.geometry.shapes import jobs_of

    config = isojax.MatchConfig(radius=0.2)
    jobs = jobs_of(config, "source")
    assert ("fine_source", 0.2) in jobs
    cache = GeodesicCache(tmp_path)
    first = prepare_shape(isojax.MeshGeodesics(small_blob), jobs, config, cache, spectrum_k=20)
    fine = first.bases[bases_key(config, "fine_source", 0.2)]
    assert fine.radius == pytest.approx(0.1) and 20 in first.spectra
    # A fresh mesh of the same content: the spectrum comes from the file, ARPACK is not called.
    fresh = isojax.load_mesh((small_blob.vertices.copy(), small_blob.faces.copy()))

    def no_arpack(*a, **k):
        raise AssertionError("the spectrum was recomputed")

    monkeypatch.setattr(laplacian.sla, "eigsh", no_arpack)
    geo = isojax.MeshGeodesics(fresh)
    again = prepare_shape(geo, jobs, config, cache, spectrum_k=20)
    np.testing.assert_array_equal(again.spectra[20].evecs, first.spectra[20].evecs)
    assert laplacian.spectrum(fresh, 20) is again.spectra[20]
    np.testing.assert_array_equal(again.bases[bases_key(config, "fine_source", 0.2)].base_idx, fine.base_idx)
    # ... and the tracked method's own fine sampling finds them in the shape's memo.
    from isojax.geometry.sampling import sample_fine

    assert sample_fine(geo, 0.2, config, "fine_source") is again.bases[bases_key(config, "fine_source", 0.2)]
