"""The JAX kernel against precompute's exact geometry and the plain reference (docs/step.md)."""

import dataclasses

import numpy as np
import pytest

import jax
import jax.numpy as jnp
from kernel_helpers import kernel_for, random_points, run_kernel, setup, spec_for, surveilled_starts

import pe_jax.geometry as G
import pe_jax.kernel as K

pytestmark = pytest.mark.x64  # the kernel in float64 against the float64 reference

FIXTURES = ["l_shape", "spike", "zigzag4", "pillar5", "office58"]


@pytest.mark.parametrize("name", FIXTURES)
def test_geodesics_match_precompute(name):
    g, res, t = setup(name)
    rng = np.random.default_rng(1)
    n = 2_500 if name == "office58" else 10_000  # office58's exact geodesics: most of the test's time
    pts = random_points(g, n, rng)
    tol = 1e-9 * g.spec.tol.scale
    direct = jax.jit(jax.vmap(lambda p: G.reflex_direct(p, t, tol)))(pts)
    d_k, _ = jax.jit(jax.vmap(lambda p, dr: G.geodesic_to_reflex(p, dr, t, tol)))(pts, direct)
    diam = float(np.hypot(*np.ptp(np.asarray(g.spec.exterior), axis=0)))
    if g.num_reflex:
        np.testing.assert_allclose(np.asarray(d_k), g.geodesic.to_reflex(pts), atol=1e-6 * diam, rtol=0)
    states = sorted(res.masks)
    if not states:
        return
    vi = jnp.array([s[0] for s in states])
    di = jnp.array([s[1] for s in states])
    m = min(n, 1000)
    d_om = np.asarray(jax.jit(jax.vmap(lambda p, dr: G.distance_to_omega(p, dr, vi, di, t, tol)))(pts[:m], direct[:m]))
    segs = [(k, seg) for k, s in enumerate(states) for seg in res.segments(s)]
    ref = np.full((m, len(states)), np.inf)
    if segs:
        owner = np.array([k for k, _ in segs])
        dist, _ = g.geodesic.to_segments(pts[:m], np.array([x[0] for _, x in segs]), np.array([x[1] for _, x in segs]))
        for z, k in enumerate(owner):
            ref[:, k] = np.minimum(ref[:, k], dist[:, z])
    assert (np.isinf(d_om) == np.isinf(ref)).all()
    fin = np.isfinite(ref)
    np.testing.assert_allclose(d_om[fin], ref[fin], atol=1e-6 * diam, rtol=0)


def _boundary_points(g, rng, n):
    """n points on W's boundary: edge interiors at uniform positions, and every vertex. → (m, 2)"""
    edges = np.asarray(g.edges)
    k = rng.integers(0, len(edges), n)
    s = rng.uniform(0.05, 0.95, n)[:, None]
    on_edges = edges[k, 0] + s * (edges[k, 1] - edges[k, 0])
    return np.concatenate([on_edges, edges[:, 0]])


@pytest.mark.parametrize("name", ["spike", "zigzag4", "pillar5"])
def test_segment_tests_from_the_boundary_agree_with_shapely(name):
    """Segments from wall points and vertices (to other wall points, vertices and interior points):
    the kernel's segment tests against shapely's covers on W grown by tol. A chord from a wall point
    through an obstacle crosses no edge properly and must still be blocked."""
    from precompute.geometry import segments_inside

    g, _, t = setup(name)
    rng = np.random.default_rng(3)
    tol = 1e-9 * g.spec.tol.scale
    wall = _boundary_points(g, rng, 300)
    inner = random_points(g, 100, rng)
    starts = np.concatenate([wall, wall, inner])
    ends = np.concatenate([wall[rng.permutation(len(wall))], inner[rng.integers(0, len(inner), len(wall))],
                           wall[rng.integers(0, len(wall), len(inner))]])
    expected = segments_inside(g.spec, starts, ends)
    got = np.asarray(jax.jit(jax.vmap(lambda p, q: G.segment_clear(p, q, t, tol)))(starts, ends))
    np.testing.assert_array_equal(got, expected)
    # the batched form: each start against every reflex vertex
    vis = np.asarray(jax.jit(jax.vmap(lambda p: G.segments_clear_from(p, t.reflex_xy, t, tol)))(wall))
    R = len(g.reflex)
    xy = np.asarray(t.reflex_xy)
    exp = segments_inside(g.spec, np.repeat(wall, R, axis=0), np.tile(xy, (len(wall), 1))).reshape(len(wall), R)
    np.testing.assert_array_equal(vis, exp)
    assert (~expected).any() and expected.any()


def test_a_chord_from_a_wall_point_through_the_pillar_is_blocked():
    """pillar5's pentagon: from the middle of the edge v2 → v1, the vertex v3 across the pentagon is
    hidden, while v2 and v1 (along the wall) are seen (the case the slow agreement grid found)."""
    g, _, t = setup("pillar5")
    tol = 1e-9 * g.spec.tol.scale
    xy = np.asarray(t.reflex_xy)
    wall = 0.5 * (xy[2] + xy[1])
    seen = np.asarray(G.segments_clear_from(jnp.asarray(wall), t.reflex_xy, t, tol))
    assert seen[1] and seen[2] and not seen[3]
    assert not bool(G.segment_clear(jnp.asarray(wall), t.reflex_xy[3], t, tol))
    assert not bool(G.segment_clear(t.reflex_xy[2], t.reflex_xy[0], t, tol))  # vertex to vertex across


def test_vmapped_equals_looped():
    g, res, t = setup("spike")
    E0, P0 = surveilled_starts(g, 8, seed=5)
    z = np.random.default_rng(6).standard_normal((8, 60))
    batched = run_kernel("spike", "s_set", E0, P0, z, 0.05)
    cfg, prm = kernel_for(g, t, spec_for("spike", 60))
    one = jax.jit(lambda s, zz: K.rollout_with_noise(cfg, prm, t, K.started(cfg, prm, t, s), zz)[0])
    for i in range(8):
        single = one(K.initial_state(E0[i], P0[i], 0.0), z[i])
        for f in ("E", "P", "escape_step", "s_empty_steps"):
            np.testing.assert_array_equal(np.asarray(getattr(single, f)), np.asarray(getattr(batched, f))[i])


def test_rollout_invariants_and_seeds():
    g, res, t = setup("zigzag4")
    E0, P0 = surveilled_starts(g, 16, seed=7)
    cfg, prm = kernel_for(g, t, spec_for("zigzag4", 120, trace_stride=1, vp=1.0))
    s0 = K.initial_state(E0, P0, np.zeros(16))
    keys = jax.random.split(jax.random.key(0), 16)
    final, trace = K.simulate_batch(cfg, prm, t, s0, keys)
    E_tr, P_tr = np.asarray(trace.E), np.asarray(trace.P)
    assert trace.t_e.shape == trace.t_pe.shape == trace.threat.shape == (16, 120)
    E_all = np.concatenate([E0[:, None], E_tr], axis=1)
    P_all = np.concatenate([P0[:, None], P_tr], axis=1)
    assert all(g.spec.contains(p) for p in E_all.reshape(-1, 2)) and all(g.spec.contains(p) for p in P_all.reshape(-1, 2))
    assert (np.linalg.norm(np.diff(E_all, axis=1), axis=-1) <= 1.0 * 0.05 + 1e-9).all()
    assert (np.linalg.norm(np.diff(P_all, axis=1), axis=-1) <= 1.0 * 0.05 + 1e-9).all()
    esc = np.asarray(final.escape_step)
    for i in np.flatnonzero(esc > 0):  # absorbing: nothing moves after the escape
        assert (E_all[i, esc[i]:] == E_all[i, esc[i]]).all()
    assert np.isfinite(E_all).all() and np.isfinite(P_all).all()
    again, _ = K.simulate_batch(cfg, prm, t, s0, keys)
    np.testing.assert_array_equal(np.asarray(again.E), np.asarray(final.E))
    other, _ = K.simulate_batch(cfg, prm, t, s0, jax.random.split(jax.random.key(1), 16))
    assert not np.array_equal(np.asarray(other.E), np.asarray(final.E))


def test_traces_once_per_config():
    g, res, t = setup("spike")
    cfg, prm = kernel_for(g, t, spec_for("spike", 10))
    E0, P0 = surveilled_starts(g, 4, seed=8)
    keys = jax.random.split(jax.random.key(0), 4)
    K.simulate_batch(cfg, prm, t, K.initial_state(E0, P0, np.zeros(4)), keys)
    before = K.rollout_batch._cache_size(), K._start_program._cache_size()
    _, prm2 = kernel_for(g, t, spec_for("spike", 10, vp=2.0))  # new numbers, same config
    K.simulate_batch(cfg, prm2, t, K.initial_state(E0 + 0.01, P0, np.zeros(4)), keys)
    # another evader and horizon: a rollout of its own, the same start program
    K.simulate_batch(dataclasses.replace(cfg, evader="static", steps=5), prm2, t, K.initial_state(E0, P0, np.zeros(4)), keys)
    assert (K.rollout_batch._cache_size(), K._start_program._cache_size()) == (before[0] + 1, before[1])


def test_l_shape_static_pursuer_at_the_reflex_vertex_never_loses_the_evader():
    g, _, t = setup("l_shape")
    E0, _ = surveilled_starts(g, 32, seed=9)
    P0 = np.tile([1.0, 1.0], (32, 1))
    z = np.random.default_rng(10).standard_normal((32, 300))
    final = run_kernel("l_shape", "static", E0, P0, z, 0.05)
    assert not np.asarray(final.escaped).any()


@pytest.mark.parametrize("name", ["spike", "zigzag4", "office58"])
def test_rounding_directions_by_cross_products_agree_with_angles(name):
    """The field mode's arctan-free sector test against the angle one, at random points and exactly
    on the sector boundaries (along ±e_a, ±e_b and the rounding normals)."""
    import jax.numpy as jnp

    import pe_jax.geometry as G
    from kernel_helpers import random_points

    g, _, t = setup(name)
    R = t.reflex_xy.shape[0]
    tol = 1e-9 * g.spec.tol.scale
    v, ea, eb = (np.asarray(x) for x in (t.reflex_xy, t.reflex_e_a, t.reflex_e_b))
    on_borders = np.concatenate([v + 0.01 * d for d in (ea, -eb, -ea, eb, np.stack([-ea[:, 1], ea[:, 0]], 1),
                                                          np.stack([eb[:, 1], -eb[:, 0]], 1))])
    pts = random_points(g, 500, np.random.default_rng(1))
    q = np.concatenate([np.repeat(pts, R, axis=0), on_borders])
    idx = np.concatenate([np.tile(np.arange(R), len(pts)), np.tile(np.arange(R), 6)])
    by_angle = G.rounding_directions(jnp.asarray(idx), jnp.asarray(q), t, tol)
    by_cross = G.rounding_directions_by_cross(jnp.asarray(idx), jnp.asarray(q), t, tol)
    np.testing.assert_array_equal(np.asarray(by_angle), np.asarray(by_cross))


@pytest.mark.parametrize("K_rows,N_cols", [(7, 5), (300, 301)])  # one block, and many with a ragged last
def test_min_plus_is_the_plain_reduction(K_rows, N_cols):
    rng = np.random.default_rng(K_rows)
    v = rng.uniform(0, 10, (64, K_rows))
    v[:, ::3] = np.inf  # invisible reflex vertices
    M = np.where(rng.random((K_rows, N_cols)) < 0.3, rng.uniform(0, 10, (K_rows, N_cols)), np.inf)
    M[:, 0] = np.inf  # a column no row reaches
    v, M = np.round(v), np.round(M)  # ties, where argmin takes the least k
    low, arg = jax.jit(jax.vmap(lambda x: G.min_plus(x, jnp.asarray(M), with_argmin=True)))(v)
    plane = v[:, :, None] + M[None]
    np.testing.assert_array_equal(np.asarray(low), plane.min(axis=1))
    np.testing.assert_array_equal(np.asarray(arg), plane.argmin(axis=1))
    assert (plane == plane.min(axis=1, keepdims=True)).sum(axis=1).max() > 1  # not vacuous: some ties
    np.testing.assert_array_equal(np.asarray(jax.jit(jax.vmap(lambda x: G.min_plus(x, jnp.asarray(M))))(v)), np.asarray(low))


@pytest.mark.parametrize("N,density", [(5, 0.5), (301, 0.1), (700, 0.02)])  # one block; ragged last blocks
def test_blocked_prevention_distances_are_the_plain_ones(N, density):
    """geometry.prevention_distances (a loop over the MVG's non-empty blocks) against the min over
    the MVG row; the blocks hold the MVG (MapTensors.mvg_from_blocks)."""
    from types import SimpleNamespace

    from precompute.maptensors import MapTensors
    from precompute.tensors import MVG_BLOCK_SIDE, mvg_blocks

    rng = np.random.default_rng(N)
    lo = rng.uniform(0, 50, (N, 2))
    # regions see the nearby ones (what makes blocks empty) and a few far ones
    near = np.linalg.norm(lo[:, None] - lo[None], axis=-1) < 50 * np.sqrt(density / np.pi)
    mvg = near | (rng.random((N, N)) < density / 20)
    mvg = mvg | mvg.T | np.eye(N, dtype=bool)
    blocks = mvg_blocks(mvg, np.concatenate([lo, lo + rng.uniform(0, 3, (N, 2))], axis=1))
    t = SimpleNamespace(mvg=mvg, num_regions=N, **blocks)
    np.testing.assert_array_equal(MapTensors.mvg_from_blocks(t), mvg)
    d = np.round(rng.uniform(0, 20, (32, N)))  # ties
    d[:, ::5] = np.inf  # regions out of reach
    dev = SimpleNamespace(**{k: jnp.asarray(v) for k, v in blocks.items()})
    got = jax.jit(jax.vmap(lambda x: G.prevention_distances(x, dev)))(jnp.asarray(d, jnp.float32))
    want = np.where(mvg[None], d[:, :, None], np.inf).min(axis=1)
    np.testing.assert_array_equal(np.asarray(got), want.astype(np.float32))
    assert len(blocks["mvg_block_rows"]) < (-(-N // MVG_BLOCK_SIDE)) ** 2 or N <= MVG_BLOCK_SIDE  # some blocks are empty and skipped


def test_min_plus_does_not_materialise_the_plane_per_point():
    # the reason it loops (geometry.min_plus): reduced at once, XLA's CPU backend kept the vmapped
    # (B, K, N) plane, 12 GB for a chunk of office128's guard field; measured here: 277 MB at once
    # (jnp.min(v[:, None] + M, axis=0)), 1 MB looped. M is an argument: a constant M was fused either way.
    B, K_rows, N_cols = 256, 512, 512
    f = jax.jit(jax.vmap(G.min_plus, in_axes=(0, None)))
    compiled = f.lower(jnp.zeros((B, K_rows), jnp.float32), jnp.zeros((K_rows, N_cols), jnp.float32)).compile()
    temp, plane = compiled.memory_analysis().temp_size_in_bytes, B * K_rows * N_cols * 4
    assert temp < plane / 8, (temp, plane)


@pytest.mark.parametrize("name", ["zigzag4", "office58"])
def test_threat_slots_are_the_threats_of_the_pursuers_regions(name):
    """The valid threat slots of P are the threats (v, δ) of the regions holding P, in ascending
    2v + δ: at random points and at every region vertex (where several regions hold P)."""
    g, _, t = setup(name)
    spec = spec_for(name, steps=1)
    cfg, prm = kernel_for(g, t, spec)
    corners = np.asarray(t.region_edges)[:, :, 0][np.asarray(t.region_valid)]
    pts = np.concatenate([random_points(g, 500, np.random.default_rng(3)), corners])
    slots, (ids, ok) = jax.jit(jax.vmap(lambda p: (K.threat_slots(cfg, t, p, prm.tol), G.regions_of(p, t, prm.tol))))(pts)
    threats = np.asarray(t.threats).reshape(len(t.threats), -1)
    several = 0
    for k in range(len(pts)):
        held = np.asarray(ids[k])[np.asarray(ok[k])]
        several += len(held) > 1
        want = np.flatnonzero(threats[held].any(axis=0))
        valid = np.asarray(slots.valid[k])
        got = (2 * np.asarray(slots.v[k]) + np.asarray(slots.d[k]))[valid]
        assert got.tolist() == want.tolist(), (k, pts[k])
    assert several > 0


def test_membership_words_test_mvg_adjacency_as_the_bits_of_the_words_do():
    """kernel.judge_parts' region test: the candidates' MVG words ANDed with the point's own region
    bits (geometry.membership_words) is word_bits over the point's regions, at region ids in every
    word, invalid slots included."""
    rng = np.random.default_rng(11)
    N, C, O = 301, 33, 64
    W = -(-N // 32)
    words = jnp.asarray(rng.integers(-2**31, 2**31 - 1, (C, W), dtype=np.int64).astype(np.int32))
    ids = rng.integers(0, N, (O, 7)).astype(np.int32)
    ok = rng.random((O, 7)) < 0.4
    ids[ok.sum(1) == 0, 0] = -1  # a point in no region
    mine = G.membership_words(jnp.asarray(ids), jnp.asarray(ok & (ids >= 0)), W)
    got = ((words[None] & mine[:, None]) != 0).any(axis=-1)
    want = (G.word_bits(words, jnp.maximum(jnp.asarray(ids), 0)) & jnp.asarray(ok & (ids >= 0))[None]).any(axis=-1).T
    np.testing.assert_array_equal(np.asarray(got), np.asarray(want))
    assert np.asarray(got).any() and not np.asarray(got).all()


def test_first_true_and_first_argmin_are_argmax_and_argmin():
    """geometry.first_true / first_argmin (min over indices) choose as jnp.argmax / argmin: the lowest
    index, among ties and infinities, 0 where nothing holds."""
    rng = np.random.default_rng(12)
    x = np.round(rng.uniform(0, 4, (500, 37)))  # ties
    x[::7] = np.inf
    x[1::7, :5] = np.inf
    mask = rng.random((500, 37)) < 0.05
    mask[::9] = False
    np.testing.assert_array_equal(np.asarray(jax.vmap(G.first_argmin)(jnp.asarray(x))), x.argmin(axis=1))
    np.testing.assert_array_equal(np.asarray(jax.vmap(G.first_true)(jnp.asarray(mask))), mask.argmax(axis=1))
    # along the last axis of a batch, as geometry.closest_points_of_regions takes it
    np.testing.assert_array_equal(np.asarray(G.first_argmin(jnp.asarray(x))), x.argmin(axis=1))


@pytest.mark.parametrize("name", ["zigzag4", "office58"])
def test_the_region_test_from_the_evaders_side_is_the_candidates_words(name):
    """judge_parts' region test without the candidates' packed MVG rows (one evader position a step:
    the point's rows at the candidates' regions) is the test with them (the adversary's, the guard's),
    at random points and at region vertices, where points have several regions. With the rows, both
    ways are checked: the point's own bits ANDed with them (W ≤ C: 33 candidates) and their bits
    looked up (W > C: 3 candidates; office128's 54 words take this way)."""
    g, _, t = setup(name)
    spec = spec_for(name, steps=1)
    cfg, prm = kernel_for(g, t, spec)
    with_words = dataclasses.replace(cfg, evader="adversary")
    assert not K.uses_candidate_words(cfg) and K.uses_candidate_words(with_words)
    corners = np.asarray(t.region_edges)[:, :, 0][np.asarray(t.region_valid)]
    rng = np.random.default_rng(4)
    P = random_points(g, 64, rng)
    X = np.concatenate([random_points(g, 32, rng), corners[rng.choice(len(corners), 32)]])

    def region_ok(c, p, few=False):
        pts = K.candidates(c, prm, t, p)[:3] if few else K.candidates(c, prm, t, p)
        return K.judge_parts(c, prm, t, K.context_for(c, prm, t, p, pts), jnp.asarray(X))[0]

    W = -(-int(t.mvg.shape[0]) // 32)
    assert W <= 1 + cfg.n_headings
    assert W > 3 or name != "office58", "office58 takes both ways of the test with the rows"
    for few in (False, True) if W > 3 else (False,):
        got = jax.jit(jax.vmap(lambda p: region_ok(cfg, p, few)))(jnp.asarray(P))
        want = jax.jit(jax.vmap(lambda p: region_ok(with_words, p, few)))(jnp.asarray(P))
        np.testing.assert_array_equal(np.asarray(got), np.asarray(want))
        assert np.asarray(got).any() and not np.asarray(got).all()
