"""The L-shape and the spike of definitions §2 / issue 2, computed by hand."""

import math

import numpy as np
import pytest

from precompute.geometry import SECTOR_A, SECTOR_B, SECTOR_M, SECTOR_OUTSIDE
from precompute.threats import DIR_CCW, DIR_CW


def region_at(g, xy):
    (idx,) = [r for r in g.regions_containing(np.array([xy]))]
    assert len(idx) == 1, f"{xy} should lie inside exactly one region"
    return int(idx[0])


def test_l_shape_frame_rays_regions(geometry):
    g = geometry("l_shape")
    (v,) = g.reflex
    np.testing.assert_allclose(v.xy, [1, 1])
    np.testing.assert_allclose(v.e_a, [0, 1])
    np.testing.assert_allclose(v.e_b, [1, 0])
    assert v.sweep == pytest.approx(1.5 * math.pi)
    np.testing.assert_allclose(g.ray(0, "a").end, [1, 0])
    np.testing.assert_allclose(g.ray(0, "b").end, [0, 1])
    # sectors: A = upper arm, M = lower-left square, B = right arm
    assert v.sector_of(np.array([-1.0, 1.0])) == SECTOR_A
    assert v.sector_of(np.array([-1.0, -1.0])) == SECTOR_M
    assert v.sector_of(np.array([1.0, -1.0])) == SECTOR_B
    assert v.sector_of(np.array([1.0, 1.0])) == SECTOR_OUTSIDE
    assert g.num_regions == 3
    low, up, right = region_at(g, (0.5, 0.5)), region_at(g, (0.5, 1.5)), region_at(g, (1.5, 0.5))
    edges = {frozenset(e) for e in g.mvg.edges() if e[0] != e[1]}
    assert edges == {frozenset((low, up)), frozenset((low, right))}


def test_l_shape_threats(geometry):
    g = geometry("l_shape")
    up, right, low = region_at(g, (0.5, 1.5)), region_at(g, (1.5, 0.5)), region_at(g, (0.5, 0.5))
    # from the upper arm, rounding (1,1) ccw enters the right arm, which the upper arm cannot see
    assert g.threats[up, 0, DIR_CCW]
    ray = g.prevention_ray(0, DIR_CCW)
    np.testing.assert_allclose([ray.start, ray.end], [[1, 1], [0, 1]])
    assert not g.threats[up, 0, DIR_CW]
    assert g.threats[right, 0, DIR_CW] and not g.threats[right, 0, DIR_CCW]
    np.testing.assert_allclose(g.prevention_ray(0, DIR_CW).end, [1, 0])
    assert not g.threats[low].any()  # the lower-left square sees everything


def test_l_shape_surveillance_ground_truth(geometry):
    g = geometry("l_shape")
    assert g.surveillance_holds((0.5, 1.5), (0.5, 0.5))
    assert not g.surveillance_holds((0.5, 1.5), (1.5, 0.5))
    # closed regions: a pursuer on the ray (1,1)→(0,1) belongs to both left regions
    assert g.surveillance_holds((1.5, 0.5), (0.5, 1.0))


def test_spike_reflex_vertices_and_distances(geometry):
    g = geometry("spike")
    xy = {tuple(v.xy) for v in g.reflex}
    assert xy == {(-1.0, 4.0), (1.0, 4.0)}
    a = next(v for v in g.reflex if tuple(v.xy) == (-1.0, 4.0))
    assert g.geodesic.distance((0.0, 4.0 - math.sqrt(3.0)), a.xy) == pytest.approx(2.0, abs=1e-12)
    ray = g.ray(a.index, "a")  # along −e_a = (−1, −1)/√2
    np.testing.assert_allclose(ray.direction, np.array([-1.0, -1.0]) / math.sqrt(2), atol=1e-12)
    np.testing.assert_allclose(ray.end, [-6.0, -1.0], atol=1e-12)
    d, x = g.geodesic.to_segment((0.0, 0.0), ray.start, ray.end)
    assert d == pytest.approx(5 / math.sqrt(2), abs=1e-12)
    np.testing.assert_allclose(x, [-2.5, 2.5], atol=1e-12)


def test_spike_leg_directions(geometry):
    g = geometry("spike")
    a = next(v.index for v in g.reflex if tuple(v.xy) == (-1.0, 4.0))
    b = next(v.index for v in g.reflex if tuple(v.xy) == (1.0, 4.0))
    assert g.legs[(a, b)] == ("ccw", "ccw")
    assert g.legs[(b, a)] == ("cw", "cw")


def test_spike_geodesic_path_bends_at_reflex_vertex(geometry):
    g = geometry("spike")
    d, path = g.geodesic.path((-3.0, 7.0), (3.0, 7.0))
    np.testing.assert_allclose(path, [[-3, 7], [-1, 4], [1, 4], [3, 7]], atol=1e-12)
    assert d == pytest.approx(2 * math.hypot(2, 3) + 2, abs=1e-12)


def test_l_shape_escapable_and_prevention_regions_eq_3_1(geometry):
    from precompute.threats import escapable_regions, prevention_regions

    g = geometry("l_shape")
    low, up, right = region_at(g, (0.5, 0.5)), region_at(g, (0.5, 1.5)), region_at(g, (1.5, 0.5))
    # a pursuer in the upper arm cannot see the right arm: that is the escapable region ...
    assert set(escapable_regions(g.mvg_mat, up)) == {right}
    # ... and a pursuer anywhere in the lower-left square or the right arm itself prevents it
    assert set(prevention_regions(g.mvg_mat, right)) == {low, right}
    assert set(escapable_regions(g.mvg_mat, low)) == set()
