"""The reference's eq. 3.1 guard and escape accounting (docs/step.md "The eq. 3.1 guard",
"Escape accounting"), checked by hand and against precompute.starts."""

from __future__ import annotations

import math
from functools import cache

import numpy as np
import pytest

from pe_jax.spec import RunSpec
from precompute import starts
from precompute.omega import compute_omega
from sims.reference import REGION_DASHES, Reference

SQ5 = math.sqrt(5)


@pytest.fixture(scope="module")
def reference(geometry):
    """reference(name, vp, ve, dt, steps, **kw) → a Reference on that map (Ω-borders built once per ratio)."""

    @cache
    def omega(name: str, ratio: float):
        return compute_omega(geometry(name), ratio)

    def build(name: str, vp: float = 1.0, ve: float = 1.0, dt: float = 0.05, steps: int = 100, **kw) -> Reference:
        return Reference(geometry(name), omega(name, vp / ve), RunSpec(vp=vp, ve=ve, dt=dt, steps=steps, **kw))

    return build


def points_in_w(geom, n: int, rng) -> np.ndarray:
    """n points uniform in W (rejection from the bounding box)."""
    poly = geom.spec.polygon
    lo, hi = np.array(poly.bounds[:2]), np.array(poly.bounds[2:])
    out = []
    while len(out) < n:
        p = rng.uniform(lo, hi)
        if geom.spec.contains(p):
            out.append(p)
    return np.array(out)


# ----------------------------------------------------------------------------------------------
# the guard slack


def test_guard_slack_by_hand(reference):
    # l_shape: regions 0 = [0,1]² (lower left), 1 = [0,1]×[1,2] (upper arm), 2 = [1,2]×[0,1] (right
    # arm); the MVG joins 0–1 and 0–2 only. A pursuer at P = (1.5, 0.5) (region 2) can only lose the
    # evader to region 1, whose prevention regions are 0 and 1: d(P, Prev(1)) = d(P, region 0) = 0.5
    # (straight to x = 1; region 1's nearest point (1, 1) is √0.5 away). E = (0.2, 0.3) is 0.7 below
    # region 1, so at Vp/Ve = 1.5 the guard slack is 0.7·1.5 − 0.5 = 0.55.
    ref = reference("l_shape", vp=1.5, ve=1.0, guard="eq31")
    assert ref.guard_slack([0.2, 0.3], [[1.5, 0.5]])[0] == pytest.approx(0.55, abs=1e-12)
    # an evader already in region 1: d(E, 1) = 0, the slack is −d(P, Prev(1)) = −0.5
    assert ref.guard_slack([0.5, 1.5], [[1.5, 0.5]])[0] == pytest.approx(-0.5, abs=1e-12)
    # a pursuer in region 0 (or on its shared edge x = 1) sees every region: nothing escapable, +inf
    assert ref.guard_slack([0.2, 0.3], [[0.5, 0.5], [1.0, 0.5]]).tolist() == [math.inf, math.inf]
    # spike (regions: 0 left triangle, 1 left pocket y > 4, 2 middle, 3 right pocket, 4 right
    # triangle; reflex a = (−1, 4), b = (1, 4)). P = (6.5, 0) is in region 4, which sees all but
    # region 1 (prevention regions 0 and 1). Its nearest point of both is a: |P a| = √(7.5² + 4²) = 8.5.
    # E = (5, 6) in the right pocket reaches region 1 only round the spike: E → b → a, √20 + 2. At
    # Vp/Ve = 1.5 the slack is 1.5(√20 + 2) − 8.5 = 3√5 − 5.5 ≈ 1.2082.
    ref = reference("spike", vp=1.5, ve=1.0, guard="eq31")
    assert ref.guard_slack([5.0, 6.0], [[6.5, 0.0]])[0] == pytest.approx(3 * SQ5 - 5.5, abs=1e-12)
    # the pieces: d(E, R) and d(P, Prev(R)) for region 1
    g = ref.geom
    assert starts.distances_to_regions(g, [[5.0, 6.0]])[0, 1] == pytest.approx(2 * SQ5 + 2, abs=1e-12)
    assert starts.prevention_distances(g, [[6.5, 0.0]])[0, 1] == pytest.approx(8.5, abs=1e-12)
    assert starts.escapable_regions(g, [[6.5, 0.0]])[0].tolist() == [False, True, False, False, False]


@pytest.mark.parametrize("name,vp", [("l_shape", 1.0), ("spike", 2.4), ("zigzag4", 1.5), ("pillar5", 1.3)])
def test_guard_slack_is_minus_vp_times_the_eq31_margin(name, vp, geometry, reference):
    g = geometry(name)
    ref = reference(name, vp=vp, ve=1.0)  # computed whatever spec.guard says
    rng = np.random.default_rng(11)
    P = points_in_w(g, 40, rng)
    for E in points_in_w(g, 5, rng):
        want = -vp * starts.eq31_margin(g, np.repeat(E[None], len(P), axis=0), P, vp, 1.0)
        got = ref.guard_slack(E, P)
        assert got.shape == (len(P),)
        finite = np.isfinite(want)
        assert np.array_equal(np.isinf(got), ~finite) and (got[~finite] > 0).all()
        assert np.allclose(got[finite], want[finite], rtol=0, atol=1e-9 * g.spec.tol.scale)
        assert np.array_equal(starts.guard_slacks(g, E, P, vp, 1.0), got)


# ----------------------------------------------------------------------------------------------
# the guarded S set and the s_set pursuer

SPIKE_START = ([5.5, 3.0], [4.5, -0.5])
SPIKE_WAYPOINTS = ((5.5, 6.0),)


def test_guarded_pursuer_moves_to_the_best_score_of_s_g(reference):
    ref = reference("spike", vp=2.4, ve=1.0, dt=0.05, steps=30, evader="waypoints", waypoints=SPIKE_WAYPOINTS,
                    guard="eq31")
    res = ref.run(*SPIKE_START)
    tol = ref.tol
    constrained = 0
    for t in range(1, 31):
        (E_new, P_new), P = res["path"][t], res["path"][t - 1][1]
        P_step, s_empty, slack, det = ref.pursuer_step(E_new, P)
        assert np.array_equal(P_step, P_new)
        score = det["score"]
        assert np.array_equal(score, np.minimum(det["min_slack"], det["guard_slack"]))
        assert np.array_equal(det["guard_slack"], ref.guard_slack(E_new, det["candidates"]))
        assert np.array_equal(det["in_s"], det["region_ok"] & (score >= -tol))
        assert s_empty == (not det["in_s"].any()) == res["step_s_empty"][t - 1]
        k = det["chosen"]
        pool = np.where(det["in_s"], score, -np.inf) if det["in_s"].any() else score
        assert score[k] >= pool.max() - tol and det["in_s"][k] == det["in_s"].any()
        assert k == int(np.flatnonzero(pool >= pool.max() - tol)[0])  # the lowest index within tol
        assert slack == score[k] == res["step_slack"][t - 1]
        constrained += bool((det["guard_slack"] < det["min_slack"]).any())
    assert constrained  # the guard binds somewhere: the test is not vacuous


def test_spike_waypoint_escape_of_the_thesis_pursuer_is_prevented_by_the_guard(reference):
    # the evader walks straight up from (5.5, 3) into the right pocket (region 3, seen only from region
    # 4). Eq. 5.1 alone does not keep the s_set pursuer in region 4 (no eq. 5.1 threat describes
    # crossing the ray b → (7, 4) far from b): it escapes at step 21, type 1, from inside S. The guarded
    # pursuer keeps eq. 3.1 for region 3 and never loses it.
    runs = {}
    for guard in ("none", "eq31"):
        ref = reference("spike", vp=2.4, ve=1.0, dt=0.05, steps=80, evader="waypoints",
                        waypoints=SPIKE_WAYPOINTS, guard=guard)
        runs[guard] = res = ref.run(*SPIKE_START)
        print(f"spike waypoints, guard {guard}: escape step {res['escape_step']} ({res['escape_kind'] or '-'}), "
              f"S-empty steps {res['s_empty_steps']}, min slack {res['min_slack']:.6g}, "
              f"slack before escape {res['slack_before_escape']:.6g}, final P {res['final_P']}")
    a, b = runs["none"], runs["eq31"]
    assert a["start_in_s"] and a["start_guarded"] and b["start_guarded"]
    assert a["escape_step"] == 21 and a["escape_kind"] == "type1" and a["escape_region"] == 3
    assert a["in_s_before_escape"] and a["slack_before_escape"] == a["step_slack"][19] > 0
    assert a["first_s_empty_step"] == 21 and a["first_s_empty_cause"] == "region"
    assert not b["escaped"] and b["s_empty_steps"] == 0 and b["min_slack"] >= -ref.tol
    assert math.isnan(b["slack_before_escape"]) and not b["in_s_before_escape"]
    assert np.array_equal(b["final_E"], SPIKE_WAYPOINTS[0])  # the evader got to its waypoint (step 60)


def test_s_empty_cause_guard(reference):
    # l_shape, Vp = Ve: E = (0.27, 0.81) is 0.19 below the upper arm (region 1), P = (1.49, 0.25) in the
    # right arm is 0.49 from region 0 (region 1's nearest prevention region). Eq. 5.1 holds at the start
    # (start_in_s) but eq. 3.1 does not: guard slack 0.19 − 0.49 = −0.3; one step of 0.05 gains at
    # most 0.05, so every candidate fails the guard while all satisfy eq. 5.1: cause "guard".
    ref = reference("l_shape", dt=0.05, steps=5, evader="static", pursuer="s_set", guard="eq31")
    E, P = [0.27, 0.81], [1.49, 0.25]
    assert ref.guard_slack(E, [P])[0] == pytest.approx(-0.3, abs=1e-12)
    assert ref.start_in_s(E, P) and not ref.start_guarded(E, P)
    s = ref.s_set(E, P)
    assert s.region_ok.all() and (s.min_slack >= -ref.tol).all() and s.s_empty
    assert s.guard_slack.max() == pytest.approx(-0.25, abs=1e-12)
    assert ref.s_empty_cause(s) == "guard"
    res = ref.run(E, P)
    assert res["first_s_empty_step"] == 1 and res["first_s_empty_cause"] == "guard"
    assert res["step_slack"][0] == pytest.approx(-0.25, abs=1e-12)  # the score of the point moved to
    # without the guard the same step is in S
    ref0 = reference("l_shape", dt=0.05, steps=5, evader="static", pursuer="s_set")
    assert not ref0.s_set(E, P).s_empty and ref0.run(E, P)["first_s_empty_step"] == -1
    assert ref0.s_empty_cause(ref0.s_set(E, P)) == ""


@pytest.mark.parametrize("pursuer", ["follow", "static", "classic"])
def test_other_pursuers_get_the_score_of_the_point_moved_to(pursuer, reference):
    ref = reference("l_shape", dt=0.05, pursuer=pursuer, guard="eq31")
    E, P = np.array([0.27, 0.86]), np.array([1.49, 0.25])
    P_new, _, slack, det = ref.pursuer_step(E, P)
    want = min(ref.min_slack(P_new, det["constraints"]), ref.guard_slack(E, [P_new])[0])
    assert slack == pytest.approx(want, abs=1e-12) and slack < ref.min_slack(P_new, det["constraints"])


# ----------------------------------------------------------------------------------------------
# the adversary's region dashes


def test_region_first_point_by_hand(reference, geometry):
    ref = reference("spike", guard="eq31")
    g = geometry("spike")
    # to the right pocket from the left one: round a, then b (b is a corner of region 3)
    assert np.array_equal(starts.region_first_point(g, [-5.0, 6.0], 3, ref.tol), [-1.0, 4.0])
    assert np.array_equal(starts.region_first_point(g, [-1.0, 4.0], 3, ref.tol), [1.0, 4.0])
    # on the region's boundary already: towards its vertex average (into the interior, to escape)
    centre = np.asarray(g.regions[3].exterior.coords)[:-1].mean(axis=0)
    assert np.array_equal(starts.region_first_point(g, [1.0, 4.0], 3, ref.tol), centre)
    # l_shape: straight up to the upper arm's nearest point
    g = geometry("l_shape")
    assert np.allclose(starts.region_first_point(g, [0.27, 0.81], 1, 1e-9), [0.27, 1.0], atol=1e-15)


def test_region_dash_approaches_its_region_by_l_per_step(reference, geometry):
    # spike, from the left pocket to the right one: E → a → b, 2√5 + 2 long. Every step gains L = 0.1,
    # except the one that ends on the bend a (it stops there, 2√5 − 4.4 ≈ 0.072); then it stays on b.
    ref = reference("spike", dt=0.1, guard="eq31")
    g = geometry("spike")
    E, d = np.array([-5.0, 6.0]), []
    for _ in range(70):
        d.append(starts.distances_to_regions(g, E[None])[0, 3])
        E_next = ref.toward_region(E, 3, 0.1)
        assert np.linalg.norm(E_next - E) <= 0.1 + 1e-12 and g.spec.contains(E_next)
        E = E_next
    gain = -np.diff(d)
    assert d[0] == pytest.approx(2 * SQ5 + 2, abs=1e-12)
    moving = np.flatnonzero(gain > 0)
    assert len(moving) == 65 and moving[-1] == 64  # ⌈10·2√5⌉ = 45 steps to a, then 20 to b
    assert np.allclose(np.delete(gain[:65], 44), 0.1, atol=1e-12)
    assert gain[44] == pytest.approx(2 * SQ5 - 4.4, abs=1e-12)
    # from b (in region 3, closed, on its boundary) on towards the region's vertex average: d stays 0
    # and the evader goes into the region's interior (5 more legs of 0.1)
    centre = np.asarray(g.regions[3].exterior.coords)[:-1].mean(axis=0)
    assert (gain[65:] == 0).all()
    assert np.linalg.norm(E - [1.0, 4.0]) == pytest.approx(0.5, abs=1e-9)
    assert np.linalg.norm(centre - E) < np.linalg.norm(centre - [1.0, 4.0])


def test_region_dash_targets_are_the_g_least_gaps_in_index_order(reference):
    ref = reference("zigzag4", vp=1.5, guard="eq31")
    rng = np.random.default_rng(3)
    g = ref.geom
    checked = 0
    for E, P in zip(points_in_w(g, 30, rng), points_in_w(g, 30, rng)):
        targets, regs, gaps = ref.region_dash_targets(E, P, REGION_DASHES)
        esc = np.flatnonzero(starts.escapable_regions(g, P[None])[0])
        assert np.array_equal(regs, esc)
        dE = starts.distances_to_regions(g, E[None])[0]
        dprev = starts.prevention_distances(g, P[None])[0]
        assert np.allclose(gaps, dE[esc] / 1.0 - dprev[esc] / 1.5, atol=1e-12)
        want = sorted(int(r) for r in esc[np.argsort(gaps, kind="stable")[:REGION_DASHES]])
        assert targets == want
        checked += len(esc) > REGION_DASHES
    assert checked >= 5  # more escapable regions than options: a real selection


def test_adversary_takes_a_feasible_region_escape(reference):
    # the case of test_s_empty_cause_guard: the threat at (1, 1) is not feasible (t_e ≈ 0.754 ≥ t_pe =
    # 0.49) but region 1 is 0.19 away and its prevention region 0.49: gap −0.3, a region escape.
    ref = reference("l_shape", dt=0.05, evader="adversary", guard="eq31")
    E, P = np.array([0.27, 0.81]), np.array([1.49, 0.25])
    times = ref.threat_times(E, P)
    assert len(times) == 1 and times[0][2] >= times[0][3]
    targets, _, gaps = ref.region_dash_targets(E, P)
    assert targets == [1] and gaps.tolist() == pytest.approx([-0.3], abs=1e-12)
    E1, _, o = ref.plan_step(E, P, -1)
    H = ref.spec.evader_headings
    assert o == 1 + H + len(times) + 0
    assert np.allclose(E1, [0.27, 0.86], atol=1e-15)
    # without the guard the adversary has no region dashes and does something else
    ref0 = reference("l_shape", dt=0.05, evader="adversary")
    _, _, o0 = ref0.plan_step(E, P, -1)
    assert o0 < 1 + H + len(times)


def test_adversary_options_and_reply_values_with_the_guard(reference):
    # spike, both in the middle: no feasible escape; options: stay, 16 headings, the threat dashes and
    # the region dashes; each reply value is the best score (min slack ∧ guard slack) of a candidate
    ref = reference("spike", vp=2.4, ve=1.0, dt=0.05, evader="adversary", guard="eq31")
    E, P = np.array([3.0, 1.0]), np.array([0.0, 0.0])
    times = ref.threat_times(E, P)
    targets, regs, gaps = ref.region_dash_targets(E, P)
    j = ref._urgent(times)
    assert not (j >= 0 and times[j][2] < times[j][3] - ref.time_tol) and gaps.min() >= -ref.time_tol
    assert len(targets) == min(REGION_DASHES, len(regs)) > 0
    seen = {}
    inner = ref.reply_values

    def spy(options, P_):
        seen["options"] = np.array(options)
        seen["values"] = inner(options, P_)
        return seen["values"]

    ref.reply_values = spy
    E1, _, o = ref.plan_step(E, P, -1)
    opts, vals = seen["options"], seen["values"]
    H = ref.spec.evader_headings
    assert len(opts) == 1 + H + len(times) + len(targets)
    for k, r in enumerate(targets):
        assert np.array_equal(opts[1 + H + len(times) + k], ref.toward_region(E, r, 0.05))
    assert np.array_equal(E1, opts[o]) and o == int(np.flatnonzero(vals <= vals.min() + ref.tol)[0])
    for Eo, v in zip(opts[[0, 5, -1]], vals[[0, 5, -1]]):
        s = ref.s_set(Eo, P)
        assert v == pytest.approx(np.where(s.region_ok, s.score, -np.inf).max(), abs=1e-12)


# ----------------------------------------------------------------------------------------------
# escape accounting and guard "none"


def test_escape_at_step_one_reports_the_starts_slack(reference):
    # l_shape: the evader starts in the upper arm, the static pursuer in the right arm: escape at step 1
    for guard in ("none", "eq31"):
        ref = reference("l_shape", dt=0.05, steps=10, pursuer="static", guard=guard)
        E, P = [0.5, 1.5], [1.5, 0.5]
        res = ref.run(E, P, z=np.zeros(10))
        assert res["escape_step"] == 1
        m = ref.min_slack(P, ref.constraints(E, P))
        guard_slack = ref.guard_slack(E, [P])[0]
        assert guard_slack == pytest.approx(-0.5, abs=1e-12)  # E is in region 1 already: −d(P, region 0)
        assert res["start_guarded"] is False and res["start_in_s"] is False
        assert res["slack_before_escape"] == (m if guard == "none" else min(m, guard_slack))
        assert res["in_s_before_escape"] is False


@pytest.mark.parametrize("evader,pursuer", [("random_walk", "s_set"), ("adversary", "s_set"),
                                            ("shortest_escape", "classic"), ("waypoints", "follow")])
def test_guard_none_is_the_default_and_changes_nothing(evader, pursuer, reference):
    kw = {"vp": 1.5, "ve": 1.0, "dt": 0.1, "steps": 25, "evader": evader, "pursuer": pursuer,
          "waypoints": ((5.5, 6.0), (-5.0, 6.0)) if evader == "waypoints" else ()}
    a = reference("spike", **kw).run([2.0, 1.0], [-1.0, 0.0], 0.4, np.random.default_rng(1).standard_normal(25),
                                     trace_stride=5)
    b = reference("spike", guard="none", **kw).run([2.0, 1.0], [-1.0, 0.0], 0.4,
                                                    np.random.default_rng(1).standard_normal(25), trace_stride=5)
    for k in ("escape_step", "first_s_empty_step", "first_s_empty_cause", "s_empty_steps", "min_slack",
              "start_in_s", "start_guarded", "escape_kind", "in_s_before_escape", "evader_choice",
              "step_s_empty", "step_slack"):
        assert np.array_equal(a[k], b[k]), k
    assert np.array_equal(a["slack_before_escape"], b["slack_before_escape"], equal_nan=True)
    assert all(np.array_equal(x[0], y[0]) and np.array_equal(x[1], y[1]) for x, y in zip(a["path"], b["path"]))
    assert a["first_s_empty_cause"] in ("", "region", "threat")


def test_guard_none_numbers_are_the_thesis_pursuers(reference):
    # recorded before the guard existed: the spike waypoint case of the unguarded s_set pursuer
    ref = reference("spike", vp=2.4, ve=1.0, dt=0.05, steps=40, evader="waypoints", waypoints=SPIKE_WAYPOINTS)
    res = ref.run(*SPIKE_START)
    assert res["escape_step"] == 21 and res["min_slack"] == pytest.approx(8.778829798118089, rel=1e-12)
    assert np.allclose(res["final_P"], [3.19880529, 1.42657281], atol=1e-8)


def test_unknown_guard_is_refused(reference):
    with pytest.raises(ValueError, match="unknown guard"):
        reference("l_shape", guard="nope")
