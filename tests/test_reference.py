"""Hand checks of the reference step (sims/reference.py, docs/step.md)."""

from __future__ import annotations

import math
from functools import lru_cache

import numpy as np
import pytest

from pe_jax.spec import RunSpec
from precompute.geometry import SECTOR_A, SECTOR_B, SECTOR_M
from precompute.omega import compute_omega
from sims import reference as reference_module
from sims.reference import Reference


@pytest.fixture(scope="module")
def reference(geometry):
    """reference(name, vp, ve, dt, steps, **kw) → a Reference on that map (Ω-borders built once per ratio)."""

    @lru_cache(maxsize=None)
    def omega(name: str, ratio: float):
        return compute_omega(geometry(name), ratio)

    def build(name: str, vp: float = 1.0, ve: float = 1.0, dt: float = 0.05, steps: int = 100, **kw) -> Reference:
        return Reference(geometry(name), omega(name, vp / ve), RunSpec(vp=vp, ve=ve, dt=dt, steps=steps, **kw))

    return build


@pytest.fixture(scope="module")
def spike(geometry, reference):
    """spike(**kw) → (the Reference of the spike's slower_evader scenario, the scenario)."""

    def build(**kw) -> tuple[Reference, object]:
        sc = geometry("spike").spec.scenario("slower_evader")
        assert math.isclose(sc.vp, 5 * math.sqrt(2) / 4) and sc.ve == 1.0
        return reference("spike", vp=sc.vp, ve=sc.ve, **kw), sc

    return build


def z_normals(steps: int, seed: int = 0) -> np.ndarray:
    return np.random.default_rng(seed).standard_normal(steps)


# ----------------------------------------------------------------------------------------------
# whole trajectories


def test_l_shape_pursuer_at_reflex_vertex_never_loses_the_evader(geometry, reference):
    ref = reference("l_shape", dt=0.05, steps=300, pursuer="static")
    res = ref.run([0.5, 1.5], [1.0, 1.0], heading0=0.3, z=z_normals(300, seed=1))
    assert not res["escaped"] and res["escape_step"] == -1
    assert res["los_lost_step"] == -1  # (1, 1) sees all of the L
    assert np.array_equal(res["final_P"], [1.0, 1.0])
    spec = geometry("l_shape").spec
    assert len(res["path"]) == 301
    assert all(spec.contains(E) for E, _ in res["path"])
    # the walk visits both arms, so the test is not vacuous
    xs = np.array([E for E, _ in res["path"]])
    assert (xs[:, 1] > 1).any() and (xs[:, 0] > 1).any()


def test_l_shape_pursuer_in_right_arm_evader_in_upper_arm_escapes_at_step_1(reference):
    # Upper arm (A) and right arm (B) are not MVG-adjacent. docs/step.md checks surveillance only on
    # the states after a step (step numbers count from 1), so the start is not "escape step 0":
    # the evader moves 0.05 and stays in the upper arm, the static pursuer stays, the check fails.
    ref = reference("l_shape", dt=0.05, steps=50, pursuer="static")
    res = ref.run([0.5, 1.5], [1.5, 0.5], z=z_normals(50))
    assert res["start_surveilled"] is False
    assert res["escaped"] and res["escape_step"] == 1
    assert res["los_lost_step"] == 1
    # absorbing: nothing moves after the escape
    E1, P1 = res["path"][1]
    assert all(np.array_equal(E, E1) and np.array_equal(P, P1) for E, P in res["path"][1:])
    assert np.array_equal(res["final_E"], E1)


def test_spike_s_set_pursuer_keeps_a_static_evader_for_200_steps(spike):
    ref, sc = spike(dt=0.05, steps=200, evader="static", pursuer="s_set")
    res = ref.run(sc.evader, sc.pursuer)
    assert not res["escaped"] and res["escape_step"] == -1
    assert res["s_empty_steps"] == 0 and res["first_s_empty_step"] == -1
    assert res["min_slack"] >= -ref.tol
    assert np.array_equal(res["final_E"], sc.evader)
    assert all(ref.surveillance(E, P) for E, P in res["path"])


def test_spike_scenario_is_a_tie_at_the_start(spike):
    # definitions §7: d(E, a) = 2 and the pursuer is 5/√2 = 2·Vp from the prevention ray: slack 0.
    ref, sc = spike()
    cons = ref.constraints(sc.evader, sc.pursuer)
    assert len(cons) == 2  # (b, ccw) and (a, cw), by symmetry
    for _, _, bound in cons:
        assert math.isclose(bound, 2 * sc.vp, rel_tol=1e-12)
    assert abs(ref.min_slack(sc.pursuer, cons)) < 1e-9


def test_same_normals_same_results_different_normals_different_walk(reference):
    ref = reference("spike", vp=1.2, dt=0.1, steps=40, pursuer="s_set")
    z = z_normals(40, seed=7)
    a = ref.run([0.0, 2.0], [0.0, 0.0], heading0=1.0, z=z)
    b = ref.run([0.0, 2.0], [0.0, 0.0], heading0=1.0, z=z.copy())
    c = ref.run([0.0, 2.0], [0.0, 0.0], heading0=1.0, z=z_normals(40, seed=8))
    for k in ("escaped", "escape_step", "los_lost_step", "first_s_empty_step", "s_empty_steps", "min_slack"):
        assert a[k] == b[k]
    assert all(np.array_equal(x[0], y[0]) and np.array_equal(x[1], y[1]) for x, y in zip(a["path"], b["path"]))
    assert not np.array_equal(a["final_E"], c["final_E"])


@pytest.mark.parametrize("pursuer", ["follow", "classic", "static", "s_set"])
def test_every_pursuer_moves_at_most_vp_dt_and_stays_in_w(pursuer, geometry, reference):
    ref = reference("spike", vp=1.3, dt=0.1, steps=40, pursuer=pursuer)
    res = ref.run([2.0, 2.0], [-2.0, 0.0], heading0=2.0, z=z_normals(40, seed=3))
    spec = geometry("spike").spec
    for (E0, P0), (E1, P1) in zip(res["path"], res["path"][1:]):
        assert spec.contains(E1) and spec.contains(P1)
        assert np.linalg.norm(P1 - P0) <= 1.3 * 0.1 + 1e-9
        assert np.linalg.norm(E1 - E0) <= 1.0 * 0.1 + 1e-9
    if pursuer == "static":
        assert np.array_equal(res["final_P"], [-2.0, 0.0])


def test_follow_reaches_a_static_evader_around_the_corner(reference):
    # (run() would stop at step 1: the two arms are not MVG-adjacent, so step the pursuer by hand)
    ref = reference("l_shape", vp=1.0, dt=0.1, pursuer="follow")
    E, P, path = np.array([1.5, 0.8]), np.array([0.8, 1.5]), []
    for _ in range(20):
        P, *_ = ref.pursuer_step(E, P)
        path.append(P)
    assert np.allclose(P, E)
    # it went round (1, 1), not through the missing square, at full speed
    assert any(np.allclose(x, [1.0, 1.0]) for x in path)
    assert math.isclose(np.linalg.norm(path[0] - [0.8, 1.5]), 0.1)


def test_policy_registries_hold_the_kernels_names_and_reject_unknown_ones(reference):
    assert set(reference_module.EVADER_POLICIES) == {"random_walk", "static", "shortest_escape", "waypoints",
                                                     "rvg_tour", "adversary"}
    assert set(reference_module.PURSUER_POLICIES) == {"s_set", "static", "follow", "classic"}
    planners = {n for n, p in reference_module.EVADER_POLICIES.items() if p.plans}
    assert planners == {"shortest_escape", "waypoints", "rvg_tour", "adversary"}
    with pytest.raises(ValueError, match=r"unknown evader policy 'nope' \(known: random_walk, static"):
        reference("l_shape", evader="nope")
    with pytest.raises(ValueError, match=r"unknown pursuer policy 'nope' \(known: s_set, static, follow, classic\)"):
        reference("l_shape", pursuer="nope")
    # one step of a planner is plan_step, of the others evader_step
    with pytest.raises(ValueError, match="not a planning evader"):
        reference("l_shape").plan_step([0.5, 0.5], [1.0, 1.0], -1)
    with pytest.raises(ValueError, match="plan_step"):
        reference("l_shape", evader="shortest_escape").evader_step([0.5, 0.5], 0.0, 0.0)


def test_reference_tolerance_is_the_kernels(geometry, reference):
    from precompute.tolerances import kernel_tolerance

    ref = reference("spike")
    assert ref.tol == kernel_tolerance(geometry("spike").spec.tol.scale, x64=True)


# ----------------------------------------------------------------------------------------------
# pieces


def test_admissible_directions_on_the_l_shape(reference):
    ref = reference("l_shape")
    assert ref.admissible([0.5, 1.5], 0) == (True, False)  # upper arm (A): only ccw
    assert ref.admissible([1.5, 0.5], 0) == (False, True)  # right arm (B): only cw
    assert ref.admissible([0.5, 0.5], 0) == (True, True)  # lower-left square (M): both
    assert ref.admissible([0.5, 1.0], 0) == (True, False)  # on −e_b: A's closed end
    assert ref.admissible([1.0, 0.5], 0) == (True, True)  # on −e_a: M's closed end
    assert ref.admissible([1.0, 1.0], 0) == (True, True)  # on v itself


def test_admissible_uses_the_reflex_vertex_before_v_when_v_is_hidden(spike):
    ref, _ = spike()
    # from the right pocket the path to a = (−1, 4) bends at b = (1, 4): φ = a → b = e_b, B's end
    E = np.array([3.0, 6.0])
    assert np.array_equal(ref._predecessor(E, 1), [1.0, 4.0])
    assert ref.admissible(E, 1) == (False, True)
    assert np.array_equal(ref._predecessor(E, 0), E)  # b is visible


@pytest.mark.parametrize("name", ["l_shape", "spike", "zigzag4", "pillar5"])
def test_sector_rule_agrees_with_sector_of_away_from_boundaries(name, geometry, reference):
    ref = reference(name)
    rng = np.random.default_rng(0)
    expect = {SECTOR_A: (True, False), SECTOR_M: (True, True), SECTOR_B: (False, True)}
    for v in geometry(name).reflex:
        th = rng.uniform(0, v.sweep, 200)
        bounds = np.array([0.0, v.sweep - np.pi, np.pi, v.sweep])
        th = th[np.abs(th[:, None] - bounds[None]).min(axis=1) > 1e-6]
        c, s = np.cos(th), np.sin(th)
        dirs = np.stack([c * v.e_a[0] - s * v.e_a[1], s * v.e_a[0] + c * v.e_a[1]], axis=1)  # e_a rotated by th
        for d, sec in zip(dirs, v.sector_of(dirs)):
            assert ref.directions(v.index, d) == expect[int(sec)]


def test_free_length_next_to_a_wall(reference):
    ref = reference("l_shape")
    tol = ref.tol
    assert math.isclose(ref.free_length([0.5, 0.5], [-1.0, 0.0], 5.0), 0.5)
    assert ref.free_length([0.5, 0.5], [-1.0, 0.0], 0.2) == 0.2
    assert ref.free_length([0.0, 0.5], [-1.0, 0.0], 5.0) == 0.0  # on the wall, pointing out
    assert math.isclose(ref.free_length([0.0, 0.5], [1.0, 0.0], 5.0), 2.0)  # on the wall, pointing in
    assert math.isclose(ref.free_length([0.0, 0.5], [0.0, 1.0], 5.0), 1.5)  # along the wall
    assert math.isclose(ref.free_length([1e-12, 0.5], [-1.0, 0.0], 5.0), 0.0, abs_tol=tol)
    d = np.array([1.0, 1.0]) / math.sqrt(2)
    assert math.isclose(ref.free_length([0.5, 0.5], d, 5.0), math.sqrt(0.5))  # into the reflex corner
    p, blocked = ref.move([0.5, 0.5], [-1.0, 0.0], 1.0)
    assert blocked and math.isclose(p[0], 1000 * tol, abs_tol=1e-15) and p[1] == 0.5
    p, blocked = ref.move([0.5, 0.5], [-1.0, 0.0], 0.3)
    assert not blocked and np.allclose(p, [0.2, 0.5])


def test_random_walk_turns_back_when_blocked(reference):
    ref = reference("l_shape", dt=1.0, evader="random_walk", turn_sigma=0.0)
    E, h = ref.evader_step([0.5, 0.5], math.pi, 0.0)
    assert math.isclose(h, 2 * math.pi) and math.isclose(E[0], 1000 * ref.tol)  # stopped short of x = 0
    E, h2 = ref.evader_step(E, h, 0.0)
    assert h2 == h and math.isclose(E[0], 1.0 + 1000 * ref.tol)  # one full step east, not blocked


@pytest.mark.parametrize("name,points", [
    ("l_shape", [[0.5, 0.5], [1.0, 1.0], [0.0, 0.0], [1.99, 0.5], [0.5, 1.0], [1.0, 1.9]]),
    ("spike", [[0.0, 0.0], [0.0, 3.99], [1.0, 4.0], [-0.2, 4.8], [0.25, 8.95], [6.95, -0.95]]),
])
def test_candidates_lie_in_w_within_one_step(name, points, geometry, reference):
    ref = reference(name, vp=1.5, dt=0.1, n_headings=32)
    spec = geometry(name).spec
    for P in points:
        c = ref.candidates(P)
        assert c.shape == (33, 2) and np.array_equal(c[0], P)
        assert all(spec.contains(x) for x in c)
        assert (np.linalg.norm(c - np.asarray(P), axis=1) <= 1.5 * 0.1 + 1e-9).all()


# ----------------------------------------------------------------------------------------------
# evaders that plan (docs/step.md "Evader policies that plan") and traces

SQ2 = math.sqrt(2)


def test_spike_most_urgent_threat_matches_table_4_1(spike):
    # Table 4.1: both players straight up, t_e, t_pe = 2, 2 at t = 0; 1.5868, 1.64645 at 0.5;
    # 1.23931, 1.29289 at 1.0. By symmetry (b, ccw) and (a, cw) tie; the lowest flattened index wins.
    ref, sc = spike()
    for t, te, tpe in [(0.0, 2.0, 2.0), (0.5, 1.5868, 1.64645), (1.0, 1.23931, 1.29289)]:
        E = np.array(sc.evader) + [0.0, t * sc.ve]
        P = np.array(sc.pursuer) + [0.0, t * sc.vp]
        idx, t_e, t_pe = ref.most_urgent(E, P)
        assert idx == 2 * 0 + 0  # (b, ccw)
        assert t_e == pytest.approx(te, abs=1e-5) and t_pe == pytest.approx(tpe, abs=1e-5)
        times = ref.threat_times(E, P)
        assert [(v, d) for v, d, _, _ in times] == [(0, 0), (1, 1)]
        assert times[0][2:] == pytest.approx(times[1][2:], abs=1e-12)


def test_most_urgent_without_threats(reference):
    ref = reference("l_shape")
    # P in the lower-left square, MVG-adjacent to both arms: its region has no threats
    assert ref.most_urgent([0.5, 1.5], [0.5, 0.5]) == (-1, math.inf, math.inf)
    assert ref.threat_times([0.5, 1.5], [0.5, 0.5]) == []


def test_toward_goes_round_the_corner_one_leg_per_step(reference):
    ref = reference("l_shape")
    E = np.array([0.5, 1.5])
    X = np.array([1.5, 0.8])  # hidden from E behind (1, 1)
    f = ref.first_point(E, X)
    assert np.array_equal(f, [1.0, 1.0])
    E1 = ref.toward(E, X, 0.1)
    assert math.isclose(np.linalg.norm(E1 - E), 0.1)
    assert np.allclose((E1 - E) / 0.1, (f - E) / np.linalg.norm(f - E))
    # a step that reaches the bend ends on it
    assert np.array_equal(ref.toward(E, X, 5.0), [1.0, 1.0])
    # from the bend the vertex itself does not count: straight on to X
    u = (X - [1.0, 1.0]) / np.linalg.norm(X - [1.0, 1.0])
    assert np.allclose(ref.toward([1.0, 1.0], X, 0.1), np.array([1.0, 1.0]) + 0.1 * u)
    assert np.array_equal(ref.toward(X, X, 0.1), X)


def test_rounding_step_leaves_the_reflex_vertex_along_the_far_wall_normal(geometry, reference, spike):
    ref, _ = spike(dt=0.05)
    b, a = ref.geom.reflex[0].xy, ref.geom.reflex[1].xy
    # b = (1, 4), ccw: the left normal of edge b (0.2, 4.8) → b, i.e. (1, 1)/√2, into the right pocket
    assert np.allclose(ref.dash(b, 0, 0, 0.05), b + 0.05 * np.array([1, 1]) / SQ2)
    # a = (−1, 4), cw: the left normal of edge a → (−0.2, 4.8), i.e. (−1, 1)/√2
    assert np.allclose(ref.dash(a, 1, 1, 0.05), a + 0.05 * np.array([-1, 1]) / SQ2)
    # away from v a dash is toward(E, v)
    E = np.array([0.0, 2.0])
    assert np.allclose(ref.dash(E, 0, 0, 0.05), ref.toward(E, b, 0.05))
    # the l_shape's reflex vertex (1, 1) (sweep 3π/2): edge a is (1, 1) → (1, 2), edge b (2, 1) → (1, 1)
    ref = reference("l_shape")
    assert np.allclose(ref.rounding_step([1.0, 1.0], 0, 1, 0.1), [0.9, 1.0])  # cw: left normal of edge a
    assert np.allclose(ref.rounding_step([1.0, 1.0], 0, 0, 0.1), [1.0, 0.9])  # ccw: left normal of edge b
    r = ref.geom.reflex[0]
    for d, edge_dir in ((1, r.e_a), (0, -r.e_b)):
        x = ref.rounding_step(r.xy, 0, d, 0.1)
        assert math.isclose(np.linalg.norm(x - r.xy), 0.1)
        assert abs(np.dot(x - r.xy, edge_dir)) < 1e-12  # perpendicular to that edge
        assert geometry("l_shape").spec.contains(x)


def test_shortest_escape_on_spike_heads_for_b_and_rounds_it(spike):
    # the static pursuer keeps (b, ccw) the most urgent: the evader walks straight to b = (1, 4),
    # 2 away (40 steps of 0.05), then the rounding step takes it into the right pocket
    ref, sc = spike(dt=0.05, steps=80, evader="shortest_escape", pursuer="static")
    res = ref.run(sc.evader, sc.pursuer)
    b = ref.geom.reflex[0].xy
    E = np.array([E for E, _ in res["path"]])[: res["escape_step"] + 1]
    dist = np.linalg.norm(E - b, axis=1)
    k = int(np.flatnonzero(dist <= ref.tol)[0])  # it reaches b ...
    assert k == 40
    assert (np.diff(dist[: k + 1]) < 0).all()  # ... getting closer every step
    assert (res["evader_choice"] == 0).all()  # always dashing at (b, ccw)
    # ... and rounds it: one step of L along (1, 1)/√2, which escapes
    assert res["escaped"] and res["escape_step"] == k + 1
    assert np.allclose(res["final_E"], b + 0.05 * np.array([1, 1]) / SQ2)


def test_waypoints_are_visited_in_order_on_the_l_shape(geometry, reference):
    wps = ((0.5, 1.8), (0.2, 0.2), (1.8, 0.5), (0.5, 1.5))
    ref = reference("l_shape", dt=0.05, steps=160, evader="waypoints", pursuer="static", waypoints=wps)
    res = ref.run([0.5, 0.5], [1.0, 1.0])  # (1, 1) sees all of the L: no escape
    assert not res["escaped"]
    E = np.array([E for E, _ in res["path"]])
    last = -1
    for w in wps:
        hits = np.flatnonzero(np.linalg.norm(E - w, axis=1) <= 1e-9)
        hits = hits[hits > last]
        assert len(hits), f"waypoint {w} never reached after step {last}"
        last = int(hits[0])
    # after the last one it stays there
    assert np.array_equal(res["final_E"], wps[-1]) and last < 160
    assert res["final_evader_state"] == len(wps) - 1
    steps = np.linalg.norm(np.diff(E, axis=0), axis=1)
    assert (steps <= 0.05 + 1e-12).all()
    assert all(geometry("l_shape").spec.contains(x) for x in E)


def test_waypoints_on_zigzag4_follow_the_corridor(geometry, reference):
    wps = ((3.0, 0.5), (5.5, 5.5), (10.5, 5.5), (14.5, 10.5), (0.5, 0.5))
    ref = reference("zigzag4", dt=0.1, evader="waypoints", waypoints=wps)
    E, i, reached = np.array([0.5, 0.5]), 0, []
    for _ in range(600):
        E, i, _ = ref.plan_step(E, [0.5, 0.5], i)
        if np.linalg.norm(E - wps[i]) <= ref.tol and (not reached or reached[-1] != i):
            reached.append(i)
        assert geometry("zigzag4").spec.contains(E)
    assert reached == list(range(len(wps)))


def test_waypoints_need_waypoints(reference):
    with pytest.raises(ValueError, match="waypoints"):
        reference("l_shape", evader="waypoints")
    with pytest.raises(ValueError, match="outside"):
        reference("l_shape", evader="waypoints", waypoints=((1.5, 1.5),))
    with pytest.raises(ValueError, match="pairs"):
        reference("l_shape", evader="waypoints", waypoints=((1.5, 1.5, 0.0),))


@pytest.mark.parametrize("name", ["pillar5", "zigzag4"])
def test_rvg_tour_only_moves_on_to_rvg_neighbours(name, geometry, reference):
    ref = reference(name, dt=0.1, evader="rvg_tour")
    g = geometry(name)
    rng = np.random.default_rng(0)
    E0 = np.array(g.spec.scenarios[0].evader, dtype=float)
    E, target, targets = E0, -1, []
    for _ in range(400):
        E, target, choice = ref.plan_step(E, [0.0, 0.0], target, rng.uniform())
        assert choice == target
        if not targets or targets[-1] != target:
            targets.append(target)
        assert g.spec.contains(E)
    assert targets[0] == int(np.argmin(g.geodesic.to_reflex(E0[None])[0]))  # the nearest reflex vertex first
    assert len(targets) >= 5  # not vacuous
    for prev, nxt in zip(targets, targets[1:]):
        assert g.rvg.has_edge(prev, nxt)


def test_rvg_tour_in_run_uses_w(geometry, reference):
    ref = reference("pillar5", dt=0.1, steps=200, evader="rvg_tour", pursuer="static")
    g = geometry("pillar5")
    E0 = np.array(g.reflex[0].xy) + [0.05, 0.0]
    runs = [ref.run(E0, E0, w=np.full(200, w)) for w in (0.0, 0.99)]
    for res in runs:
        tg = res["evader_choice"]
        changes = [(a, b) for a, b in zip(tg, tg[1:]) if a != b]
        assert changes and all(g.rvg.has_edge(a, b) for a, b in changes)
    # w = 0 takes the lowest neighbour, w = 0.99 the highest: the tours differ
    assert not np.array_equal(runs[0]["evader_choice"][:40], runs[1]["evader_choice"][:40])
    with pytest.raises(ValueError, match="uniforms"):
        ref.run(E0, E0, w=np.ones(200))


def test_adversary_escapes_the_classic_pursuer_on_spike(spike):
    # thesis Prop. 4.2: the evader that does not simply take the shortest path escapes the classic
    # pursuer. (At dt = 0.05 the adversary escapes at step 46; the shortest-escape evader, zigzagging
    # between b and a as the most urgent threat flips, happens to escape it too, at step 48.)
    ref, sc = spike(dt=0.05, steps=200, evader="adversary", pursuer="classic")
    res = ref.run(sc.evader, sc.pursuer)
    print(f"adversary vs classic on spike, dt=0.05: escape step {res['escape_step']}")
    assert res["escaped"] and 0 < res["escape_step"] < 200
    H = ref.spec.evader_headings
    assert res["evader_choice"][-1] >= H + 1  # it escapes with a dash
    assert not ref.surveillance(res["final_E"], res["final_P"])


def test_adversary_against_the_s_set_pursuer_is_reported(spike):
    # not asserted (the design does not promise a result): printed for the record
    ref, sc = spike(dt=0.05, steps=200, evader="adversary", pursuer="s_set")
    res = ref.run(sc.evader, sc.pursuer)
    print(f"adversary vs s_set on spike, dt=0.05: escape step {res['escape_step']}, "
          f"S-empty steps {res['s_empty_steps']}, final E {res['final_E']}, P {res['final_P']}")
    assert len(res["evader_choice"]) == (res["escape_step"] if res["escaped"] else 200)


def test_adversary_options_and_reply_values(spike):
    ref, sc = spike(dt=0.05, evader="adversary")
    E, P = np.array(sc.evader), np.array(sc.pursuer)
    # the reply value of staying is the S-set pursuer's best min slack for E' = E
    region_ok, slack, _ = ref._s_set(E, P, ref.candidates(P))
    assert ref.reply_values(E[None], P)[0] == pytest.approx(np.where(region_ok, slack, -np.inf).max())
    E1, _, o = ref.plan_step(E, P, -1)
    H = ref.spec.evader_headings
    assert 0 <= o <= H + 2  # stay, 16 headings, 2 dashes
    assert np.linalg.norm(E1 - E) <= 0.05 + 1e-12


def test_traces_have_the_documented_shapes(spike):
    ref, sc = spike(dt=0.05, steps=10, evader="shortest_escape", pursuer="s_set")
    res = ref.run(sc.evader, sc.pursuer, trace_stride=3)
    tr = res["trace"]
    assert tr["E"].shape == (3, 2) and tr["P"].shape == (3, 2)
    assert tr["threat"].shape == (3,) and tr["threat"].dtype.kind == "i"
    assert tr["t_e"].shape == (3,) and tr["t_pe"].shape == (3,)
    for row, t in enumerate((3, 6, 9)):
        E, P = res["path"][t]
        assert np.array_equal(tr["E"][row], E) and np.array_equal(tr["P"][row], P)
        assert (tr["threat"][row], tr["t_e"][row], tr["t_pe"][row]) == ref.most_urgent(E, P)
    assert ref.run(sc.evader, sc.pursuer)["trace"] is None
    # t = 0 of the spike scenario (thesis Table 4.1): 2, 2
    idx, t_e, t_pe = ref.most_urgent(sc.evader, sc.pursuer)
    assert idx == 0 and t_e == pytest.approx(2.0, abs=1e-12) and t_pe == pytest.approx(2.0, abs=1e-12)


def test_traces_after_an_escape_repeat_the_frozen_state(spike):
    ref, sc = spike(dt=0.05, steps=50, evader="shortest_escape", pursuer="static")
    res = ref.run(sc.evader, sc.pursuer, trace_stride=1)
    tr = res["trace"]
    assert res["escape_step"] == 41 and tr["E"].shape == (50, 2)
    assert (tr["E"][40:] == res["final_E"]).all() and (tr["P"][40:] == res["final_P"]).all()
    # before the escape the evader dashes at (b, ccw): the urgent threat is 0 with t_e shrinking by dt
    assert (tr["threat"][:39] == 0).all()
    assert np.allclose(np.diff(tr["t_e"][:39]), -0.05)
    assert np.isinf(tr["t_e"][tr["threat"] < 0]).all()
