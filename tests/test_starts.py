"""Eq. 3.1 (definitions §2): escapes_at_once, the region distances behind it, and eq31_starts."""

from __future__ import annotations

import math

import numpy as np
import pytest
import shapely

from precompute import starts
from precompute.errors import PeJaxError
from precompute.starts import distances_to_regions, eq31_margin, eq31_starts, escapes_at_once


def region_at(g, xy) -> int:
    (idx,) = g.regions_containing(np.array([xy]))
    assert len(idx) == 1, f"{xy} should lie inside exactly one region"
    return int(idx[0])


def random_points(g, n, seed):
    W = g.spec.polygon
    lo, hi = np.array(W.bounds[:2]), np.array(W.bounds[2:])
    rng = np.random.default_rng(seed)
    out = np.empty((0, 2))
    while len(out) < n:
        p = rng.uniform(lo, hi, size=(4 * n, 2))
        out = np.vstack([out, p[shapely.contains_xy(W, p[:, 0], p[:, 1])]])
    return out[:n]


def one(g, e, p, vp, ve=1.0) -> bool:
    return bool(escapes_at_once(g, np.array([e], float), np.array([p], float), vp, ve)[0])


# ----------------------------------------------------------------------------------------------
# distances to regions


@pytest.mark.parametrize("name,n", [("l_shape", 40), ("spike", 40), ("zigzag4", 40), ("pillar5", 30), ("office58", 12)])
def test_region_distances_match_geodesic_to_segments(name, n, geometry):
    """d(p, R) = 0 inside R, else the exact geodesic distance to R's boundary segments."""
    g = geometry(name)
    pts = random_points(g, n, seed=7)
    # also points on partition lines and at reflex vertices
    extra = [v.xy for v in g.reflex[:8]] + [0.5 * (r.start + r.end) for r in g.rays[:8]]
    pts = np.vstack([pts, np.array(extra).reshape(-1, 2)])
    got = distances_to_regions(g, pts)
    member = starts._membership(g, pts)
    seg_a = np.concatenate([np.asarray(r.exterior.coords)[:-1] for r in g.regions])
    seg_b = np.concatenate([np.asarray(r.exterior.coords)[1:] for r in g.regions])
    owner = np.concatenate([[i] * (len(r.exterior.coords) - 1) for i, r in enumerate(g.regions)])
    d, _ = g.geodesic.to_segments(pts, seg_a, seg_b)
    ref = np.full((len(pts), g.num_regions), np.inf)
    for i in range(g.num_regions):
        ref[:, i] = d[:, owner == i].min(axis=1)
    ref[member] = 0.0
    np.testing.assert_allclose(got, ref, rtol=0, atol=1e-9 * g.spec.tol.scale)


def test_l_shape_region_distances_by_hand(geometry):
    g = geometry("l_shape")
    low, up, right = region_at(g, (0.5, 0.5)), region_at(g, (0.5, 1.5)), region_at(g, (1.5, 0.5))
    d = distances_to_regions(g, np.array([[0.5, 1.9], [0.9, 0.1], [0.25, 1.75]]))
    assert d[0, up] == 0 and d[0, low] == pytest.approx(0.9) and d[0, right] == pytest.approx(math.hypot(0.5, 0.9))
    assert d[1, low] == 0 and d[1, right] == pytest.approx(0.1) and d[1, up] == pytest.approx(0.9)
    assert d[2, right] == pytest.approx(math.hypot(0.75, 0.75))  # straight to the reflex vertex (1, 1)


# ----------------------------------------------------------------------------------------------
# hand cases


def test_l_shape_pursuer_at_reflex_vertex_nothing_escapable(geometry):
    g = geometry("l_shape")
    E = random_points(g, 200, seed=1)
    P = np.tile([1.0, 1.0], (len(E), 1))  # in all three closed regions
    assert (g.regions_containing(P[:1])[0] == [0, 1, 2]).all()
    for vp in (1e-3, 1.0, 10.0):
        assert not escapes_at_once(g, E, P, vp, 1.0).any()
        assert np.all(eq31_margin(g, E, P, vp, 1.0) == -np.inf)
    # the lower-left square sees both arms: nothing escapable from there either
    P = np.tile([0.5, 0.5], (len(E), 1))
    assert not escapes_at_once(g, E, P, 1e-3, 1.0).any()


def test_l_shape_pursuer_in_upper_arm(geometry):
    g = geometry("l_shape")
    # escapable: the right arm; its prevention regions: the right arm and the lower-left square
    P = (0.5, 1.5)
    # E in the corner square: d(E, right arm) = 0.5 = d(P, lower-left square): a tie at Vp = Ve
    assert not one(g, (0.5, 0.5), P, vp=1.0)
    assert one(g, (0.5, 0.5), P, vp=0.9)
    assert not one(g, (0.5, 0.5), P, vp=1.1)
    # d(E, right arm) = 0.1, d(P, lower-left) = 0.9: escape iff Vp < 9 Ve
    assert one(g, (0.9, 0.1), (0.5, 1.9), vp=8.9)
    assert not one(g, (0.9, 0.1), (0.5, 1.9), vp=9.1)
    assert not one(g, (0.9, 0.1), (0.5, 1.9), vp=9.0, ve=1.0)  # the tie goes to the pursuer
    # E already in the escapable region (surveillance lost): escapes at any speed
    assert one(g, (1.5, 0.5), P, vp=1e3)
    # ... unless the pursuer stands on a prevention region
    assert not one(g, (1.5, 0.5), (0.5, 1.0), vp=1e-3)


def test_pursuer_on_shared_edge_uses_all_its_regions(geometry):
    """choice: P on an edge of two regions → escapable = adjacent to neither of them."""
    g = geometry("spike")
    # x = 0 ... the ray of a is x − y + 5 = 0; (−3, 2) lies on it, between regions 0 and 2 of the spike
    P = np.array([[-3.0, 2.0]])
    regs = g.regions_containing(P)[0]
    assert len(regs) == 2
    E = random_points(g, 300, seed=3)
    Ps = np.repeat(P, len(E), axis=0)
    both = escapes_at_once(g, E, Ps, 1.0, 1.0)
    # each single-region reading flags at least as many escapes (pursuer-favourable choice)
    mE = starts._membership(g, E)
    dE = distances_to_regions(g, E, mE)
    dP = distances_to_regions(g, Ps)
    tol = starts._table(g).tol
    for j in regs:
        escapable = ~g.mvg_mat[j]
        prev = np.array([dP[:, g.mvg_mat[r]].min(axis=1) for r in range(g.num_regions)]).T
        single = (escapable[None] & ((dE + tol) < (prev - tol))).any(axis=1)
        assert not (both & ~single).any()


def test_spike_table_4_1(geometry):
    """Thesis Table 4.1: at t = 0, t_e = t_pe = 2 (no immediate escape; a slightly slower pursuer loses);
    at t = 0.5 and 1.0 (both players moving straight up) t_e < t_pe by the tabulated amounts."""
    g = geometry("spike")
    sc = g.spec.scenario("slower_evader")
    ve, vp = sc.ve, sc.vp
    assert vp == pytest.approx(5 * math.sqrt(2) / 4) and ve == 1.0
    E0, P0 = np.array(sc.evader), np.array(sc.pursuer)
    np.testing.assert_allclose(E0, [0, 4 - math.sqrt(3)])
    up_left, ray_side = region_at(g, (-3.0, 7.0)), region_at(g, (-6.0, 2.0))  # R_A, R_A' (beside ρ)
    d = distances_to_regions(g, np.array([E0, P0]))
    assert d[0, up_left] == pytest.approx(2.0)  # d(E, a) with a = (−1, 4)
    assert d[1, ray_side] / vp == pytest.approx(2.0)  # d(P, ρ) / Vp = (5/√2) / (5√2/4)
    assert eq31_margin(g, E0, P0, vp, ve)[0] == pytest.approx(0.0, abs=1e-9)
    assert not one(g, E0, P0, vp, ve)  # t_e = t_pe: the pursuer prevents the escape
    assert one(g, E0, P0, vp * (1 - 1e-6), ve)
    assert not one(g, E0, P0, vp * (1 + 1e-6), ve)
    for t, te, tpe in [(0.5, 1.5868, 1.64645), (1.0, 1.23931, 1.29289)]:
        Et, Pt = E0 + [0, ve * t], P0 + [0, vp * t]
        d = distances_to_regions(g, np.array([Et, Pt]))
        assert d[0, up_left] / ve == pytest.approx(te, abs=1e-4)
        assert d[1, ray_side] / vp == pytest.approx(tpe, abs=1e-5)
        assert eq31_margin(g, Et, Pt, vp, ve)[0] == pytest.approx(tpe - te, abs=1e-4)
        assert one(g, Et, Pt, vp, ve)


# ----------------------------------------------------------------------------------------------
# properties


@pytest.mark.parametrize("name", ["zigzag4", "pillar5", "office58"])
def test_escape_is_monotone_in_vp_and_matches_margin(name, geometry):
    g = geometry(name)
    n = 100 if name == "office58" else 600
    E, P = random_points(g, n, seed=11), random_points(g, n, seed=12)
    tol = starts._table(g).tol
    prev = first = None
    for vp in (8.0, 4.0, 2.0, 1.4, 1.0, 0.7, 0.5, 0.25):  # decreasing
        esc = escapes_at_once(g, E, P, vp, 1.0)
        margin = eq31_margin(g, E, P, vp, 1.0)
        np.testing.assert_array_equal(esc, margin > tol * (1 + 1 / vp))
        if prev is not None:
            assert not (prev & ~esc).any(), f"an escape at a faster pursuer vanished at Vp={vp}"
        prev = esc
        first = esc if first is None else first
    assert not first.all() and (prev & ~first).any()  # the sweep really changes answers


def test_escapes_when_surveillance_already_lost(geometry):
    g = geometry("zigzag4")
    E, P = random_points(g, 400, seed=5), random_points(g, 400, seed=6)
    lost = ~g.surveillance_holds_many(E, P)
    assert lost.any()
    # d(E, R) = 0 for the region E is in, which no region of P sees; the pursuer is away from its
    # prevention regions except on a null set
    assert escapes_at_once(g, E[lost], P[lost], 100.0, 1.0).all()


def test_bad_inputs_raise(geometry):
    g = geometry("l_shape")
    with pytest.raises(PeJaxError, match="outside the map"):
        escapes_at_once(g, np.array([[1.5, 1.5]]), np.array([[0.5, 0.5]]), 1.0, 1.0)
    with pytest.raises(PeJaxError, match="vp"):
        escapes_at_once(g, np.array([[0.5, 0.5]]), np.array([[0.5, 0.5]]), 0.0, 1.0)
    with pytest.raises(PeJaxError, match="same number"):
        escapes_at_once(g, np.zeros((2, 2)) + 0.5, np.zeros((1, 2)) + 0.5, 1.0, 1.0)
    assert escapes_at_once(g, np.zeros((0, 2)), np.zeros((0, 2)), 1.0, 1.0).shape == (0,)


# ----------------------------------------------------------------------------------------------
# sampling


def check_starts(g, E, P, n, vp, ve):
    assert E.shape == P.shape == (n, 2)
    W = g.spec.polygon
    assert shapely.contains_xy(W, E[:, 0], E[:, 1]).all() and shapely.contains_xy(W, P[:, 0], P[:, 1]).all()
    assert g.surveillance_holds_many(E, P).all()
    assert not escapes_at_once(g, E, P, vp, ve).any()


def test_eq31_starts_zigzag4_quick(geometry):
    g = geometry("zigzag4")
    E, P = eq31_starts(g, 512, 1.0, 1.0, np.random.default_rng(0))
    check_starts(g, E, P, 512, 1.0, 1.0)
    E2, P2 = eq31_starts(g, 512, 1.0, 1.0, np.random.default_rng(0))
    np.testing.assert_array_equal(E, E2)
    np.testing.assert_array_equal(P, P2)
    # spread over the map, not stuck in one place
    assert E[:, 0].std() > 1 and P[:, 1].std() > 1


def test_eq31_starts_office58_small(geometry):
    g = geometry("office58")
    E, P = eq31_starts(g, 64, 2.0, 1.0, 3)
    check_starts(g, E, P, 64, 2.0, 1.0)


def test_eq31_starts_raises_when_too_few(geometry):
    g = geometry("zigzag4")
    with pytest.raises(PeJaxError, match=r"found \d+ of 100 start pairs"):
        eq31_starts(g, 100, 1e-4, 1.0, np.random.default_rng(0), max_tries=5000)
    with pytest.raises(starts.StartSamplingError):
        eq31_starts(g, 10, 1.0, 1.0, np.random.default_rng(0), max_tries=0)
    assert eq31_starts(g, 0, 1.0, 1.0, 0)[0].shape == (0, 2)


@pytest.mark.slow
def test_eq31_starts_office58_4096(geometry):
    # speed is a benchmark's business, not a test's: this checks a full-size draw is valid
    g = geometry("office58")
    E, P = eq31_starts(g, 4096, 1.0, 1.0, np.random.default_rng(0))
    check_starts(g, E, P, 4096, 1.0, 1.0)
