"""The tile-culled visibility of the fields (pe_jax/visibility.py) against the plain test of every wall.

Its certificates and culls are proofs about whole tiles, so the answers must be the plain ones, node
for node: checked directly on grids laid so that nodes fall on walls and on reflex vertices, and
through the fields it builds (values and rounding bits, both fields, as users compile; the guard
field to float32 rounding under the suite's cheaper code generation: ROUNDS_ALIKE below).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import shapely
from helpers import geometry
from kernel_helpers import RATIO, random_points
from xla_flags import NO_FUSION_EMITTERS, compiled_with

import jax
import jax.numpy as jnp

import pe_jax.fields as F
import pe_jax.geometry as G
import pe_jax.tensors as PT
import pe_jax.visibility as VIS
from precompute import omega as O
from precompute import tensors as T
from precompute.maptensors import FIELD_TILE_SIDE, GUARD_CODE_INF
from precompute.tolerances import kernel_tolerance

GENERATED = str(Path(__file__).parent / "data" / "gen_office16.geojson")


def _tensors(name: str, field_nodes: int = 65536):
    g = geometry(name)
    return g, T.build_tensors(g, O.compute_omega(g, RATIO.get(name, 1.0)), field_nodes=field_nodes)


@jax.jit
def _plain(points, queries, t, tol):
    return jax.vmap(lambda p, q: G.segments_clear_from(p, q, t, tol))(points, queries)


# (map, grid spacing h): the field grid starts at xmin − h, so with these spacings its nodes fall on
# the maps' integer (l_shape, pillar5, zigzag4) or decimetre (the generated floor) walls and corners;
# float32 (what users run) on each, float64 on two with walls on the grid (suite time: each case
# compiles its own programs, 5–10 s; the generated floor's 33 s, with -m slow)
GRIDS = [("l_shape", 0.125, "l_shape", (False,)), ("pillar5", 0.25, "pillar5", (False, True)),
         ("zigzag4", 0.25, "zigzag4", (False, True)), (GENERATED, 0.1, "gen_office16", (False,))]
ALIGNED = [pytest.param(name, h, x64, id=f"{label}-{'float64' if x64 else 'float32'}",
                        marks=([pytest.mark.x64] if x64 else []) + ([pytest.mark.slow] if name == GENERATED else []))
           for name, h, label, widths in GRIDS for x64 in widths]


@pytest.mark.parametrize("name,h,x64", ALIGNED)
def test_culled_visibility_is_the_plain_test_node_for_node(name, h, x64):
    xmin, ymin, xmax, ymax = geometry(name).spec.polygon.bounds
    g, t = _tensors(name, field_nodes=int(round((xmax - xmin) * (ymax - ymin) / h**2)))
    assert np.isclose(float(t.field_frame[2]), h)
    dev = PT.to_device(t)
    tol = jnp.asarray(kernel_tolerance(g.spec.tol.scale, x64=x64), dev.edges.dtype)
    pts, rows = F.field_nodes(t)
    ij = np.stack(np.divmod(rows, t.field_node_inside.shape[1]), axis=1)
    rng = np.random.default_rng(3)
    # target sets: every reflex vertex, every wall, and random chords of W between random points
    a, b = random_points(g, 40, rng), random_points(g, 40, rng)
    reflex = np.asarray(t.reflex_xy)
    sets = np.concatenate([np.repeat(reflex[:, None], 2, axis=1), np.asarray(t.edges), np.stack([a, b], axis=1)])
    onwall = len(reflex) + np.arange(len(t.edges))
    # queries: each set's ends and, per node, its foot on the set (the point nearest the node)
    xs = jnp.asarray(pts, dev.edges.dtype)
    cands = jax.vmap(lambda x: G.segment_candidates(x, jnp.asarray(sets, dev.edges.dtype)))(xs)  # (K, S, 3, 2)
    queries = cands.reshape(len(pts), -1, 2)
    query_set = np.repeat(np.arange(len(sets)), 3)
    valid = np.ones(len(sets), bool)
    valid[onwall[::7]] = False  # sets not wanted: unseen, untested
    vis = VIS.visible(ij, xs, queries, query_set, sets, valid, dev, tol)
    plain = np.asarray(_plain(xs, queries, dev, tol)) & valid[query_set][None, :]
    assert vis.shape == plain.shape
    diff = np.argwhere(vis != plain)
    assert len(diff) == 0, f"{len(diff)} of {vis.size} differ, first (node, query): {diff[:5].tolist()}"
    # the test is not vacuous: both answers occur, on walls too
    assert plain.any() and (~plain[:, valid[query_set]]).any()
    assert plain[:, np.isin(query_set, onwall)].any()


@pytest.mark.parametrize("name", ["zigzag4", pytest.param(GENERATED, id="gen_office16", marks=pytest.mark.slow)])
def test_guard_sub_batches_of_few_nodes_give_the_plain_guard_field(name):
    """The culled guard field's sub-batches of 8 nodes visit only the reflex vertices and MVG blocks
    those nodes see (fields._guard_sub_batch), and d(·, Prev(R)) splits into a straight part and one
    through the reflex vertices: still every value equal to the plain build's, float32 (on a grid of
    16384 nodes: the generated floor's plain guard build at 65536 took most of a minute)."""
    g, t = _tensors(name, field_nodes=16384)
    tol = kernel_tolerance(g.spec.tol.scale, x64=False)
    listed, real = [], F._listed

    def spy(mask, multiple=1):  # how many of each list's entries a sub-batch visits
        out = real(mask, multiple)
        jax.debug.callback(lambda n, size: listed.append((int(size), int(n))), out[1], mask.shape[0])
        return out

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(F, "_listed", spy)
        F._guard_chunk_from.clear_cache()  # else jit reuses a program traced without the spy
        culled = np.asarray(F.guard_field(t, tol, culled=True, sub_batch=8))
        jax.effects_barrier()
    F._guard_chunk_from.clear_cache()
    np.testing.assert_array_equal(culled, np.asarray(F.guard_field(t, tol, culled=False)))
    # not vacuous: some sub-batch left reflex vertices and MVG blocks out
    for size in {size for size, _ in listed}:
        assert min(n for s, n in listed if s == size) < size, size


#: Whether XLA compiles as users get it here: the suite's cheaper code generation (tests/conftest.py,
#: the fusion emitters off) rounds the culled and the plain guard builds differently in float32
#: (measured on pillar5: 2.7 % of the values, by at most 1.4e-6); as users compile, they are equal bit for bit
ROUNDS_ALIKE = not compiled_with(NO_FUSION_EMITTERS)


@pytest.mark.parametrize("name", ["pillar5", pytest.param(GENERATED, id="gen_office16", marks=pytest.mark.slow)])
def test_culled_fields_are_the_plain_ones(name):
    """Both fields, float32 (what users run): every value and rounding bit equal (a map with a hole;
    with ``-m slow`` a generated floor too: 37 s, four builds, where the node-for-node test above
    already checks its visibility). The node-for-node test covers the other maps. 16384 nodes: the
    four builds at 65536 took most of a minute."""
    g, t = _tensors(name, field_nodes=16384)
    tol = kernel_tolerance(g.spec.tol.scale, x64=False)
    culled, plain = F.with_field(t, tol, culled=True), F.with_field(t, tol, culled=False)
    np.testing.assert_array_equal(culled.field_values, plain.field_values)
    np.testing.assert_array_equal(culled.field_admissible, plain.field_admissible)
    culled_guard, plain_guard = (np.asarray(F.guard_field(t, tol, culled=c)) for c in (True, False))
    if ROUNDS_ALIKE:
        np.testing.assert_array_equal(culled_guard, plain_guard)
    else:  # the same infinities (where a wrong cull shows); values apart by float32 rounding at the map's
        # scale, far below one code (F.encode_guard), so their codes are at most one apart
        inf = culled_guard == GUARD_CODE_INF
        np.testing.assert_array_equal(inf, plain_guard == GUARD_CODE_INF)
        gap = np.abs(culled_guard[~inf].astype(np.int64) - plain_guard[~inf]).max(initial=0)
        print(f"{name}: {(culled_guard != plain_guard).mean():.2%} of the guard codes differ, by ≤ {gap}")
        assert 16 * np.finfo(np.float32).eps * g.spec.tol.scale < float(t.guard_quantum) and gap <= 1


def test_blocks_cover_every_item_in_few_padded_lengths():
    """_blocks covers 0..n in order, each block padded to at least its length and to one of block/16,
    block/4, block (few compiled shapes); _bucket's lengths are smallest·factor^k."""
    block = 1 << 10
    for n in (0, 1, 63, 64, 65, 255, 256, 257, 1023, 1024, 1025, 5000):
        spans = list(VIS._blocks(n, block))
        assert [s for s, _, _ in spans] == list(range(0, max(n, 1), block))
        assert sum(m for _, m, _ in spans) == n
        assert all(m <= size and size in (block // 16, block // 4, block) for _, m, size in spans)
    assert [VIS._bucket(n, 4096, 8) for n in (0, 4096, 4097, 32768, 32769)] == [4096, 4096, 32768, 32768, 262144]


@pytest.mark.parametrize("name,h,x64", ALIGNED)
def test_reflex_tiles_give_the_plain_sweep(name, h, x64):
    """geometry.reflex_direct from the field's reflex tiles (each tile's listed vertices against its
    listed walls, visibility.reflex_tiles) equals the plain sweep of every vertex against every wall,
    bit for bit, at points anywhere in the tiles' boxes: random points of W, points on the walls and
    a tolerance off them, the reflex vertices and points around them, and the grid's nodes (laid on
    the walls and corners here)."""
    xmin, ymin, xmax, ymax = geometry(name).spec.polygon.bounds
    g, t = _tensors(name, field_nodes=int(round((xmax - xmin) * (ymax - ymin) / h**2)))
    dev = PT.to_device(t)
    tol = jnp.asarray(kernel_tolerance(g.spec.tol.scale, x64=x64), dev.edges.dtype)
    tile_reflex, tile_walls = VIS.reflex_tiles(dev, tol, FIELD_TILE_SIDE)
    tiled = dev._replace(field_tile_reflex=jnp.asarray(tile_reflex), field_tile_walls=jnp.asarray(tile_walls))
    rng = np.random.default_rng(5)
    edges, reflex = np.asarray(t.edges, np.float64), np.asarray(t.reflex_xy, np.float64)
    s = rng.uniform(size=(400, 1))
    k = rng.integers(len(edges), size=400)
    on_wall = edges[k, 0] * (1 - s) + edges[k, 1] * s
    e = edges[k, 1] - edges[k, 0]
    normal = np.stack([-e[:, 1], e[:, 0]], 1) / np.linalg.norm(e, axis=1, keepdims=True)  # into W (left)
    tol_ = float(tol)
    around = np.repeat(reflex, 8, axis=0) + rng.normal(scale=4 * tol_, size=(8 * len(reflex), 2))
    pts = np.concatenate([random_points(g, 400, rng), on_wall, on_wall + 0.5 * tol_ * normal, on_wall + 2 * tol_ * normal,
                          reflex, around, F.field_nodes(t)[0]])
    inside = shapely.contains_xy(g.spec.polygon.buffer(tol_), pts[:, 0], pts[:, 1])
    xs = jnp.asarray(pts[inside], dev.edges.dtype)
    sweep = jax.jit(jax.vmap(lambda p, tt: G.reflex_direct(p, tt, tol), in_axes=(0, None)))
    got, want = np.asarray(sweep(xs, tiled)), np.asarray(sweep(xs, dev))
    diff = np.argwhere(got != want)
    assert len(diff) == 0, f"{len(diff)} of {got.size} differ, first (point, vertex): {diff[:5].tolist()}"
    # not vacuous: the tiles are what `got` swept, and they test fewer pairs than the plain sweep;
    # vertices seen and (but in the L-shape, whose one vertex every point sees) hidden
    assert tiled.has_reflex_tiles and not dev.has_reflex_tiles
    assert tile_reflex.shape[-1] * tile_walls.shape[-1] < len(reflex) * len(edges) or len(reflex) == 1
    assert np.isfinite(want).any() and (np.isinf(want).any() or len(reflex) == 1)
