"""The distance field (pe_jax/fields.py, geodesic="field") against the exact geodesics it samples.

Fields are built once per fixture (functools.lru_cache) at the default grid (about 65536 nodes; the
generated floor's at 16384); office58's takes minutes on two cores (58 reflex vertices, 290
columns), so its cases are ``@pytest.mark.slow``.
"""

from __future__ import annotations

from functools import lru_cache
from pathlib import Path

import numpy as np
import pytest
import shapely
from kernel_helpers import (random_points, run_kernel_traced, setup, spec_for, surveilled_starts,
                            trajectory_inputs)

import jax
import jax.numpy as jnp

import pe_jax.fields as F
import pe_jax.kernel as K
import pe_jax.tensors as PT
from precompute import tensors as T
from precompute.tolerances import kernel_tolerance

pytestmark = pytest.mark.x64  # float64 fields against the exact float64 geodesics

#: a generated office floor (``pe-jax generate office --reflex 16 --seed 0``, issue 14): the error
#: bound holds on maps the fixtures were not tuned on
GENERATED = str(Path(__file__).parent / "data" / "gen_office16.geojson")
FAST = ["l_shape", "spike", "zigzag4", "pillar5", pytest.param(GENERATED, id="gen_office16")]
FIXTURES = FAST + [pytest.param("office58", marks=pytest.mark.slow)]
DT = 0.05


@lru_cache(maxsize=None)
def field_tensors(name: str):
    """(geometry, float64 device tensors with the field filled, tol); the generated floor's field on
    16384 nodes (its build at 65536 took a minute of the suite; the error bound scales with h)."""
    g, res, _ = setup(name)
    tol = kernel_tolerance(g.spec.tol.scale)
    nodes = 16384 if name == GENERATED else 65536
    return g, PT.to_device(F.with_field(T.build_tensors(g, res, field_nodes=nodes), tol), dtype=np.float64), tol


def _params(name: str):
    g, _, _ = setup(name)
    return spec_for(name, 1, DT).kernel_params(g.spec.tol.scale, np.float64)


# ----------------------------------------------------------------------------------------------
# values at random points


@jax.jit
def _field_and_exact(xs, t, tol):
    R = t.reflex_xy.shape[0]

    def one(x):
        c = F.corners(x, t, tol)
        exact, bits = F._node_values(x, t, tol)
        adm = F.admissible(c, jnp.arange(R), t)
        exact_adm = jnp.stack([(bits & F.ADM_CCW) > 0, (bits & F.ADM_CW) > 0], axis=-1)
        return F.interpolate(c, jnp.arange(5 * R), t), exact, c.w.sum(), (adm == exact_adm).all(-1)

    return jax.vmap(one)(xs)


@pytest.mark.parametrize("name", FIXTURES)
def test_field_values_within_the_error_bound(name):
    g, t, tol = field_tensors(name)
    if not g.num_reflex:
        pytest.skip("no reflex vertices: nothing is stored")
    pts = random_points(g, 10_000, np.random.default_rng(12))
    out = [jax.device_get(_field_and_exact(pts[i:i + 2500], t, tol)) for i in range(0, len(pts), 2500)]
    field, exact, weight, adm_same = (np.concatenate(x) for x in zip(*out))
    bound = F.error_bound(t)
    assert (weight > 0).all(), f"{(weight <= 0).sum()} points see no corner of their cell"
    assert (np.isinf(field) == np.isinf(exact)).all()  # empty Ω: inf at every node and point
    fin = np.isfinite(exact)
    err = np.abs(field - exact)[fin]
    print(f"{name}: h = {np.asarray(t.field_frame)[2]:.4g}, bound √2·h = {bound:.4g}; |field − exact| over "
          f"{err.size} values: max {err.max():.4g} ({err.max() / bound:.1%} of the bound), p99 "
          f"{np.quantile(err, 0.99):.4g}, mean {err.mean():.4g}; admissible directions agree at "
          f"{adm_same.mean():.2%} of (point, vertex) pairs")
    assert err.max() <= bound + 1e-9 * g.spec.tol.scale


# ----------------------------------------------------------------------------------------------
# S-set membership


def _in_s(name: str, mode: str, E, P):
    g, t, tol = field_tensors(name)
    prm = _params(name)
    cfg = spec_for(name, 1, DT, geodesic=mode).kernel_config(t, prm)

    @jax.jit
    def run(E, P):
        def one(e, p):
            ctx = K.reply_context(cfg, prm, t, p)
            region_ok, slack = K.judge(cfg, prm, t, ctx, e)
            return region_ok & (slack >= -prm.tol), jnp.isfinite(slack)

        return jax.vmap(one)(E, P)

    return jax.device_get(run(E, P))


#: S-set membership in CI on the maps with a hole and a zigzag; the hand-case maps (l_shape, spike: 7 s
#: each, mostly compilation), the generated floor (18 s; its field's error bound is checked in CI above)
#: and office58 with ``-m slow``
MEMBERSHIP = ([pytest.param(f, marks=pytest.mark.slow) for f in ("l_shape", "spike")] + ["zigzag4", "pillar5"]
              + [pytest.param(GENERATED, id="gen_office16", marks=pytest.mark.slow), FIXTURES[-1]])


@pytest.mark.parametrize("name", MEMBERSHIP)
def test_s_membership_field_agrees_with_exact(name):
    g, _, _ = field_tensors(name)
    E, P = surveilled_starts(g, 600, seed=13)
    in_exact, constrained = _in_s(name, "exact", E, P)
    in_field, _ = _in_s(name, "field", E, P)
    same = in_exact == in_field  # (pairs, C): every candidate of every (E, P) pair
    rate = same.mean()
    on_constrained = same[constrained].mean() if constrained.any() else 1.0
    print(f"{name}: S membership agrees on {rate:.3%} of {same.size} (E, P, candidate) triples "
          f"({on_constrained:.3%} of the {constrained.sum()} with a finite min slack); in S: exact "
          f"{in_exact.mean():.1%}, field {in_field.mean():.1%}")
    assert rate >= 0.995


# ----------------------------------------------------------------------------------------------
# a whole rollout


@pytest.mark.parametrize("name", [pytest.param("spike", marks=pytest.mark.slow), "zigzag4"])
def test_field_rollout_escape_rate_close_to_exact(name):
    # measured: spike 11 escapes in both modes (64/64 flags, 63/64 escape steps the same); zigzag4 36
    # (field) against 35 (exact), 63/64 flags the same. Before the kernel classified points that see v
    # by their own direction, the adversary's rounding steps (which land on sector boundaries) read the
    # other sector from a corner and looped: 13 against 35.
    g, t, _ = field_tensors(name)
    prm = _params(name)
    steps = 100
    E0, P0, h0, z, w = trajectory_inputs(name, steps)
    n = len(E0)
    cfg = spec_for(name, steps, DT, pursuer="s_set", evader="adversary", geodesic="field").kernel_config(t, prm)
    keys = jax.random.split(jax.random.key(0), n)  # unused by the adversary (deterministic)
    field, _ = K.simulate_batch(cfg, prm, t, K.initial_state(E0, P0, h0), keys)
    # the exact run of tests/test_policies.py (same inputs and configuration: shared compilation)
    exact, _ = run_kernel_traced(name, "s_set", E0, P0, z, DT, "adversary", h0, w=w)
    e_f, e_x = np.asarray(field.escaped), np.asarray(exact.escaped)
    print(f"{name} s_set/adversary, {n} trajectories × {steps} steps: escapes field {e_f.sum()}, exact {e_x.sum()}; "
          f"{(e_f == e_x).sum()} flags and {(np.asarray(field.escape_step) == np.asarray(exact.escape_step)).sum()} "
          f"escape steps the same; local moves {cfg.local_moves}")
    assert cfg.geodesic == "field"
    assert abs(int(e_f.sum()) - int(e_x.sum())) <= 4
    assert np.isfinite(np.asarray(field.E)).all()


# ----------------------------------------------------------------------------------------------
# the eq. 3.1 guard's field columns


@jax.jit
def _guard_field_and_exact(xs, t, tol):
    N = t.mvg.shape[0]

    def one(x):
        return F.interpolate(F.corners(x, t, tol), jnp.arange(2 * N), t, guard=True), F._guard_node_values(x, t, tol)

    return jax.vmap(one)(xs)


@pytest.mark.parametrize("name", ["l_shape", "spike"] + [pytest.param(n, marks=pytest.mark.slow) for n in ("zigzag4", "pillar5")])
def test_guard_field_within_the_error_bound(name):
    """d(·, R) and d(·, Prev(R)) from the guard's field columns are within √2·h and one code of the
    exact kernel values, and those agree with precompute's independent NumPy distances
    (precompute.starts)."""
    from precompute.starts import distances_to_regions

    g, t, tol = field_tensors(name)
    t = t._replace(guard_values=jnp.asarray(F.guard_field(t, tol)))
    pts = random_points(g, 2000, np.random.default_rng(5))
    field, exact = (np.asarray(x) for x in jax.device_get(_guard_field_and_exact(pts, t, tol)))
    N = g.num_regions
    reference = distances_to_regions(g, pts)
    np.testing.assert_allclose(exact[:, :N], reference, atol=1e-9 * g.spec.tol.scale)
    err = np.abs(field - exact)
    bound = F.guard_error_bound(t)
    print(f"{name}: guard columns |field − exact| max {err.max():.4g} ({err.max() / bound:.1%} of √2·h + one code = {bound:.4g})")
    assert err.max() <= bound + 1e-9


# ----------------------------------------------------------------------------------------------
# the guard's pruned minimum (pe_jax.kernel.field_guard_slacks)


@lru_cache(maxsize=None)
def guard_tensors(name: str):
    g, t, tol = field_tensors(name)
    return g, t._replace(guard_values=jnp.asarray(F.guard_field(t, tol))), tol


def _pruned_and_full(name: str, n: int, one_option: bool = False):
    """The step's pruned guard slacks, their exact flags and the slacks over all regions, for n
    surveilled (E, P) pairs with E's adversary options (E and its moves, as the adversary's), or
    with ``one_option`` E alone (the random walk's judge, whose bound reads its corners' rows)."""
    g, t, tol = guard_tensors(name)
    spec = spec_for(name, 1, DT, evader="adversary", guard="eq31", geodesic="field")
    prm = spec.kernel_params(g.spec.tol.scale, np.float64)
    cfg = spec.kernel_config(t, prm)
    E, P = surveilled_starts(g, n, seed=3)

    def one(E, P):
        ctx = K.reply_context(cfg, prm, t, P)
        moved, _ = jax.vmap(lambda u: K.move(cfg, prm, E, u, prm.ve * prm.dt, t))(K.headings(cfg.evader_headings, E.dtype))
        Xs = E[None] if one_option else jnp.concatenate([E[None], moved])
        pruned, exact = K.field_guard_slacks(cfg, prm, t, ctx, Xs)
        return pruned, exact, K.field_guard_slacks(cfg, prm, t, ctx, Xs, pruned=False)[0]

    return (np.asarray(x) for x in jax.jit(jax.vmap(one))(jnp.asarray(E), jnp.asarray(P)))


@pytest.mark.parametrize("name, regions", [("zigzag4", 3),  # the generated floor: 32 s, with -m slow
                                           pytest.param(GENERATED, None, id="gen_office16", marks=pytest.mark.slow)])
def test_the_pruned_guard_is_the_minimum_where_it_says_so_and_below_it_elsewhere(name, regions, monkeypatch):
    """Where the lower bound certifies the pruned minimum it equals the minimum over all N regions;
    elsewhere it is below it (the guard errs on its own side). With 3 regions (zigzag4) both cases
    occur; with the step's GUARD_REGIONS on a generated floor every minimum is certified."""
    if regions is not None:
        monkeypatch.setattr(K, "GUARD_REGIONS", regions)
    for one_option in (True, False):  # E alone, and E with its moves
        one = tuple(_pruned_and_full(name, 100, one_option))
        np.testing.assert_array_equal(one[0][one[1]], one[2][one[1]])
        assert (one[0] <= one[2]).all()
    pruned, exact, full = one
    assert K.GUARD_REGIONS < guard_tensors(name)[1].mvg.shape[0]  # the pruning is exercised
    print(f"{name}: {exact.mean():.2%} of {exact.size} guard minima certified with {K.GUARD_REGIONS} regions")
    if regions is not None:
        assert 0.2 < exact.mean() < 1.0
    else:
        assert exact.all()


@pytest.mark.parametrize("name, regions", [("zigzag4", 3),
                                           pytest.param(GENERATED, None, id="gen_office16", marks=pytest.mark.slow)])
def test_the_start_guard_from_fewer_regions_is_the_exact_one(name, regions, monkeypatch):
    """kernel.pruned_exact_guard_slack (E's exact distances at the regions of least bound only)
    equals exact_guard_slack where it certifies itself, and elsewhere is a minimum over fewer regions
    (at or above it); kernel.start_guard_slacks, which computes the whole batch exactly where any
    start is not certified, equals it bit for bit. With 3 regions (zigzag4) both cases occur."""
    if regions is not None:
        monkeypatch.setattr(K, "GUARD_REGIONS", regions)
    g, t, tol = guard_tensors(name)
    spec = spec_for(name, 1, DT, evader="random_walk", guard="eq31", geodesic="field")
    prm = spec.kernel_params(g.spec.tol.scale, np.float64)
    cfg = spec.kernel_config(t, prm)
    assert K.prunes_start_guard(cfg, t)
    E, P = (jnp.asarray(x) for x in surveilled_starts(g, 200, seed=5))
    exact = np.asarray(jax.jit(jax.vmap(lambda e, p: K.exact_guard_slack(prm, t, e, p)))(E, P))
    pruned, certified = (np.asarray(x) for x in jax.jit(jax.vmap(lambda e, p: K.pruned_exact_guard_slack(prm, t, e, p)))(E, P))
    np.testing.assert_array_equal(pruned[certified], exact[certified])
    assert (pruned >= exact).all()
    batch = np.asarray(jax.jit(lambda e, p: K.start_guard_slacks(cfg, prm, t, e, p))(E, P))
    np.testing.assert_array_equal(batch, exact)
    print(f"{name}: {certified.mean():.2%} of {certified.size} start guards certified with {K.GUARD_REGIONS} regions")
    if regions is not None:
        assert 0 < certified.mean() < 1
    else:
        assert certified.all()


def test_the_pruned_guard_compiles_to_top_k_not_a_sort():
    """XLA's CPU backend turns a top_k whose outputs are sliced into a full stable sort (measured:
    110 µs against 10 µs a trajectory at 697 regions); the pruned guard must keep the TopK call. In
    float32, the runs' width: the CPU backend has TopK for float32 only. The program depends on the
    guard field's shape, not its values: zeros stand in for it (its build took 13 s of the suite)."""
    g, t, tol = field_tensors(GENERATED)
    t = t._replace(guard_values=jnp.zeros((*t.field_node_inside.shape, 2 * t.mvg.shape[0]), jnp.uint16))
    t = jax.tree_util.tree_map(lambda a: a.astype(np.float32) if a.dtype == np.float64 else a, t)
    spec = spec_for(GENERATED, 1, DT, evader="random_walk", guard="eq31", geodesic="field")
    prm = spec.kernel_params(g.spec.tol.scale, np.float32)
    cfg = spec.kernel_config(t, prm)
    E, P = (x.astype(np.float32) for x in surveilled_starts(g, 8, seed=3))

    def one(E, P):
        return K.field_guard_slacks(cfg, prm, t, K.reply_context(cfg, prm, t, P), E[None])[0]

    hlo = jax.jit(jax.vmap(one)).lower(jnp.asarray(E), jnp.asarray(P)).compile().as_text()
    assert "TopK" in hlo and " sort(" not in hlo


@pytest.mark.parametrize("m", [1, 2, 3])
def test_the_guard_window_is_the_block_around_the_point_near_every_border(m):
    """The window of a point (kernel._window_values) is the (2m + 2)² nodes around its cell, clamped
    to the grid, in the grid's first and last cells too: lax.dynamic_slice reads a negative start
    from the end of the axis, which once put the window of a point in the first m cells at the far
    side of the grid, outside W (the guard then read +inf there and emptied the S set). The
    corners_in_window mask marks the window's nodes that are a visible corner of the given points (a
    corner outside the window marks none), and _window_reduce takes the min and max over them."""
    g, _, t = setup("zigzag4")
    gx, gy = t.field_node_inside.shape
    N = t.mvg.shape[0]
    codes = np.random.default_rng(0).integers(0, 60_000, (gx, gy, 2 * N)).astype(np.uint16)
    t = t._replace(guard_values=jnp.asarray(codes))
    x0, y0, h = (float(v) for v in np.asarray(t.field_frame)[:3])
    n = 2 * m + 2
    for i in (0, 1, m, m + 1, gx - 3, gx - 2):
        for j in (0, 1, m, gy - 2):
            x = jnp.array([x0 + h * (i + 0.5), y0 + h * (j + 0.5)])
            block = K._window_values(x, m, t, N, N)
            i0, j0 = min(max(i - m, 0), gx - n), min(max(j - m, 0), gy - n)
            np.testing.assert_array_equal(np.asarray(block), codes[i0 : i0 + n, j0 : j0 + n, N:])
            # the second point's one visible corner lies outside the window: it marks nothing
            far_i, far_j = (i0 + n) % gx, (j0 + n) % gy
            corners = F.Corners(i=jnp.array([[i, i + 1, i, i + 1], [far_i, i, i, i]]),
                                j=jnp.array([[j, j, j + 1, j + 1], [far_j, j, j, j]]),
                                w=jnp.array([[1.0, 0.0, 1.0, 1.0], [1.0, 0.0, 0.0, 0.0]]))
            want = np.zeros((n, n), bool)
            want[[i - i0, i - i0, i + 1 - i0], [j - j0, j + 1 - j0, j + 1 - j0]] = True
            used = K._corners_in_window(x, m, t, corners)
            np.testing.assert_array_equal(np.asarray(used), want)
            window = codes[i0 : i0 + n, j0 : j0 + n, N:]
            np.testing.assert_array_equal(np.asarray(K._window_reduce(block, used, 65535, jnp.minimum)),
                                          window[want].min(axis=0))
            np.testing.assert_array_equal(np.asarray(K._window_reduce(block, used, 0, jnp.maximum)),
                                          window[want].max(axis=0))


@pytest.mark.parametrize("name", FAST)
@pytest.mark.parametrize("dtype", [np.float64, np.float32])
def test_candidates_see_the_corners_they_see_with_the_pursuers_local_edges(name, dtype):
    """The pursuer's candidates lie within one step of P, so with local moves their cells lie in the
    3 × 3 cells around P's, which P's local edges cover (the cell's margin is one cell):
    kernel.context_for tests their corners against P's edges, not each candidate's own, and
    judge_parts the adversary's options' against E's. The corners and weights are the same for the
    candidates and for random points of W within a step, around random points and points within a
    step of a wall."""
    g, t, tol = field_tensors(name)
    t = PT.to_device(t, dtype=dtype)
    vp = spec_for(name, 1).vp
    dt = min(DT, 0.9 * float(np.asarray(t.field_frame)[3]) / vp)  # a step within the margin: local moves
    spec = spec_for(name, 1, dt, geodesic="field")
    prm = spec.kernel_params(g.spec.tol.scale, dtype)
    cfg = spec.kernel_config(t, prm)
    assert cfg.local_moves and K.shared_local_edges(cfg, t, jnp.zeros(2, dtype)) is not None
    rng = np.random.default_rng(5)
    pts = random_points(g, 4000, rng)
    near = shapely.distance(g.spec.polygon.boundary, shapely.points(pts)) < float(prm.vp * prm.dt)
    pts = np.concatenate([pts[:300], pts[near][:300]]).astype(dtype)
    assert near.sum() >= 50

    L = float(max(prm.vp, prm.ve) * prm.dt)
    phi, r = rng.uniform(0, 2 * np.pi, (len(pts), 16)), L * np.sqrt(rng.uniform(0, 1, (len(pts), 16)))
    around = pts[:, None] + r[..., None] * np.stack([np.cos(phi), np.sin(phi)], axis=-1)
    in_w = shapely.contains_xy(g.spec.polygon, around[..., 0], around[..., 1])
    around = np.where(in_w[..., None], around, pts[:, None]).astype(dtype)  # outside W: P itself

    @jax.jit
    def both(P, X):
        pts_ = jnp.concatenate([K.candidates(cfg, prm, t, P), X])
        own = jax.vmap(lambda c: F.corners(c, t, prm.tol))(pts_)
        shared = jax.vmap(lambda c: F.corners(c, t, prm.tol, K.shared_local_edges(cfg, t, P)))(pts_)
        return own, shared

    own, shared = jax.vmap(both)(jnp.asarray(pts), jnp.asarray(around))
    for a, b in zip(jax.tree_util.tree_leaves(own), jax.tree_util.tree_leaves(shared)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    if name != "l_shape":  # its walls lie on grid lines: no cell is cut by a wall, no corner hidden
        assert (np.asarray(own.w) == 0).any(), "not vacuous: some corners are hidden or outside W"
