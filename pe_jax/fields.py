"""The geodesic distance field: exact values at grid nodes, interpolated from the visible corners.

The kernel's exact geodesics (:mod:`pe_jax.geometry`) test visibility against every boundary edge,
for every reflex vertex and every Ω-segment, for every candidate: far too slow for thousands of
trajectories on office58. The field stores, at the nodes of a square grid of spacing h (MapTensors
``field_*``), the exact values of d(·, v), d(·, Ω(v, δ)), d(·, ρ(v, δ)) and the admissible rounding
directions, computed once by those exact functions. A query point x is answered from the corners of
its cell that lie in W and that x sees (a test against the cell's few edges only), with bilinear
weights renormalised over them.

Error bound: a geodesic distance f is 1-Lipschitz along any segment inside W, so |f(x) − f(c)| ≤
|x − c| for every corner c that x sees; the weighted mean over those corners is therefore within
max |x − c| ≤ √2·h of f(x) (:func:`error_bound`), plus float rounding at the nodes. The
admissible directions are those of the visible corner with the largest weight (the kernel classifies
x's own direction instead where x sees the vertex); they can differ from x's own near a ridge of the
shortest-path map. A point that sees none of its
cell's corners (possible only in a gap of W narrower than h) gets inf; ``tests/test_fields.py``
measures that this does not happen at random points of the bundled maps.
"""

from __future__ import annotations

import dataclasses
from collections import deque
from concurrent.futures import ThreadPoolExecutor
from functools import partial

import jax
import jax.numpy as jnp
import numpy as np

from pe_jax import geometry as G
from pe_jax import tensors as PT
from pe_jax import visibility as VIS
from precompute.maptensors import FIELD_TILE_SIDE, GUARD_CODE_DTYPE, GUARD_CODE_INF, GUARD_CODE_MAX, MapTensors

#: A visible corner keeps at least this weight, so a point on a cell side still uses its corners.
MIN_WEIGHT = 1e-3
ADM_CCW, ADM_CW = 1, 2


def error_bound(t: MapTensors) -> float:
    """The interpolation error bound √2·h (a length)."""
    return float(np.sqrt(2.0) * np.asarray(t.field_frame)[2])


def error_bound_of(t: MapTensors):
    """:func:`error_bound` inside jit (a traced scalar)."""
    return jnp.sqrt(2.0) * t.field_frame[2]


def _states(R: int):
    """The field's 2R states (v, δ) in column order: v (2R,), δ (2R,)."""
    return jnp.repeat(jnp.arange(R), 2), jnp.tile(jnp.arange(2), R)


def _node_queries(x, t: MapTensors):
    """The points whose visibility from node x the distance field needs, in :func:`_split_vis`'s
    order: the reflex vertices, the candidates of every Ω-border segment and of every prevention ray
    (geometry.segment_candidates). → (R + 6R·S + 6R, 2)"""
    v, d = _states(t.reflex_xy.shape[0])
    omega = G.segment_candidates(x, t.omega_segments[v, d])
    ray = G.segment_candidates(x, t.prevention_ray[v, d][:, None])
    return jnp.concatenate([t.reflex_xy, omega.reshape(-1, 2), ray.reshape(-1, 2)])


def _split_vis(vis, t: MapTensors):
    """:func:`_node_queries`' visibility (…) split into reflex (R,), Ω (2R, S, 3) and ray (2R, 1, 3)."""
    R, S = t.reflex_xy.shape[0], t.omega_segments.shape[2]
    return vis[:R], vis[R : R + 6 * R * S].reshape(2 * R, S, 3), vis[R + 6 * R * S :].reshape(2 * R, 1, 3)


def _distance_target_sets(t: MapTensors):
    """The target sets of :func:`_node_queries` (pe_jax.visibility): vertices (T, 2, 2), whether each
    is wanted (T,), and each query's set (Q,). A reflex vertex is its own set; a segment's three
    candidates share the segment."""
    R, S = t.num_reflex, t.omega_segments.shape[2]
    reflex = np.repeat(np.asarray(t.reflex_xy)[:, None], 2, axis=1)
    verts = np.concatenate([reflex, np.asarray(t.omega_segments).reshape(-1, 2, 2),
                            np.asarray(t.prevention_ray).reshape(-1, 2, 2)])
    valid = np.concatenate([np.ones(R, bool), np.asarray(t.omega_segment_valid).ravel(), np.ones(2 * R, bool)])
    query_set = np.concatenate([np.arange(R), R + np.repeat(np.arange(2 * R * S), 3), R + 2 * R * S + np.repeat(np.arange(2 * R), 3)])
    return verts, valid, query_set


def _node_values(x, t: MapTensors, tol, vis=None):
    """Exact values at one node x: (5R,) distances and (R,) admissibility bits; ``vis`` (Q,) the
    visibility of :func:`_node_queries` where the caller has it (else tested against every wall)."""
    R = t.reflex_xy.shape[0]
    vis_r, vis_o, vis_ray = _split_vis(vis, t) if vis is not None else (None, None, None)
    direct = G.reflex_direct(x, t, tol, vis_r)
    dist, q = G.geodesic_to_reflex(x, direct, t, tol)
    adm = G.rounding_directions(jnp.arange(R), q, t, tol)
    bits = adm[:, 0].astype(jnp.uint8) * ADM_CCW + adm[:, 1].astype(jnp.uint8) * ADM_CW
    v, d = _states(R)
    omega = G.distance_to_omega(x, direct, v, d, t, tol, vis_o)
    ray = G.distance_to_prevention_ray(x, direct, v, d, t, tol, vis_ray)
    return jnp.concatenate([dist, omega, ray]), bits


@jax.jit
def _values_chunk(xs, t: MapTensors, tol):
    return jax.vmap(lambda x: _node_values(x, t, tol))(xs)


@jax.jit
def _values_chunk_from(xs, queries, vis, t: MapTensors, tol):  # the candidates are recomputed (cheap)
    return jax.vmap(lambda x, s: _node_values(x, t, tol, s))(xs, vis)


@jax.jit
def _queries_chunk(xs, t: MapTensors, tol):
    return jax.vmap(lambda x: _node_queries(x, t))(xs), None


def field_nodes(t: MapTensors):
    """The field's nodes in W: their points (K, 2) and their rows (K,) in the flattened (GX·GY) grid."""
    x0, y0, h = (float(v) for v in np.asarray(t.field_frame)[:3])
    gx, gy = t.field_node_inside.shape
    X, Y = np.meshgrid(x0 + h * np.arange(gx), y0 + h * np.arange(gy), indexing="ij")
    rows = np.flatnonzero(np.asarray(t.field_node_inside).ravel())
    return np.stack([X.ravel(), Y.ravel()], axis=1)[rows], rows


def coarse_tiles(rows, t: MapTensors):
    """The coarsest visibility tile (visibility.TILE_LEVELS[0] nodes a side) of each node at
    flattened grid ``rows`` (k,), as one integer id. → (k,) int"""
    gy = t.field_node_inside.shape[1]
    k0 = VIS.TILE_LEVELS[0]
    i, j = np.divmod(np.asarray(rows), gy)
    return (i // k0) * (gy // k0 + 1) + j // k0


def _node_chunks(t: MapTensors, chunk: int, by_tiles: bool):
    """The field's nodes in chunks of at most ``chunk``: (rows, points). With ``by_tiles`` each chunk
    holds whole tiles of visibility.TILE_LEVELS[0] nodes a side (so that a chunk's tiles are
    tested once), as many as fit."""
    pts, rows = field_nodes(t)
    if not by_tiles:
        return [(rows[s : s + chunk], pts[s : s + chunk]) for s in range(0, len(pts), chunk)]
    tile = coarse_tiles(rows, t)
    # by coarse tile, and within one in Z order: an aligned run of 4^k nodes is a square where the
    # nodes are all in W (the guard's sub-batches)
    i, j = np.divmod(rows, t.field_node_inside.shape[1])
    k0 = VIS.TILE_LEVELS[0]
    z = sum((((i % k0) >> b & 1) << 2 * b) | (((j % k0) >> b & 1) << 2 * b + 1) for b in range(k0.bit_length()))
    order = np.lexsort((z, tile))
    rows, pts, tile = rows[order], pts[order], tile[order]
    starts = np.flatnonzero(np.r_[True, np.diff(tile) != 0])
    cuts = [0]
    for first, end in zip(starts, np.r_[starts[1:], len(rows)]):
        if end - cuts[-1] > chunk and first > cuts[-1]:
            cuts.append(first)
        while end - cuts[-1] > chunk:  # a tile of more nodes than a chunk
            cuts.append(cuts[-1] + chunk)
    cuts.append(len(rows))
    return [(rows[a:b], pts[a:b]) for a, b in zip(cuts[:-1], cuts[1:])]


#: Chunks of the distance field computed at once, in threads (:func:`_by_chunks`): the visibility's
#: NumPy part of one (one core) overlaps the other's XLA work (both cores). The guard field takes one at
#: a time, since its build sets the precompute's peak (benchmarks/precompute_shortcuts.py guard-peak:
#: the README's "Scale").
CHUNKS_IN_FLIGHT = 2


def _by_chunks(chunk_fn, t: MapTensors, tol: float, chunk: int, on_progress, queries=None, in_flight: int = 1):
    """``chunk_fn(xs, device tensors, tol)`` over the field's nodes in chunks of ``chunk`` (the last one
    padded: one compiled shape), calling ``on_progress(done, total)`` after each. With ``queries`` =
    (query_fn, target sets): chunks of whole tiles, and ``chunk_fn(xs, points, vis, device tensors,
    tol)`` with the nodes' query points and the pairs whose answer is not needed (or None),
    ``query_fn(xs, tensors, tol)``, and their visibility from pe_jax.visibility. ``in_flight``
    chunks are computed at once, in threads. → yields (rows of the chunk's nodes, its outputs as NumPy, cut to those nodes)"""
    dev = PT.to_device(t)
    tol_ = jnp.asarray(tol, dev.edges.dtype)
    chunks = _node_chunks(t, chunk, by_tiles=queries is not None)
    total, done = sum(len(r) for r, _ in chunks), 0
    gy = t.field_node_inside.shape[1]

    def one(rows, block):
        xs = jnp.asarray(np.concatenate([block, np.repeat(block[-1:], chunk - len(block), axis=0)]), dev.edges.dtype)
        if queries is None:
            out = chunk_fn(xs, dev, tol_)
        else:
            query_fn, (verts, valid, query_set) = queries
            ij = np.stack(np.divmod(rows, gy), axis=1)
            points, known = query_fn(xs, dev, tol_)
            known = None if known is None else np.asarray(known)
            vis = VIS.visible(ij, xs, points, query_set, verts, valid, dev, tol_, known=known)
            out = chunk_fn(xs, points, jnp.asarray(vis), dev, tol_)
        return rows, jax.tree_util.tree_map(lambda a: np.asarray(a)[: len(block)], out)

    for rows, out in _in_order(one, chunks, in_flight):
        yield rows, out
        done += len(rows)
        if on_progress is not None:
            on_progress(done, total)


def _in_order(fn, items, in_flight: int):
    """``fn(*item)`` for each of ``items``, ``in_flight`` at once in threads (one: here, without a
    thread), yielded in order. JAX's x64 setting is thread-local: the caller's goes with each call."""
    if in_flight == 1:
        yield from (fn(*item) for item in items)
        return
    x64 = bool(jax.config.jax_enable_x64)

    def call(item):
        with jax.enable_x64(x64):
            return fn(*item)

    with ThreadPoolExecutor(in_flight) as pool:
        pending = deque()
        for item in items:
            pending.append(pool.submit(call, item))
            if len(pending) == in_flight:
                yield pending.popleft().result()
        while pending:
            yield pending.popleft().result()


def _field_dtype():
    """float64 if JAX has x64 enabled, else float32 (the fields' values)."""
    return np.float64 if jnp.zeros(()).dtype == jnp.float64 else np.float32


#: The fields cull their segment tests by tiles (pe_jax.visibility) from this many plain tests a node
#: (queries × walls) on; below it the plain test is cheaper, compiling included: first builds,
#: culled against plain (benchmarks/precompute_shortcuts.py first-builds): the generated 16-vertex
#: floor's field, 7.5k tests, 8.5 s against 4.1; office58's guard field, 43k, 15.4 against 16.0;
#: its field, 90k, 16.0 against 34.5.
CULL_FROM_TESTS = 50_000


def _culled(culled, queries: int, t: MapTensors) -> bool:
    return queries * t.edges.shape[0] >= CULL_FROM_TESTS if culled is None else culled


def with_field(t: MapTensors, tol: float, chunk: int = 4096, on_progress=None, culled: bool | None = None) -> MapTensors:
    """``t`` (NumPy arrays, as precompute/ made it) with ``field_values`` and ``field_admissible``
    filled in by the exact kernel functions, in float64 if JAX has x64 enabled, else float32.
    ``on_progress(done, total)`` is called after each chunk of nodes. ``culled`` tests visibility
    with pe_jax.visibility's tiles (the same answers); ``False`` tests every wall at every node;
    ``None`` (default) the cheaper for the map (:data:`CULL_FROM_TESTS`)."""
    if t.has_field:
        return t
    gx, gy = t.field_node_inside.shape
    R = t.num_reflex
    values = np.full((gx * gy, 5 * R), np.inf, dtype=_field_dtype())
    bits = np.zeros((gx * gy, R), dtype=np.uint8)
    sets = _distance_target_sets(t)
    chunks = (_by_chunks(_values_chunk_from, t, tol, chunk, on_progress, (_queries_chunk, sets), CHUNKS_IN_FLIGHT)
              if _culled(culled, len(sets[2]), t) else _by_chunks(_values_chunk, t, tol, chunk, on_progress))
    for rows, (v, b) in chunks:
        values[rows], bits[rows] = v, b
    dev = PT.to_device(t)
    tile_reflex, tile_walls = VIS.reflex_tiles(dev, jnp.asarray(tol, dev.edges.dtype), FIELD_TILE_SIDE)
    return t._replace(field_values=values.reshape(gx, gy, 5 * R), field_admissible=bits.reshape(gx, gy, R),
                      field_tile_reflex=tile_reflex, field_tile_walls=tile_walls)


def _guard_queries(x, t: MapTensors, tol):
    """The points whose visibility from node x the guard field needs: each region's closest point
    (geometry.closest_points_of_regions), then the reflex vertices (N + R, 2); and those whose answer
    it does not need (N + R,) bool: the regions x is inside or its regions are MVG-adjacent to
    (geometry.straight_legs takes the straight leg to them whatever the test says)."""
    x0, inside = G.closest_points_of_regions(x, t, tol)
    ids, ok = G.regions_of(x, t, tol)
    known = G.seen_rows(G.mvg_words_of(ids, ok, t), t.num_regions) | inside
    return jnp.concatenate([x0, t.reflex_xy]), jnp.concatenate([known, jnp.zeros(t.num_reflex, bool)])


#: The culled guard field takes chunks of whole coarsest tiles (up to 4096 nodes); its queries are
#: computed this many nodes at a time (its values GUARD_SUB_BATCH at a time): vmapped over 4096,
#: every region's closest points for every node alone are 0.9 GB on office256 (4096 nodes × 3362
#: regions × 8 feet × 2 × 4 B).
VALUES_BATCH = 512


@jax.jit
def _guard_queries_chunk(xs, t: MapTensors, tol):
    return jax.lax.map(lambda x: _guard_queries(x, t, tol), xs, batch_size=VALUES_BATCH)


def _guard_target_sets(t: MapTensors):
    """The target sets of :func:`_guard_queries`: each region's vertices (padded with its first), each
    reflex vertex. → vertices (N + R, M, 2), wanted (N + R,), each query's set (N + R,)"""
    N, R = t.num_regions, t.num_reflex
    starts = np.asarray(t.region_edges)[:, :, 0]  # (N, M, 2)
    valid = np.asarray(t.region_valid)
    regions = np.where(valid[..., None], starts, starts[:, :1])
    reflex = np.repeat(np.asarray(t.reflex_xy)[:, None], regions.shape[1], axis=1)
    return np.concatenate([regions, reflex]), np.ones(N + R, bool), np.arange(N + R)


def _guard_node_values(x, t: MapTensors, tol):
    """Exact d(x, R) and d(x, Prev(R)) for every region R at one node, tested against every wall (the
    culled build: :func:`_guard_sub_batch`). → (2N,)"""
    N = t.num_regions
    ids, ok = G.regions_of(x, t, tol)
    seen = G.seen_rows(G.mvg_words_of(ids, ok, t), N)
    d, _, _ = G.distances_to_regions(x, G.reflex_direct(x, t, tol), seen, t, tol)
    return jnp.concatenate([d, G.prevention_distances(d, t)])


@jax.jit
def _guard_chunk(xs, t: MapTensors, tol):
    return encode_guard(jax.vmap(lambda x: _guard_node_values(x, t, tol))(xs), t.guard_quantum)


def encode_guard(values, quantum):
    """The guard's field values (..., 2N) as codes of ``quantum``: d(·, R) (columns [0, N)) rounded
    down and d(·, Prev(R)) ([N, 2N)) rounded up, so that a decoded gap d(E′, R)·vp/ve − d(c, Prev(R))
    is never above the one from the values and the guard errs on its own side (up to the float
    rounding of the quotient); inf → GUARD_CODE_INF. → (..., 2N) uint16"""
    N = values.shape[-1] // 2
    scaled = values / quantum
    codes = jnp.concatenate([jnp.floor(scaled[..., :N]), jnp.ceil(scaled[..., N:])], axis=-1)
    codes = jnp.where(jnp.isfinite(values), jnp.clip(codes, 0, GUARD_CODE_MAX), GUARD_CODE_INF)
    return codes.astype(GUARD_CODE_DTYPE)


def decode_guard(codes, quantum):
    """Distances from :func:`encode_guard`'s codes, in ``quantum``'s float width. → codes' shape"""
    return jnp.where(codes == GUARD_CODE_INF, jnp.inf, codes.astype(quantum.dtype) * quantum)


def guard_error_bound(t: MapTensors) -> float:
    """How far a guard column read from the field (:func:`interpolate` of the codes) can be from
    the exact distance: :func:`error_bound` plus one code."""
    return error_bound(t) + float(np.asarray(t.guard_quantum))


#: Nodes per sub-batch of the culled guard field (an 8 × 8 square where the nodes are all in W, see
#: :func:`_node_chunks`). A sub-batch's min-plus loops visit only the reflex vertices some node of it
#: sees and the MVG blocks whose rows hold a region some node of it has a straight leg to. On office256's
#: guard field 64 was fastest (benchmarks/precompute_shortcuts.py guard-sub-batches: 1.31 ms a node
#: against 1.44 at 128, 1.47 at 256 and 1.44 at 32; smaller unions, more loops).
GUARD_SUB_BATCH = 64


def _listed(mask, multiple: int = 1):
    """The indices where ``mask`` (n,) holds, first, padded with 0 to a multiple of ``multiple``, and
    how many there are. → (L,) int32, () int32"""
    size = -(-mask.shape[0] // multiple) * multiple
    return jnp.nonzero(mask, size=size, fill_value=0)[0].astype(jnp.int32), mask.sum(dtype=jnp.int32)


def _guard_sub_batch(xs, queries, vis, t: MapTensors, tol, reflex_prev):
    """:func:`_guard_node_values` of the nodes xs (S, 2) at once, the same values in less work: with
    d(x, R') = min(straight leg, min over visible reflex v of |x v| + d(v, R')),

        d(x, Prev(R)) = min(min over R' ∈ Prev(R) of the straight leg to R',
                            min over visible v of |x v| + d(v, Prev(R)))

    (min and a rounded + commute, so these are the same bits), where ``reflex_prev`` (R, N) holds
    d(v, Prev(R)). Both loops run over what some node of xs sees only (:data:`GUARD_SUB_BATCH`).
    ``queries`` (S, N + R, 2) are :func:`_guard_queries` and ``vis`` (S, N + R) their visibility. → (S, 2N)"""
    N, R = t.num_regions, t.num_reflex

    def legs(x, q, v):
        # no ``seen``: v already reports the regions MVG-adjacent to x's as seen (_guard_queries' known pairs)
        straight, _, inside = G.straight_legs(x, False, t, tol, v[:N], q[:N])
        return straight, inside, G.reflex_direct(x, t, tol, v[N:])

    straight, inside, direct = jax.vmap(legs)(xs, queries, vis)  # (S, N), (S, N), (S, R)
    if R:
        rows, k = _listed(jnp.isfinite(direct).any(axis=0), G.MIN_PLUS_BLOCK)
        via, via_prev = (jax.vmap(lambda dv, M=M: G.min_plus_rows(dv, M, rows, k))(direct)
                         for M in (t.reflex_region_dist, reflex_prev))
    else:
        via = via_prev = jnp.full(straight.shape, jnp.inf, straight.dtype)
    b = t.mvg_block_edges.shape[1]
    nb = -(-N // b)
    finite = jnp.zeros((nb * b,), bool).at[:N].set(jnp.isfinite(straight).any(axis=0)[t.mvg_block_order])
    blocks, count = _listed(finite.reshape(nb, b).any(axis=1)[t.mvg_block_rows])
    straight_prev = jax.vmap(lambda s: G.prevention_distances(s, t, blocks, count))(straight)
    d = jnp.where(inside, 0.0, jnp.minimum(straight, via))
    return jnp.concatenate([d, jnp.minimum(straight_prev, via_prev)], axis=1)


@partial(jax.jit, static_argnames="sub_batch")
def _guard_chunk_from(xs, queries, vis, t: MapTensors, tol, reflex_prev, sub_batch: int = GUARD_SUB_BATCH):
    split = lambda a: a.reshape(-1, sub_batch, *a.shape[1:])  # noqa: E731
    out = jax.lax.map(lambda a: _guard_sub_batch(*a, t, tol, reflex_prev), (split(xs), split(queries), split(vis)))
    return encode_guard(out.reshape(xs.shape[0], -1), t.guard_quantum)


@jax.jit
def _reflex_prevention_distances(t: MapTensors):
    """d(v, Prev(R)) for every reflex vertex v and region R. → (R, N)"""
    return jax.vmap(lambda d: G.prevention_distances(d, t))(t.reflex_region_dist)


def guard_field(t: MapTensors, tol: float, chunk: int = 4096, on_progress=None, culled: bool | None = None,
                sub_batch: int = GUARD_SUB_BATCH, in_flight: int = 1):
    """The eq. 3.1 guard's field columns (GX, GY, 2N) at ``t``'s field nodes, a device array of
    :func:`encode_guard`'s codes of the exact d(·, R) at [0, N) and d(·, Prev(R)) at N + R
    (docs/step.md "The eq. 3.1 guard"), GUARD_CODE_INF at nodes outside W; computed in float64 with
    x64, else float32. They do not depend on the speeds: one per map and float width.
    ``culled`` as in :func:`with_field`; the culled build takes its nodes ``sub_batch`` at a time
    (:func:`_guard_sub_batch`; ``chunk`` a multiple of it) and ``in_flight`` chunks at once (one by
    default: the guard's build sets the precompute's peak, :data:`CHUNKS_IN_FLIGHT`)."""
    gx, gy = t.field_node_inside.shape
    N = t.num_regions
    values = jnp.full((gx, gy, 2 * N), GUARD_CODE_INF, GUARD_CODE_DTYPE)
    R = t.num_reflex
    # the guard needs no distance field: not moved to the device (345 MB on office256)
    t = t._replace(field_values=np.zeros((0, 0, 5 * R)), field_admissible=np.zeros((0, 0, R), np.uint8))
    if _culled(culled, N + R, t):
        if chunk % sub_batch:
            raise ValueError(f"the guard field's chunk ({chunk}) must be a multiple of its sub-batch ({sub_batch})")
        reflex_prev = _reflex_prevention_distances(PT.to_device(t))
        chunk_fn = partial(_guard_chunk_from, reflex_prev=reflex_prev, sub_batch=sub_batch)
        chunks = _by_chunks(chunk_fn, t, tol, chunk, on_progress, (_guard_queries_chunk, _guard_target_sets(t)), in_flight)
    else:
        chunks = _by_chunks(_guard_chunk, t, tol, chunk, on_progress)
    for rows, v in chunks:
        values = set_nodes(values, rows, v)
    return values


@partial(jax.jit, donate_argnums=0)
def _set_nodes(buf, i, j, v):
    return buf.at[i, j].set(v)


def set_nodes(buf, rows, v, pad_to: int = 4096):
    """``buf`` (GX, GY, C), a device array, with the nodes at flattened ``rows`` (k,) set to ``v``
    (k, C), in place (the buffer is donated: a guard field is never held twice, 1.8 GB on
    office256). Rows are padded to a multiple of ``pad_to`` (repeating the last: few compiled
    shapes). → the updated buffer"""
    n = -(-len(rows) // pad_to) * pad_to
    i, j = np.divmod(np.asarray(rows), buf.shape[1])
    fill = lambda a: np.concatenate([a, np.repeat(a[-1:], n - len(a), axis=0)])  # noqa: E731
    return _set_nodes(buf, jnp.asarray(fill(i)), jnp.asarray(fill(j)), jnp.asarray(fill(np.asarray(v)), buf.dtype))


# ----------------------------------------------------------------------------------------------
# queries (inside the kernel)


@partial(jax.tree_util.register_dataclass, data_fields=["i", "j", "w"], meta_fields=[])
@dataclasses.dataclass(frozen=True)
class Corners:
    """The corners of a point's cell that it sees: node indices i, j (4,) and weights w (4,), zero
    for corners outside W or hidden (unnormalised)."""

    i: jax.Array
    j: jax.Array
    w: jax.Array


def node_xy(i, j, t: MapTensors):
    """The positions of the field nodes (i, j) (any shape). → (..., 2)"""
    x0, y0, h = t.field_frame[0], t.field_frame[1], t.field_frame[2]
    return jnp.stack([x0 + h * i, y0 + h * j], axis=-1)


def corners(x, t: MapTensors, tol, local=None) -> Corners:
    """The visible corners of x's cell with their bilinear weights. ``local``: the G.local_edges of a
    point whose cell's margin holds x's cell (default: x's own)."""
    x0, y0, h = t.field_frame[0], t.field_frame[1], t.field_frame[2]
    i, j = G.field_cell(x, t)
    ax = jnp.clip((x[0] - x0) / h - i, 0.0, 1.0)
    ay = jnp.clip((x[1] - y0) / h - j, 0.0, 1.0)
    ci = i + jnp.array([0, 1, 0, 1])
    cj = j + jnp.array([0, 0, 1, 1])
    w = jnp.stack([(1 - ax) * (1 - ay), ax * (1 - ay), (1 - ax) * ay, ax * ay])
    nodes = node_xy(ci, cj, t)
    edges, wedges, valid = G.local_edges(x, t) if local is None else local
    seen = jax.vmap(lambda c: G.segment_clear_among(x, c, edges, wedges, valid, tol))(nodes)
    seen = seen & t.field_node_inside[ci, cj]
    return Corners(i=ci, j=cj, w=jnp.where(seen, w + MIN_WEIGHT, 0.0))


def interpolate(c: Corners, cols, t: MapTensors, guard: bool = False):
    """Field values at columns ``cols`` (T,) for the point of ``c`` (of ``t.field_values``, or of the
    decoded ``t.guard_values`` with ``guard``); inf if it sees no corner. → (T,)"""
    if guard:
        vals = decode_guard(t.guard_values[c.i[:, None], c.j[:, None], cols[None, :]], t.guard_quantum)  # (4, T)
    else:
        vals = t.field_values[c.i[:, None], c.j[:, None], cols[None, :]]
    total = c.w.sum()
    num = jnp.where(c.w[:, None] > 0, c.w[:, None] * vals, 0.0).sum(0)
    return jnp.where(total > 0, num / jnp.where(total > 0, total, 1.0), jnp.inf)


def admissible(c: Corners, v_idx, t: MapTensors):
    """Admissible rounding directions at reflex vertices v_idx (T,) from the heaviest visible
    corner. → (T, 2) bool [ccw, cw]; both when no corner is visible."""
    k = G.first_true(c.w == c.w.max())  # the first heaviest, as jnp.argmax
    bits = t.field_admissible[c.i[k], c.j[k], v_idx]
    none = c.w[k] <= 0
    return jnp.stack([((bits & ADM_CCW) > 0) | none, ((bits & ADM_CW) > 0) | none], axis=-1)


def omega_columns(v_idx, d_idx, R: int):
    return R + 2 * v_idx + d_idx


def ray_columns(v_idx, d_idx, R: int):
    return 3 * R + 2 * v_idx + d_idx
