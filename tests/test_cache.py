"""The on-disk tensor cache (pe_jax.simulate.cached_tensors, tensors_cache_path, cache_dir): hits,
one file per map and build parameter, silent rebuilds of corrupt or stale files.

Every test has a cache folder of its own (PE_JAX_CACHE → tmp_path) and counts the real builds by
wrapping pe_jax.simulate.map_tensors, which cached_tensors calls on a miss. Small maps (l_shape, spike).
The distance field is what the cache stores, not what it computes: the tests about it replace
pe_jax.simulate.with_field by a stand-in that fills the field arrays with ones in their real shapes
(building a real one compiles for seconds; the simulate and sweep tests build real ones through this
cache).
"""

from __future__ import annotations

import json
import shutil
import struct
import zipfile

import numpy as np
import pytest
from helpers import geometry

import pe_jax.simulate as S
from precompute.build import build_geometry
from precompute.maptensors import MapTensors, load_tensors, save_tensors
from sims.maps import bundled_map_path, resolve_map

VP, VE = 1.5, 1.0


@pytest.fixture
def cache(tmp_path, monkeypatch):
    """A fresh, empty cache folder for this test: PE_JAX_CACHE → tmp_path/cache."""
    d = tmp_path / "cache"
    monkeypatch.setenv("PE_JAX_CACHE", str(d))
    return d


@pytest.fixture
def builds(monkeypatch):
    """The calls of pe_jax.simulate.map_tensors (one per real build): (map name, vp, ve, method, spacing)."""
    calls = []
    real = S.map_tensors

    def counted(geom, vp, ve, method="fixedpoint", paths="tree", spacing=None):
        calls.append((geom.spec.name, vp, ve, method, spacing))
        return real(geom, vp, ve, method, paths, spacing)

    monkeypatch.setattr(S, "map_tensors", counted)
    return calls


@pytest.fixture
def fake_field(monkeypatch):
    """pe_jax.simulate.with_field → ones in the field's shapes; the list of its calls (map names)."""
    calls = []

    def with_field(geom, tensors, on_progress=None):
        calls.append(geom.spec.name)
        gx, gy = tensors.field_node_inside.shape
        R = tensors.num_reflex
        return tensors._replace(field_values=np.ones((gx, gy, 5 * R)),
                                field_admissible=np.ones((gx, gy, R), dtype=np.uint8))

    monkeypatch.setattr(S, "with_field", with_field)
    return calls


@pytest.fixture(scope="module")
def fresh():
    """l_shape at (VP, VE) without the field, built directly (no cache): what every rebuild must equal."""
    return S.map_tensors(geometry("l_shape"), VP, VE)[0]


@pytest.fixture(scope="module")
def good(tmp_path_factory):
    """(bytes, meta) of l_shape's cache file at (VP, VE) without the field, built once in a cache of its own."""
    d = tmp_path_factory.mktemp("good-cache")
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("PE_JAX_CACHE", str(d))
        geom = geometry("l_shape")
        _, meta = S.cached_tensors(geom, VP, VE, field=False)
        return S.tensors_cache_path(geom, VP, VE, field=False).read_bytes(), meta


def _seed(good):
    """Put the good l_shape file into this test's cache (as a first call would) → its path."""
    path = S.tensors_cache_path(geometry("l_shape"), VP, VE, field=False)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(good[0])
    return path


def _files(d):
    return sorted(p.name for p in d.iterdir()) if d.exists() else []


def _stat(p):
    st = p.stat()
    return st.st_mtime_ns, st.st_ino, st.st_size


def _assert_same_tensors(a: MapTensors, b: MapTensors):
    for name in MapTensors._fields:
        x, y = getattr(a, name), getattr(b, name)
        assert x.shape == y.shape and x.dtype == y.dtype, name
        np.testing.assert_array_equal(x, y, err_msg=name)


def _moved_vertex_map(tmp_path):
    """A copy of l_shape.geojson (same name) with its reflex vertex (1, 1) moved to (1.1, 1.1)."""
    data = json.loads(bundled_map_path("l_shape").read_text())
    ring = data["features"][0]["geometry"]["coordinates"][0]
    assert ring.count([1.0, 1.0]) == 1
    ring[ring.index([1.0, 1.0])] = [1.1, 1.1]
    path = tmp_path / "l_shape_moved.geojson"
    path.write_text(json.dumps(data, indent=1))
    return build_geometry(resolve_map(str(path)))


# ----------------------------------------------------------------------------------------------
# hits and the file's address


def test_cache_dir_follows_the_environment(cache, monkeypatch, tmp_path):
    assert S.cache_dir() == cache
    monkeypatch.delenv("PE_JAX_CACHE")
    monkeypatch.setenv("HOME", str(tmp_path / "home"))
    assert S.cache_dir() == tmp_path / "home" / ".cache" / "pe-jax"


def test_second_call_is_a_hit(cache, builds, fresh):
    geom = geometry("l_shape")
    stages = []
    t1, m1 = S.cached_tensors(geom, VP, VE, field=False, on_stage=stages.append)
    assert builds == [("l_shape", VP, VE, "fixedpoint", None)]
    assert stages == ["Ω-borders and tensors"]  # a miss builds (and says so)
    path = S.tensors_cache_path(geom, VP, VE, field=False)
    assert _files(cache) == [path.name]  # one file, no temporary left behind
    before = _stat(path)
    _assert_same_tensors(t1, fresh)

    t2, m2 = S.cached_tensors(geom, VP, VE, field=False, on_stage=stages.append)
    assert len(builds) == 1 and stages == ["Ω-borders and tensors"]  # no build, no stage
    assert _stat(path) == before  # not rewritten
    assert _files(cache) == [path.name]
    _assert_same_tensors(t2, t1)
    assert m2 == m1  # the same metadata from a build and from the cache (format_version included)
    assert m2["map_sha256"] == geom.spec.sha256 and m2["vp"] == VP and m2["ve"] == VE and m2["field"] is False


def test_tensors_cache_path_names_the_file_written(cache, builds):
    geom = geometry("spike")
    variants = [{}, {"vp": 2.0}, {"method": "thesis"}, {"spacing": 0.25}]
    seen = set()
    for kw in variants:
        args = {"vp": VP, "ve": VE, "field": False, **kw}
        vp, ve = args.pop("vp"), args.pop("ve")
        path = S.tensors_cache_path(geom, vp, ve, **args)
        assert path.parent == cache and path.suffix == ".npz" and path.name.startswith("spike-")
        assert path == S.tensors_cache_path(geom, vp, ve, **args)  # deterministic
        before = set(_files(cache))
        S.cached_tensors(geom, vp, ve, **args)
        assert set(_files(cache)) - before == {path.name}, kw  # exactly that file is new
        _, meta = load_tensors(path)
        assert meta["vp"] == vp and meta["method"] == args.get("method", "fixedpoint"), kw
        seen.add(path)
    assert len(seen) == len(variants) == len(builds)


def test_cache_path_ignores_paths_for_fixedpoint_but_not_for_thesis():
    geom = geometry("l_shape")
    p = lambda **kw: S.tensors_cache_path(geom, VP, VE, **kw)
    assert p(paths="simple:2") == p()  # the fixed-point method has no escape-path option
    assert p(method="thesis", paths="simple:2") != p(method="thesis")
    assert p(field=True) == p() and p(field=False) != p()  # field=True is the default


@pytest.mark.x64
def test_cache_path_depends_on_x64():
    import jax

    geom = geometry("l_shape")
    with_x64 = S.tensors_cache_path(geom, VP, VE)
    with jax.enable_x64(False):
        without = S.tensors_cache_path(geom, VP, VE)
    assert with_x64 != without


def test_byte_identical_map_copy_hits_the_same_file(cache, builds, tmp_path):
    """The address is the map's content (name and SHA-256), not where the file lies."""
    geom = geometry("l_shape")
    S.cached_tensors(geom, VP, VE, field=False)
    copy = tmp_path / "elsewhere" / "my_copy.geojson"
    copy.parent.mkdir()
    shutil.copyfile(bundled_map_path("l_shape"), copy)
    geom2 = build_geometry(resolve_map(str(copy)))
    assert geom2.spec.sha256 == geom.spec.sha256
    assert S.tensors_cache_path(geom2, VP, VE, field=False) == S.tensors_cache_path(geom, VP, VE, field=False)
    S.cached_tensors(geom2, VP, VE, field=False)
    assert len(builds) == 1 and len(_files(cache)) == 1


# ----------------------------------------------------------------------------------------------
# invalidation: every build parameter and the map have files of their own

BASE = {"vp": VP, "ve": VE, "method": "fixedpoint", "spacing": None, "field": False}


def _check_vp(t, meta, base_t, base_meta):
    assert meta["vp"] == 2.0 and meta["ve"] == VE


def _check_ve(t, meta, base_t, base_meta):
    assert meta["ve"] == 1.25 and meta["vp"] == VP


def _check_same_ratio(t, meta, base_t, base_meta):
    # Vp/Ve is the same (1.5): the tensors may agree, but the file must record the speeds it was built for
    assert (meta["vp"], meta["ve"]) == (3.0, 2.0) and (base_meta["vp"], base_meta["ve"]) == (VP, VE)


def _check_method(t, meta, base_t, base_meta):
    assert meta["method"] == "thesis" and meta["paths"] == "tree" and base_meta["method"] == "fixedpoint"


def _check_spacing(t, meta, base_t, base_meta):
    assert meta["spacing"] == 0.05 and meta["spacing"] != base_meta["spacing"]
    assert t.omega_samples.shape[2] != base_t.omega_samples.shape[2]  # other samples: really rebuilt


def _check_field(t, meta, base_t, base_meta):
    assert t.has_field and not base_t.has_field and meta["field"] is True and base_meta["field"] is False
    assert (t.field_values == 1).all()  # the (stand-in) field is what was stored


def _check_map(t, meta, base_t, base_meta):
    assert meta["map"] == "l_shape" and meta["map_sha256"] != base_meta["map_sha256"]
    np.testing.assert_allclose(t.reflex_xy, [[1.1, 1.1]])  # the moved map's tensors, not the bundled one's
    np.testing.assert_allclose(base_t.reflex_xy, [[1.0, 1.0]])


VARIANTS = {
    "vp": ({"vp": 2.0}, _check_vp),
    "ve": ({"ve": 1.25}, _check_ve),
    "same_ratio_other_speeds": ({"vp": 3.0, "ve": 2.0}, _check_same_ratio),
    "method": ({"method": "thesis"}, _check_method),
    "spacing": ({"spacing": 0.05}, _check_spacing),
    "field": ({"field": True}, _check_field),
    "map": ({}, _check_map),
}


@pytest.mark.parametrize("name", list(VARIANTS))
def test_each_parameter_and_map_has_its_own_file(name, cache, builds, good, fake_field, tmp_path):
    kw, check = VARIANTS[name]
    geom = geometry("l_shape")
    other = _moved_vertex_map(tmp_path) if name == "map" else geom
    base_path = _seed(good)
    base_t, base_meta = S.cached_tensors(geom, **BASE)
    assert builds == []  # the seeded file is a hit
    before = _stat(base_path)
    args = {**BASE, **kw}
    t, meta = S.cached_tensors(other, **args)
    assert len(builds) == 1  # a miss: built, not served the base file
    assert fake_field == (["l_shape"] if name == "field" else [])
    path = S.tensors_cache_path(other, **args)
    assert path != base_path and path.name.startswith("l_shape-")
    assert _files(cache) == sorted([base_path.name, path.name])
    assert _stat(base_path) == before  # the base entry is untouched
    check(t, meta, base_t, base_meta)
    # both stay cached: asking again builds nothing
    S.cached_tensors(geom, **BASE)
    S.cached_tensors(other, **args)
    assert len(builds) == 1


# ----------------------------------------------------------------------------------------------
# corrupt and stale files are rebuilt silently


def _member_data_offset(raw: bytes, member: str) -> int:
    """Where ``member``'s compressed data starts in the zip archive ``raw``."""
    import io

    with zipfile.ZipFile(io.BytesIO(raw)) as z:
        info = z.getinfo(member)
    name_len, extra_len = struct.unpack("<HH", raw[info.header_offset + 26: info.header_offset + 30])
    return info.header_offset + 30 + name_len + extra_len


def _truncated(raw, path, geom):
    return raw[: len(raw) // 2]


def _empty(raw, path, geom):
    return b""


def _garbage(raw, path, geom):
    return np.random.default_rng(0).integers(0, 256, len(raw), dtype=np.uint8).tobytes()


def _bad_crc(raw, path, geom):
    """A member's CRC-32 in the archive's central directory changed: the archive opens, reading the
    member fails its check."""
    out = bytearray(raw)
    pos = raw.find(b"PK\x01\x02")
    while pos >= 0:
        name_len = struct.unpack("<H", raw[pos + 28: pos + 30])[0]
        if raw[pos + 46: pos + 46 + name_len] == b"edges.npy":
            out[pos + 16] ^= 0xFF
            return bytes(out)
        pos = raw.find(b"PK\x01\x02", pos + 46 + name_len)
    raise AssertionError("no central directory entry for edges.npy")


def _no_metadata(raw, path, geom):
    import io

    buf = io.BytesIO()
    np.savez_compressed(buf, edges=np.zeros((3, 2, 2)))
    return buf.getvalue()


def _archive(path) -> dict:
    with np.load(path) as z:
        return {k: z[k] for k in z.files}


def _bytes_of(path, write) -> bytes:
    """The bytes ``write(tmp)`` puts in a temporary file beside ``path``."""
    tmp = path.with_name("rewritten.npz")
    write(tmp)
    out = tmp.read_bytes()
    tmp.unlink()
    return out


def _old_format(raw, path, geom):
    """A sound archive whose metadata says another tensor format."""
    data = _archive(path)
    meta = json.loads(data["__metadata__"].tobytes().decode())
    meta["format_version"] -= 1
    data["__metadata__"] = np.frombuffer(json.dumps(meta).encode(), dtype=np.uint8)
    return _bytes_of(path, lambda tmp: np.savez_compressed(tmp, **data))


def _stale_speeds(raw, path, geom):
    """A sound file built for other speeds, lying at this address."""
    t, meta = S.map_tensors(geom, 2.0, VE)
    return _bytes_of(path, lambda tmp: save_tensors(tmp, t, meta))


def _missing_array(raw, path, geom):
    data = {k: v for k, v in _archive(path).items() if k != "reflex_dist"}
    return _bytes_of(path, lambda tmp: np.savez_compressed(tmp, **data))


def _deflate_garbage(raw, path, geom):
    """The first bytes of a member's deflate stream inverted: the archive's directory is intact, the
    member's data cannot be decompressed."""
    k = _member_data_offset(raw, "__metadata__.npy")
    return raw[:k] + bytes(b ^ 0xFF for b in raw[k: k + 16]) + raw[k + 16:]


CORRUPTIONS = {
    "truncated": _truncated,
    "empty": _empty,
    "garbage": _garbage,
    "bad_crc": _bad_crc,
    "no_metadata": _no_metadata,
    "old_format": _old_format,
    "stale_speeds": _stale_speeds,
    "missing_array": _missing_array,
    "deflate_garbage": _deflate_garbage,  # np.load raises zlib.error for it (was a traceback: fixed)
}


@pytest.mark.parametrize("corrupt", list(CORRUPTIONS.values()), ids=list(CORRUPTIONS))
def test_corrupt_cache_file_is_rebuilt_silently(corrupt, cache, builds, fresh, good, capsys):
    geom = geometry("l_shape")
    meta0 = good[1]
    path = _seed(good)
    bad = corrupt(good[0], path, geom)
    assert bad != good[0]
    path.write_bytes(bad)
    builds.clear()  # (a corruption may build tensors of its own)

    t, meta = S.cached_tensors(geom, VP, VE, field=False)
    assert len(builds) == 1  # rebuilt ...
    _assert_same_tensors(t, fresh)  # ... to what a fresh build gives
    assert {k: v for k, v in meta.items() if k != "format_version"} == \
           {k: v for k, v in meta0.items() if k != "format_version"}
    out = capsys.readouterr()
    assert out.out == "" and out.err == ""  # silently
    assert _files(cache) == [path.name]  # the bad file replaced, no temporary left
    reread, _ = load_tensors(path, {"map_sha256": geom.spec.sha256, "vp": VP, "ve": VE})
    _assert_same_tensors(reread, fresh)
    S.cached_tensors(geom, VP, VE, field=False)  # and it is a hit again
    assert len(builds) == 1


def test_file_without_the_field_is_rebuilt_when_the_field_is_asked_for(cache, builds, good, fake_field):
    """A sound file at the field=True address that lacks the field (e.g. copied there) is rebuilt with it."""
    geom = geometry("l_shape")
    path = S.tensors_cache_path(geom, VP, VE, field=True)
    shutil.copyfile(_seed(good), path)
    t, meta = S.cached_tensors(geom, VP, VE, field=True)
    assert len(builds) == 1 and fake_field == ["l_shape"] and t.has_field and meta["field"] is True
    t2, _ = load_tensors(path)
    assert t2.has_field and (t2.field_values == 1).all()  # the file now holds the field
    _assert_same_tensors(t2, t)
    S.cached_tensors(geom, VP, VE, field=True)
    assert len(builds) == 1 and len(fake_field) == 1
    no_field, _ = load_tensors(S.tensors_cache_path(geom, VP, VE, field=False))
    assert not no_field.has_field  # the field=False entry is left as it was


# ----------------------------------------------------------------------------------------------
# the geometry cache (issue 13: every command rebuilt the geometry)



def test_geometry_cache_hit_equals_a_fresh_build(cache, monkeypatch):
    import precompute.build as B

    calls = []
    real = B.build_geometry
    monkeypatch.setattr(B, "build_geometry", lambda spec, on_stage=None: calls.append(spec.name) or real(spec))
    spec = resolve_map("spike")
    first = B.cached_geometry(spec)
    assert calls == ["spike"] and first.cached_from is None
    path = B.geometry_cache_path(spec)
    assert path.parent == cache and path.exists() and path.name.startswith("geometry-spike-")
    again = B.cached_geometry(resolve_map(str(bundled_map_path("spike"))))
    assert calls == ["spike"] and again.cached_from == str(path)  # a hit: no second build
    fresh = real(spec)
    assert again.summary() == fresh.summary()
    assert [r.equals(q) for r, q in zip(again.regions, fresh.regions)] == [True] * fresh.num_regions
    assert sorted(again.mvg.edges) == sorted(fresh.mvg.edges) and (again.threats == fresh.threats).all()
    assert again.geodesic.distance((5.5, 3.0), (4.5, -0.5)) == fresh.geodesic.distance((5.5, 3.0), (4.5, -0.5))


@pytest.mark.parametrize("bad", [b"", b"not a pickle", b"\x80\x05garbage"], ids=["empty", "text", "truncated"])
def test_corrupt_geometry_cache_is_rebuilt(bad, cache):
    import precompute.build as B

    spec = resolve_map("l_shape")
    path = B.geometry_cache_path(spec)
    path.parent.mkdir(parents=True)
    path.write_bytes(bad)
    geom = B.cached_geometry(spec)
    assert geom.cached_from is None and geom.num_regions == 3
    assert B.cached_geometry(spec).cached_from == str(path)  # rewritten, a hit now
    assert sorted(p.name for p in cache.iterdir()) == [path.name]  # no temporary left


def test_geometry_cache_key_follows_the_map_bytes(cache, tmp_path):
    import precompute.build as B

    src = bundled_map_path("l_shape").read_text()
    moved = tmp_path / "l_shape.geojson"
    moved.write_text(src.replace("{", "{ ", 1))  # same polygon, other bytes: another SHA-256
    assert B.geometry_cache_path(resolve_map(str(moved))) != B.geometry_cache_path(resolve_map("l_shape"))


def test_cache_command_lists_and_clears(cache, capsys):
    from pe_jax_cli import main

    assert main(["info", "l_shape"]) == 0
    assert main(["info", "l_shape"]) == 0
    assert "read from the cache" in capsys.readouterr().out
    assert main(["cache", "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert data["folder"] == str(cache) and data["kinds"]["geometry"]["files"] == 1
    assert data["kinds"]["geometry"]["bytes"] > 0
    assert main(["cache", "clear", "--map", "spike"]) == 0  # another map's files only: nothing
    assert len(list(cache.glob("geometry-*.pkl"))) == 1
    assert main(["cache", "clear"]) == 0
    assert "removed 1 file (" in capsys.readouterr().err and not list(cache.iterdir())


def test_the_guard_field_is_saved_read_back_in_slabs_and_rebuilt_when_corrupt(cache, monkeypatch):
    """simulate.with_guard_field: built once on the device (never held twice), saved, read back
    64 MB at a time into the device (here in slabs of 2 grid columns), rebuilt from a truncated file."""
    import jax

    import pe_jax.fields as F
    import pe_jax.tensors as PT

    geom = geometry("spike")
    t, _ = S.map_tensors(geom, VP, VE)
    built = []
    real = F.guard_field
    monkeypatch.setattr(F, "guard_field", lambda *a, **k: built.append(1) or real(*a, **k))
    S._GUARD_CACHE.clear()
    first = S.with_guard_field(geom, t).guard_values
    assert isinstance(first, jax.Array) and built == [1]
    (path,) = cache.glob("guard-spike-*.npy")
    gy, columns = first.shape[1], first.shape[2]
    monkeypatch.setattr(S, "GUARD_READ_BYTES", 2 * gy * columns * first.dtype.itemsize)
    S._GUARD_CACHE.clear()
    again = S.with_guard_field(geom, t)
    assert built == [1]  # read back, not rebuilt
    np.testing.assert_array_equal(np.asarray(again.guard_values), np.asarray(first))
    assert PT.to_device(again).guard_values is again.guard_values  # on the device already: not copied
    with open(path, "r+b") as f:
        f.truncate(path.stat().st_size - 4 * gy * columns)
    S._GUARD_CACHE.clear()
    rebuilt = S.with_guard_field(geom, t).guard_values
    assert built == [1, 1]
    np.testing.assert_array_equal(np.asarray(rebuilt), np.asarray(first))
