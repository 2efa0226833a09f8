"""MapTensors: contents agree with the geometry, files round-trip, stale and corrupt files are refused."""

import numpy as np
import pytest

from precompute import omega as O
from precompute import maptensors as MT
from precompute import tensors as T


@pytest.fixture(scope="module")
def spike_tensors(geometry):
    g = geometry("spike")
    return g, T.build_tensors(g, O.compute_omega(g, 1.5))


def test_half_planes_describe_the_regions(spike_tensors):
    g, t = spike_tensors
    hp = t.region_halfplanes
    for j, r in enumerate(g.regions):
        c = np.array(r.centroid.coords[0])
        assert (hp[j, :, :2] @ c <= hp[j, :, 2]).all()
        outside = c + 100.0
        assert not (hp[j, :, :2] @ outside <= hp[j, :, 2]).all()


def test_omega_from_reflex_matches_point_segment_geodesics(spike_tensors):
    g, t = spike_tensors
    res = O.compute_omega(g, 1.5)
    for (v, d) in res.masks:
        segs = res.segments((v, d))
        a, b = np.array([s[0] for s in segs]), np.array([s[1] for s in segs])
        for u in range(g.num_reflex):
            dist, _ = g.geodesic.to_segments(g.reflex[u].xy[None], a, b)
            assert t.omega_from_reflex[u, v, d] == pytest.approx(dist.min(), abs=1e-12)


def test_round_trip_and_refusals(tmp_path, spike_tensors):
    g, t = spike_tensors
    p = tmp_path / "spike.npz"
    MT.save_tensors(p, t, {"map_sha256": g.spec.sha256, "vp": 1.5, "ve": 1.0})
    back, meta = MT.load_tensors(p, {"map_sha256": g.spec.sha256, "vp": 1.5, "ve": 1.0})
    assert meta["format_version"] == MT.FORMAT_VERSION
    for f in ("mvg", "threats", "omega_mask", "omega_from_reflex"):
        np.testing.assert_array_equal(getattr(back, f), getattr(t, f))
    with pytest.raises(MT.ArtifactError, match="stale.*vp"):
        MT.load_tensors(p, {"vp": 1.2})
    with pytest.raises(MT.ArtifactError, match="stale.*map_sha256"):
        MT.load_tensors(p, {"map_sha256": "0" * 64})
    bad = tmp_path / "bad.npz"
    bad.write_bytes(p.read_bytes()[:100])
    with pytest.raises(MT.ArtifactError, match="corrupt"):
        MT.load_tensors(bad)
    with pytest.raises(MT.ArtifactError, match="not found"):
        MT.load_tensors(tmp_path / "missing.npz")
    np.savez(tmp_path / "foreign.npz", x=np.zeros(3))
    with pytest.raises(MT.ArtifactError, match="metadata"):
        MT.load_tensors(tmp_path / "foreign.npz")


def test_region_grid_threats_are_each_cells_threats_in_order(geometry, monkeypatch):
    """Each region-grid cell's threat list holds the threats its regions hold together, ascending in
    2v + δ and padded with −1, and max_threats (the threat slots' static size) is the most a
    cell holds: taken a few cells at a time, against a plain loop over the cells."""
    g = geometry("office58")
    grid, _ = T.region_grid(g)
    monkeypatch.setattr(T, "THREAT_BLOCK_BYTES", 1000)  # blocks of a cell or two
    slots = T.region_grid_threat_slots(g.threats, grid)
    assert slots.dtype == np.int16 and slots.shape[:2] == grid.shape[:2]
    most = 0
    for cell, listed in zip(grid.reshape(-1, grid.shape[-1]), slots.reshape(-1, slots.shape[-1])):
        regions = [r for r in cell if r >= 0]
        held = np.flatnonzero(np.logical_or.reduce(g.threats[regions], axis=0)) if regions else np.zeros(0, int)
        most = max(most, len(held))
        assert listed.tolist() == held.tolist() + [-1] * (len(listed) - len(held))
    assert slots.shape[-1] == most > 0


def test_guard_quantum_bounds_every_geodesic_distance(geometry):
    """One guard code is the map's longest geodesic distance over GUARD_CODE_MAX or more: between
    random points of W no distance needs more codes than there are."""
    import shapely

    g = geometry("zigzag4")
    xmin, ymin, xmax, ymax = g.spec.polygon.bounds
    xy = np.random.default_rng(2).uniform((xmin, ymin), (xmax, ymax), (600, 2))
    xy = xy[shapely.contains_xy(g.spec.polygon, xy[:, 0], xy[:, 1])]
    longest = g.geodesic.distances(xy, xy).max()
    assert longest <= MT.GUARD_CODE_MAX * T.guard_quantum(g) < 4 * longest
