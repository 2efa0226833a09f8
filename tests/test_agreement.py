"""The kernel against the plain reference, step by step (docs/step.md): every evader × pursuer pair.

Both are written from docs/step.md; the kernel runs in float64 with exact geodesics (the reference's
own mode) on a stride-1 trace, and every step taken is compared: E_t and P_t (to ATOL), the S-empty
flag and the min slack of the point the pursuer moved to (to ATOL), and the escape step. There is no
disagreement allowance: the tie rules (docs/step.md, "Ties") are the same on both sides, so a
divergence is a bug (the report names the first divergent step and the reference's view of it).

Each pair runs on a case (map, Vp/Ve, Δt) chosen so that it is not vacuous: some trajectories escape
and some steps are S-empty, both asserted. The exceptions, asserted as such, are structural: a static
evader cannot escape a static pursuer (nothing moves and surveillance holds at the start), nor one that
follows it; against the S-set pursuer it did not escape in any case we tried (the pursuer keeps
adjacency whenever it can), so there the test asserts S-empty steps and pursuer motion instead.

Per trajectory the escape accounting agrees too: the escape kind, the region escaped into, the cause of
the first S-empty step, whether P_0 ∈ S(E_0, P_0) and whether the step before the escape was S-empty.

The CI run compares 6 pairs (:data:`CI_PAIRS`: every evader and every pursuer) on 8 trajectories × 80
steps; ``-m slow`` adds the other 18 pairs and runs all 24 on 32 × 200. With the eq. 3.1 guard
(docs/step.md "The eq. 3.1 guard") the same comparison runs for :data:`GUARD_CI_PAIRS` in CI and for
every pair with ``-m slow``; there the start's guard (``start_guarded``) and the slack before the
escape are compared too, and the guarded cases need not escape (the guard is meant to prevent it).
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np
import pytest
from kernel_helpers import describe_disagreements, kernel_for, setup, simulate_short_run, spec_for, surveilled_starts

import jax

import pe_jax.kernel as K
from pe_jax.spec import ESCAPE_KINDS, S_EMPTY_CAUSES
from sims.reference import Reference

pytestmark = pytest.mark.x64  # the kernel in float64 against the float64 reference

#: Positions and slacks agree to rounding; 1e-7·scale tells a real divergence from float noise (the
#: kernel and the reference sum the same geodesic legs in other orders: differences of ~1e-12·scale).
ATOL_REL = 1e-7

ZIGZAG_ROUTE = ((5.5, 0.5), (5.5, 5.5), (10.5, 5.5), (10.5, 10.5), (14.5, 10.5))
SPIKE_ROUTE = ((-3.0, 7.0), (3.0, 7.0), (0.0, 3.0))

#: evader → (map, Vp/Ve, Δt, waypoints): where every pursuer against it escapes sometimes and has
#: S-empty steps. Measured on the CI inputs, escapes out of 8 against s_set/static/follow/classic (type 1
#: + type 2): random_walk 2/2/1/1 (all type 1), waypoints 3/3/2/4 (all type 1), rvg_tour 2/3/3/3
#: (1 type 1), adversary 6/7/5/7 (all type 2), shortest_escape 8/8/8/8 (1 type 1), static 0/0/0/2.
CASES = {
    "random_walk": ("zigzag4", 1.2, 0.05, ()),
    "waypoints": ("spike", 1.0, 0.05, SPIKE_ROUTE),
    "rvg_tour": ("zigzag4", 1.2, 0.05, ()),
    "adversary": ("zigzag4", 1.2, 0.05, ()),
    "shortest_escape": ("spike", 0.8, 0.15, ()),  # below the critical ratio: some Ω-borders are empty
    "static": ("spike", 0.8, 0.15, ()),  # see the module docstring
}
#: (evader, pursuer) pairs that cannot or did not escape in their case, with the reason
NO_ESCAPE = {("static", "static"): "nothing moves", ("static", "follow"): "the pursuer closes in",
             ("static", "s_set"): "the S-set pursuer keeps adjacency (measured: 0 escapes)"}

PAIRS = [(e, p) for e in K.EVADER_POLICIES for p in K.PURSUER_POLICIES]
#: the CI subset: every evader and every pursuer at least once, the S-set pursuer against three
#: evaders; compiling a pair costs 10–20 s, so the other 18 pairs run with ``-m slow``
CI_PAIRS = [("random_walk", "s_set"), ("adversary", "s_set"), ("rvg_tour", "follow"),
            ("shortest_escape", "static"), ("waypoints", "s_set"), ("static", "classic")]


@lru_cache(maxsize=None)
def _inputs(name: str, n: int, steps: int):
    g, _, _ = setup(name)
    E0, P0 = surveilled_starts(g, n, seed=3)
    rng = np.random.default_rng(4)
    return E0, P0, rng.uniform(0, 2 * np.pi, n), rng.standard_normal((n, steps)), rng.uniform(size=(n, steps))


#: the guarded CI subset: the guarded pursuer against the adversary that models it (region dashes
#: included); every other pair, the random walk's among them, runs with ``-m slow`` (suite time)
GUARD_CI_PAIRS = [("adversary", "s_set")]


def _spec(evader: str, pursuer: str, steps: int, guard: str = "none"):
    name, ratio, dt, route = CASES[evader]
    return name, spec_for(name, steps, dt, vp=ratio, evader=evader, pursuer=pursuer, trace_stride=1,
                          waypoints=route if evader == "waypoints" else (), guard=guard)


def run_both(evader: str, pursuer: str, n: int, steps: int, guard: str = "none"):
    """The kernel (stride-1 trace) and the reference on the same inputs. → (g, final, trace, refs, ref)"""
    name, spec = _spec(evader, pursuer, steps, guard)
    g, omega, t = setup(name, spec.ratio)
    E0, P0, h0, z, w = _inputs(name, n, steps)
    cfg, prm = kernel_for(g, t, spec)
    final, trace = jax.device_get(simulate_short_run(cfg, prm, t, K.initial_state(E0, P0, h0), z, w))
    ref = Reference(g, omega, spec)
    refs = [ref.run(E0[i], P0[i], float(h0[i]), z[i], w[i]) for i in range(n)]
    return g, final, trace, refs, ref


def step_disagreements(final, trace, refs, atol: float, guarded: bool = False) -> list[tuple[int, str]]:
    """(trajectory, what) for every trajectory whose steps differ anywhere up to its escape."""
    out = []
    E, P = np.asarray(trace.E), np.asarray(trace.P)
    s_empty, slack = np.asarray(trace.s_empty), np.asarray(trace.slack)
    for i, r in enumerate(refs):
        if int(final.escape_step[i]) != r["escape_step"]:
            out.append((i, f"escape step kernel {int(final.escape_step[i])}, reference {r['escape_step']}"))
            continue
        accounting = {  # docs/step.md "Escape accounting"
            "escape_kind": ("",) + ESCAPE_KINDS, "first_s_empty_cause": ("",) + S_EMPTY_CAUSES,
            "escape_region": None, "start_in_s": None, "in_s_before_escape": None}
        if guarded:  # the kernel evaluates the start's exact guard only with the guard (or guarded starts)
            accounting["start_guarded"] = None
        for f, names in accounting.items():
            k = np.asarray(getattr(final, f))[i]
            k = names[int(k)] if names else k.item()
            if k != r[f]:
                out.append((i, f"{f}: kernel {k!r}, reference {r[f]!r}"))
        k_before, r_before = float(final.slack_before_escape[i]), float(r["slack_before_escape"])
        if not (np.isnan(k_before) and np.isnan(r_before)) and not (
                k_before == r_before or abs(k_before - r_before) <= atol):
            out.append((i, f"slack_before_escape: kernel {k_before!r}, reference {r_before!r}"))
        if out and out[-1][0] == i:
            continue
        taken = len(r["step_s_empty"])  # steps taken: up to the escape, or all
        E_r = np.array([e for e, _ in r["path"][1 : taken + 1]])
        P_r = np.array([p for _, p in r["path"][1 : taken + 1]])
        dE = np.linalg.norm(E[i, :taken] - E_r, axis=1)
        dP = np.linalg.norm(P[i, :taken] - P_r, axis=1)
        flag = s_empty[i, :taken] != r["step_s_empty"]
        k_sl, r_sl = slack[i, :taken], r["step_slack"]
        both_inf = np.isinf(k_sl) & np.isinf(r_sl) & (np.sign(k_sl) == np.sign(r_sl))
        with np.errstate(invalid="ignore"):  # inf − inf where both are inf: replaced by 0
            dsl = np.where(both_inf, 0.0, np.abs(k_sl - r_sl))
        bad = np.flatnonzero((dE > atol) | (dP > atol) | flag | ~(dsl <= atol))
        if len(bad):
            s = int(bad[0])
            out.append((i, f"step {s + 1}: |ΔE| {dE[s]:.2e}, |ΔP| {dP[s]:.2e}, S-empty kernel {bool(s_empty[i, s])} "
                           f"reference {bool(r['step_s_empty'][s])}, slack kernel {k_sl[s]!r} reference {r_sl[s]!r}"))
    return out


def _check(evader: str, pursuer: str, n: int, steps: int, guard: str = "none"):
    g, final, trace, refs, ref = run_both(evader, pursuer, n, steps, guard)
    atol = ATOL_REL * g.spec.tol.scale
    bad = step_disagreements(final, trace, refs, atol, guarded=guard != "none")
    if bad:
        E0, P0 = _inputs(CASES[evader][0], n, steps)[:2]
        for line in describe_disagreements(f"{evader}/{pursuer}", [i for i, _ in bad], np.asarray(final.escape_step),
                                           refs, E0, P0, trace, atol, ref):
            print(line)
    assert not bad, f"{evader} vs {pursuer}: {len(bad)}/{n} trajectories differ, first: {bad[0]}"
    escapes = int(np.asarray(final.escaped).sum())
    s_empty_steps = int(np.asarray(final.s_empty_steps).sum())
    kinds = np.bincount(np.asarray(final.escape_kind), minlength=3)
    causes = np.bincount(np.asarray(final.first_s_empty_cause), minlength=4)
    print(f"{evader} vs {pursuer} (guard {guard}) on {CASES[evader][0]}: {n} trajectories agree on every step; "
          f"{escapes} escapes ({kinds[1]} type 1, {kinds[2]} type 2), {s_empty_steps} S-empty steps, first causes "
          f"region/threat/guard {causes[1]}/{causes[2]}/{causes[3]}")
    if guard != "none":
        return  # the guarded pursuer may well keep every trajectory and never find S_g empty
    assert s_empty_steps > 0, "vacuous: no S-empty step"
    if (evader, pursuer) in NO_ESCAPE:
        moved = np.linalg.norm(np.asarray(final.P) - _inputs(CASES[evader][0], n, steps)[1], axis=1)
        assert pursuer == "static" or (moved > 0).any(), "vacuous: the pursuer never moved"
    else:
        assert escapes > 0, "vacuous: no escape"


@pytest.mark.parametrize("evader,pursuer", [p if p in CI_PAIRS else pytest.param(*p, marks=pytest.mark.slow)
                                             for p in PAIRS])
def test_every_step_agrees(evader, pursuer):
    _check(evader, pursuer, 8, 80)


@pytest.mark.slow
@pytest.mark.parametrize("evader,pursuer", PAIRS)
def test_every_step_agrees_long(evader, pursuer):
    _check(evader, pursuer, 32, 200)


@pytest.mark.parametrize("evader,pursuer", [p if p in GUARD_CI_PAIRS else pytest.param(*p, marks=pytest.mark.slow)
                                             for p in PAIRS])
def test_every_step_agrees_with_the_guard(evader, pursuer):
    # 4 × 60: the reference's guard (exact distances to every region, per candidate and option) makes
    # these the suite's slowest cases; the slow grid below runs 32 × 200
    _check(evader, pursuer, 4, 60, guard="eq31")


@pytest.mark.slow
@pytest.mark.parametrize("evader,pursuer", PAIRS)
def test_every_step_agrees_with_the_guard_long(evader, pursuer):
    _check(evader, pursuer, 32, 200, guard="eq31")
