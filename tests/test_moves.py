"""Points near walls in float32, as users run the kernel. Blocked moves (docs/step.md "Free length"):
a mover one step from a wall steps up to it, stopping the width's back-off short
(precompute.tolerances.wall_backoff). Segment tests: from a point within tol of a wall, a segment
that leans towards the wall but ends within tol of it is clear (pe_jax.geometry._edge_blocks).

Until 2026-12-22 float32 stopped 1000 of its tolerances short (0.02 · the map's scale, more than a
step), so every blocked move was no move: on office128 a pursuer 5 cm from a wall could not step up
to the Ω-border along it, and its S set emptied (README, "A third surprise")."""

from __future__ import annotations

from functools import lru_cache

import numpy as np
import pytest
import shapely
from helpers import geometry

import jax
import jax.numpy as jnp

import pe_jax.geometry as G
import pe_jax.kernel as K
import pe_jax.tensors as PT
from pe_jax.spec import RunSpec
from precompute import omega as O
from precompute import tensors as T
from precompute.tolerances import kernel_tolerance, wall_backoff
from sims.reference import Reference

RATIO = 1.5
DT = 0.05


@lru_cache(maxsize=None)
def _setup(name: str):
    g = geometry(name)
    omega = O.compute_omega(g, RATIO)
    spec = RunSpec(vp=RATIO, ve=1.0, dt=DT, steps=1, geodesic="exact")
    t = PT.to_device(T.build_tensors(g, omega))
    prm = spec.kernel_params(g.spec.tol.scale, np.float32)
    cfg = spec.kernel_config(t)
    cands = jax.jit(jax.vmap(lambda p: K.candidates(cfg, prm, t, p)))
    return g, omega, spec, t, prm, cands


def test_a_pursuer_half_a_step_from_a_wall_steps_up_to_it():
    """l_shape: P at (0.5, 0.5·L) below the wall y = 0 (L = vp·dt). The candidate heading straight
    down (φ = 3π/2) is blocked at free length 0.5·L and moves 0.5·L − backoff, not 0."""
    g, _, spec, t, prm, cands = _setup("l_shape")
    L = spec.vp * spec.dt
    P = np.array([[0.5, 0.5 * L]], np.float32)
    c = np.asarray(cands(jnp.asarray(P)))[0]
    down = 1 + 3 * spec.n_headings // 4  # candidate k + 1 has heading 2πk/K
    backoff = wall_backoff(g.spec.tol.scale, x64=False)
    assert backoff < 0.1 * L, "the back-off is small against a step"
    tol = kernel_tolerance(g.spec.tol.scale, x64=False)
    assert abs((P[0, 1] - c[down, 1]) - (0.5 * L - backoff)) <= tol
    assert c[down, 1] >= backoff - tol, "it stops short of the wall, inside W"


@pytest.mark.parametrize("name", ["spike", "office58"])
def test_float32_candidates_near_walls_are_the_references(name):
    """At points within one pursuer step of the boundary (where moves are blocked), the float32
    kernel's K + 1 candidates are the float64 reference's within the back-off and a few float32
    tolerances, except moves that graze a boundary vertex within float32's tolerance; none lies
    outside W."""
    g, omega, spec, t, prm, cands = _setup(name)
    L = spec.vp * spec.dt
    rng = np.random.default_rng(7)
    xmin, ymin, xmax, ymax = g.spec.polygon.bounds
    pts = rng.uniform([xmin, ymin], [xmax, ymax], size=(20000, 2))
    inside = shapely.contains_xy(g.spec.polygon, pts[:, 0], pts[:, 1])
    near = shapely.distance(g.spec.polygon.boundary, shapely.points(pts)) < 0.8 * L
    pts = pts[inside & near][:200]
    assert len(pts) >= 100
    got = np.asarray(cands(jnp.asarray(pts, jnp.float32)), np.float64)
    ref = Reference(g, omega, spec)
    want = np.stack([ref.candidates(p) for p in pts])
    tol32 = kernel_tolerance(g.spec.tol.scale, x64=False)
    gap = np.linalg.norm(got - want, axis=-1)
    apart = gap > wall_backoff(g.spec.tol.scale, x64=False) + 4 * tol32
    # the only others: moves that pass a boundary vertex within float32's tolerance, which blocks
    # them there (an edge's parameter range is widened by tol) where float64 passes
    vertices = shapely.points(shapely.get_coordinates(g.spec.polygon.boundary))
    for i, k in np.argwhere(apart):
        leg = shapely.LineString([pts[i], want[i, k]])
        assert shapely.distance(leg, vertices).min() <= 2 * tol32, (pts[i], k, got[i, k], want[i, k])
    print(f"{name}: {apart.sum()} of {apart.size} candidates apart from the reference's (vertex grazes)")
    assert apart.mean() < 0.01
    moved = np.linalg.norm(got - pts[:, None], axis=-1)[:, 1:]
    partway = (moved > 2 * wall_backoff(g.spec.tol.scale, x64=False)) & (moved < L - 4 * tol32)
    assert partway.sum() >= 100, "blocked candidates move up to the wall (the old back-off moved none)"
    assert shapely.covers(g.spec.polygon.buffer(tol32), shapely.points(got.reshape(-1, 2))).all()


def test_a_segment_leaning_towards_the_wall_from_within_tol_of_it_is_clear():
    """l_shape's wall x = 1 (y from 1 to 2, W to its west) ends at the reflex vertex (1, 1). From p
    half a float32 tolerance west of the wall, the segment to (1, 1) leans towards the wall and stays
    in W: clear. The old test (the direction of p → q against the edge) blocked every such segment
    shorter than δ·|e|/tol, here 0.5; a float32 field node 0.7 mm off a wall of office58 read 0.59
    for its distance 0.009 to the wall's end that way. Into the obstacle beyond tol it is blocked."""
    g, _, _, t, prm, _ = _setup("l_shape")
    tol = float(prm.tol)
    clear = jax.jit(lambda p, q: G.segment_clear(p, q, t, prm.tol))
    f32 = lambda *xy: jnp.asarray(xy, jnp.float32)  # noqa: E731
    assert bool(clear(f32(1 - tol / 2, 1.3), f32(1.0, 1.0)))
    assert bool(clear(f32(1 - tol / 2, 1.3), f32(1.0, 1.9)))  # along the wall
    assert bool(clear(f32(1.0, 1.3), f32(1 + tol / 2, 1.1)))  # ends within tol of the wall
    assert not bool(clear(f32(1.0, 1.3), f32(1.2, 1.1)))  # from the wall into the obstacle
    assert not bool(clear(f32(1 - tol / 2, 1.3), f32(1.05, 1.6)))


@pytest.mark.slow
def test_float32_field_nodes_near_walls_hold_the_exact_distances():
    """office58's float32 distance field (the default grid, as users build it; 30 s here): at every
    node within 2 float32 tolerances of the boundary (795), d(node, v) for each reflex vertex v is the
    exact geodesic within float32 rounding. Before the segment test's fix one node, 0.04 mm off a
    wall, read 0.59 for 0.009 (office128: 3 nodes, 252 columns, up to 1.67 off)."""
    import pe_jax.fields as F

    g = geometry("office58")
    tol = kernel_tolerance(g.spec.tol.scale, x64=False)
    tensors = F.with_field(T.build_tensors(g, O.compute_omega(g, RATIO)), tol)
    frame, inside = np.asarray(tensors.field_frame), np.asarray(tensors.field_node_inside)
    i, j = np.nonzero(inside)
    nodes = np.stack([frame[0] + frame[2] * i, frame[1] + frame[2] * j], -1)
    near = shapely.distance(g.spec.polygon.boundary, shapely.points(nodes)) <= 2 * tol
    assert near.sum() > 500
    want = g.geodesic.to_reflex(nodes[near])
    got = np.asarray(tensors.field_values)[i[near], j[near], : g.num_reflex].astype(np.float64)
    assert (np.isfinite(got) == np.isfinite(want)).all()
    finite = np.isfinite(want)
    assert np.abs(got[finite] - want[finite]).max() <= 1e-4
