"""Hand checks of the reference step (sims/reference.py, docs/step.md)."""

from __future__ import annotations

import math
from functools import lru_cache

import numpy as np
import pytest
from helpers import geometry

from precompute.geometry import SECTOR_A, SECTOR_B, SECTOR_M
from precompute.omega import compute_omega
from sims.reference import Reference, ReferenceConfig


@lru_cache(maxsize=None)
def _omega(name: str, ratio: float):
    return compute_omega(geometry(name), ratio)


def reference(name: str, vp: float = 1.0, ve: float = 1.0, dt: float = 0.05, steps: int = 100, **kw) -> Reference:
    return Reference(geometry(name), _omega(name, vp / ve), ReferenceConfig(vp=vp, ve=ve, dt=dt, steps=steps, **kw))


def spike(**kw) -> tuple[Reference, object]:
    sc = geometry("spike").spec.scenario("slower_evader")
    assert math.isclose(sc.vp, 5 * math.sqrt(2) / 4) and sc.ve == 1.0
    return reference("spike", vp=sc.vp, ve=sc.ve, **kw), sc


def z_normals(steps: int, seed: int = 0) -> np.ndarray:
    return np.random.default_rng(seed).standard_normal(steps)


# ----------------------------------------------------------------------------------------------
# whole trajectories


def test_l_shape_pursuer_at_reflex_vertex_never_loses_the_evader():
    ref = reference("l_shape", dt=0.05, steps=300, pursuer="static")
    res = ref.run([0.5, 1.5], [1.0, 1.0], heading0=0.3, z=z_normals(300, seed=1))
    assert not res["escaped"] and res["escape_step"] == -1
    assert res["los_lost_step"] == -1  # (1, 1) sees all of the L
    assert np.array_equal(res["final_P"], [1.0, 1.0])
    spec = geometry("l_shape").spec
    assert len(res["trace"]) == 301
    assert all(spec.contains(E) for E, _ in res["trace"])
    # the walk visits both arms, so the test is not vacuous
    xs = np.array([E for E, _ in res["trace"]])
    assert (xs[:, 1] > 1).any() and (xs[:, 0] > 1).any()


def test_l_shape_pursuer_in_right_arm_evader_in_upper_arm_escapes_at_step_1():
    # Upper arm (A) and right arm (B) are not MVG-adjacent. docs/step.md checks surveillance only on
    # the states after a step (step numbers count from 1), so the start is not "escape step 0":
    # the evader moves 0.05 and stays in the upper arm, the static pursuer stays, the check fails.
    ref = reference("l_shape", dt=0.05, steps=50, pursuer="static")
    res = ref.run([0.5, 1.5], [1.5, 0.5], z=z_normals(50))
    assert res["start_surveilled"] is False
    assert res["escaped"] and res["escape_step"] == 1
    assert res["los_lost_step"] == 1
    # absorbing: nothing moves after the escape
    E1, P1 = res["trace"][1]
    assert all(np.array_equal(E, E1) and np.array_equal(P, P1) for E, P in res["trace"][1:])
    assert np.array_equal(res["final_E"], E1)


def test_spike_s_set_pursuer_keeps_a_static_evader_for_200_steps():
    ref, sc = spike(dt=0.05, steps=200, evader="static", pursuer="s_set")
    res = ref.run(sc.evader, sc.pursuer)
    assert not res["escaped"] and res["escape_step"] == -1
    assert res["s_empty_steps"] == 0 and res["first_s_empty_step"] == -1
    assert res["min_slack"] >= -ref.tol
    assert np.array_equal(res["final_E"], sc.evader)
    assert all(ref.surveillance(E, P) for E, P in res["trace"])


def test_spike_scenario_is_a_tie_at_the_start():
    # DESIGN §7: d(E, a) = 2 and the pursuer is 5/√2 = 2·Vp from the prevention ray: slack 0.
    ref, sc = spike()
    cons = ref.constraints(sc.evader, sc.pursuer)
    assert len(cons) == 2  # (b, ccw) and (a, cw), by symmetry
    for _, _, bound in cons:
        assert math.isclose(bound, 2 * sc.vp, rel_tol=1e-12)
    assert abs(ref.min_slack(sc.pursuer, cons)) < 1e-9


def test_same_normals_same_results_different_normals_different_walk():
    ref = reference("spike", vp=1.2, dt=0.1, steps=40, pursuer="s_set")
    z = z_normals(40, seed=7)
    a = ref.run([0.0, 2.0], [0.0, 0.0], heading0=1.0, z=z)
    b = ref.run([0.0, 2.0], [0.0, 0.0], heading0=1.0, z=z.copy())
    c = ref.run([0.0, 2.0], [0.0, 0.0], heading0=1.0, z=z_normals(40, seed=8))
    for k in ("escaped", "escape_step", "los_lost_step", "first_s_empty_step", "s_empty_steps", "min_slack"):
        assert a[k] == b[k]
    assert all(np.array_equal(x[0], y[0]) and np.array_equal(x[1], y[1]) for x, y in zip(a["trace"], b["trace"]))
    assert not np.array_equal(a["final_E"], c["final_E"])


@pytest.mark.parametrize("pursuer", ["follow", "classic", "static", "s_set"])
def test_every_pursuer_moves_at_most_vp_dt_and_stays_in_w(pursuer):
    ref = reference("spike", vp=1.3, dt=0.1, steps=40, pursuer=pursuer)
    res = ref.run([2.0, 2.0], [-2.0, 0.0], heading0=2.0, z=z_normals(40, seed=3))
    spec = geometry("spike").spec
    for (E0, P0), (E1, P1) in zip(res["trace"], res["trace"][1:]):
        assert spec.contains(E1) and spec.contains(P1)
        assert np.linalg.norm(P1 - P0) <= 1.3 * 0.1 + 1e-9
        assert np.linalg.norm(E1 - E0) <= 1.0 * 0.1 + 1e-9
    if pursuer == "static":
        assert np.array_equal(res["final_P"], [-2.0, 0.0])


def test_follow_reaches_a_static_evader_around_the_corner():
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


# ----------------------------------------------------------------------------------------------
# pieces


def test_admissible_directions_on_the_l_shape():
    ref = reference("l_shape")
    assert ref.admissible([0.5, 1.5], 0) == (True, False)  # upper arm (A): only ccw
    assert ref.admissible([1.5, 0.5], 0) == (False, True)  # right arm (B): only cw
    assert ref.admissible([0.5, 0.5], 0) == (True, True)  # lower-left square (M): both
    assert ref.admissible([0.5, 1.0], 0) == (True, False)  # on −e_b: A's closed end
    assert ref.admissible([1.0, 0.5], 0) == (True, True)  # on −e_a: M's closed end
    assert ref.admissible([1.0, 1.0], 0) == (True, True)  # on v itself


def test_admissible_uses_the_reflex_vertex_before_v_when_v_is_hidden():
    ref, _ = spike()
    # from the right pocket the path to a = (−1, 4) bends at b = (1, 4): φ = a → b = e_b, B's end
    E = np.array([3.0, 6.0])
    assert np.array_equal(ref._predecessor(E, 1), [1.0, 4.0])
    assert ref.admissible(E, 1) == (False, True)
    assert np.array_equal(ref._predecessor(E, 0), E)  # b is visible


@pytest.mark.parametrize("name", ["l_shape", "spike", "zigzag4", "pillar5"])
def test_sector_rule_agrees_with_sector_of_away_from_boundaries(name):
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


def test_free_length_next_to_a_wall():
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


def test_random_walk_turns_back_when_blocked():
    ref = reference("l_shape", dt=1.0, evader="random_walk", turn_sigma=0.0)
    E, h = ref.evader_step([0.5, 0.5], math.pi, 0.0)
    assert math.isclose(h, 2 * math.pi) and math.isclose(E[0], 1000 * ref.tol)  # stopped short of x = 0
    E, h2 = ref.evader_step(E, h, 0.0)
    assert h2 == h and math.isclose(E[0], 1.0 + 1000 * ref.tol)  # one full step east, not blocked


@pytest.mark.parametrize("name,points", [
    ("l_shape", [[0.5, 0.5], [1.0, 1.0], [0.0, 0.0], [1.99, 0.5], [0.5, 1.0], [1.0, 1.9]]),
    ("spike", [[0.0, 0.0], [0.0, 3.99], [1.0, 4.0], [-0.2, 4.8], [0.25, 8.95], [6.95, -0.95]]),
])
def test_candidates_lie_in_w_within_one_step(name, points):
    ref = reference(name, vp=1.5, dt=0.1, n_headings=32)
    spec = geometry(name).spec
    for P in points:
        c = ref.candidates(P)
        assert c.shape == (33, 2) and np.array_equal(c[0], P)
        assert all(spec.contains(x) for x in c)
        assert (np.linalg.norm(c - np.asarray(P), axis=1) <= 1.5 * 0.1 + 1e-9).all()
