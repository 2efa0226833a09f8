"""Geometry primitives of the kernel, in JAX: closed-W segment tests, free lengths, region lookup,
geodesic distances to reflex vertices and to Ω-borders. Pure functions on one point; callers vmap.

All are exact up to the tolerance ``tol`` (a length): they implement definitions §2 with the data that
precompute/ put into MapTensors, without shapely. Shapes: R reflex vertices, E boundary edges,
N regions, C regions per grid cell, S segments per Ω-border.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from precompute.maptensors import FIELD_TILE_SIDE, MapTensors


def _tiny(x):
    """The smallest normal number of x's float type (1e-300 would underflow to 0 in float32)."""
    return jnp.finfo(jnp.result_type(x)).tiny


def cross(a, b):
    return a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]


def _angle_ccw(frm, to):
    """ccw angle in [0, 2π) from direction ``frm`` to ``to``."""
    ang = jnp.arctan2(cross(frm, to), (frm * to).sum(-1))
    return jnp.where(ang < 0, ang + 2 * jnp.pi, ang)


def _in_wedge(u, wedge, ang_tol):
    """Whether direction u (2,) lies in the closed ccw sweep wedge[..., 0] → wedge[..., 1] (…, 2, 2).

    Cross products only (no arctan2: this runs for every edge of every segment test): a convex
    wedge needs u left of its first side and right of its second; a reflex one needs u outside the
    convex complementary wedge."""
    w0, w1 = wedge[..., 0, :], wedge[..., 1, :]
    c0, c1 = cross(w0, u), cross(u, w1)
    reflex = cross(w0, w1) < 0
    return jnp.where(reflex, ~((c0 < -ang_tol) & (c1 < -ang_tol)), (c0 >= -ang_tol) & (c1 >= -ang_tol))


def segment_clear(p, q, t: MapTensors, tol):
    """Whether the segment p → q (both (2,), both in W) lies in the closed map W. → bool."""
    return segment_clear_among(p, q, t.edges, t.edge_wedge, jnp.ones(t.edges.shape[0], bool), tol)


def _edge_blocks(p, q, d, ld, u, a, b, wedge, tol):
    """Whether the edge a → b (with its start vertex's free-space wedge) blocks the segment p → q
    (d = q − p, ld = |d|, u = d / ld). Broadcasts: one segment against many edges, or many
    segments against one edge.

    The segment leaves W by crossing the edge properly (both pairs of end points strictly apart),
    by passing through the vertex a in a direction that leaves its wedge, or by leaving p, when p
    lies on the boundary, into the obstacle: out of a's wedge when p is a, or, when p is inside the
    edge, to a q more than tol to the right of the edge's line (W is on the left). Without the last
    test a chord from a wall point through an obstacle, which crosses no edge properly, would count
    as clear. The end q needs no such test: a segment that reaches q from inside an obstacle entered
    it earlier, at p or by one of the other tests."""
    e = b - a
    le = jnp.sqrt((e * e).sum(-1))
    s1, s2 = cross(d, a - p) / ld, cross(d, b - p) / ld  # signed distances of the edge ends from line pq
    s3, s4 = cross(e, p - a) / le, cross(e, q - a) / le  # of p and q from the edge's line
    apart = lambda x, y: ((x > tol) & (y < -tol)) | ((x < -tol) & (y > tol))  # noqa: E731
    proper = apart(s1, s2) & apart(s3, s4)
    # the vertex a strictly inside the segment
    along = ((a - p) * d).sum(-1) / (ld * ld)
    on_seg = (jnp.abs(s1) <= tol) & (along * ld > tol) & ((1 - along) * ld > tol)
    ang_tol = tol / jnp.maximum(le, tol)
    out_u = ~_in_wedge(u, wedge, ang_tol)
    passes_out = on_seg & (out_u | ~_in_wedge(-u, wedge, ang_tol))
    # p on the boundary: at a, or in the edge's interior with q beyond tol on the edge's right. (Not
    # the direction of u: from a p within tol of the wall, a short segment that leans towards it
    # stays within tol of W; in float32 a field node 0.7 mm off a wall lost sight of the wall's end
    # 9 mm away that way, and read 0.59 for 0.009.)
    at_a = ((p - a) ** 2).sum(-1) <= tol * tol
    in_edge = (jnp.abs(s3) <= tol) & (((p - a) * e).sum(-1) > tol * le) & (((b - p) * e).sum(-1) > tol * le)
    leaves_p = (at_a & out_u) | (in_edge & (s4 < -tol))
    return proper | passes_out | leaves_p


def segment_clear_among(p, q, edges, edge_wedge, valid, tol):
    """segment_clear against the edges (E, 2, 2) with wedges (E, 2, 2) where ``valid`` (E,); the
    tests are :func:`_edge_blocks`'."""
    d = q - p
    ld = jnp.sqrt((d * d).sum()) + _tiny(d)
    blocks = _edge_blocks(p, q, d, ld, d / ld, edges[:, 0], edges[:, 1], edge_wedge, tol)
    return ~((valid & blocks).any())


def free_length(p, u, max_len, t: MapTensors, tol):
    """How far one can move from p along unit direction u inside W, up to ``max_len``. → scalar."""
    return free_length_among(p, u, max_len, t.edges, jnp.ones(t.edges.shape[0], bool), tol)


def free_length_among(p, u, max_len, edges, valid, tol):
    """free_length against the edges (E, 2, 2) where ``valid`` (E,).

    The first edge crossed from inside counts; an edge through p blocks only if u points to its
    outside (W is on the left of every edge)."""
    a, b = edges[:, 0], edges[:, 1]
    e = b - a
    denom = cross(u, e)
    ap = a - p
    safe = jnp.where(jnp.abs(denom) > _tiny(denom), denom, 1.0)
    s = cross(ap, u) / safe  # position along the edge
    h = cross(ap, e) / safe  # distance along u
    le = jnp.sqrt((e * e).sum(-1))
    hits = valid & (jnp.abs(denom) > 1e-12 * le) & (s >= -tol / le) & (s <= 1 + tol / le)
    outward = cross(e, u) < 0  # u points to the right of the edge: out of W
    blocks = hits & ((h > tol) | ((h >= -tol) & outward))
    return jnp.minimum(max_len, jnp.min(jnp.where(blocks, jnp.maximum(h, 0.0), jnp.inf)))


def local_edges(p, t: MapTensors):
    """The edges within the field grid's margin of p's cell: edges (O, 2, 2), wedges (O, 2, 2),
    valid (O,). A segment inside the cell, or a move of length ≤ margin from p, meets no others."""
    i, j = field_cell(p, t)
    ids = t.field_cell_edges[i, j]
    k = jnp.maximum(ids, 0)
    return t.edges[k], t.edge_wedge[k], ids >= 0


def field_cell(p, t: MapTensors):
    """Indices (i, j) of the field cell holding p (clipped to the grid)."""
    x0, y0, h = t.field_frame[0], t.field_frame[1], t.field_frame[2]
    gx, gy = t.field_node_inside.shape
    i = jnp.clip(jnp.floor((p[0] - x0) / h).astype(jnp.int32), 0, gx - 2)
    j = jnp.clip(jnp.floor((p[1] - y0) / h).astype(jnp.int32), 0, gy - 2)
    return i, j


def inside_halfplanes(p, hp, tol):
    """Whether p satisfies every row (nx, ny, c) of half-planes hp (…, M, 3) within tol. → (…) bool"""
    return (hp[..., 0] * p[0] + hp[..., 1] * p[1] <= hp[..., 2] + tol).all(-1)


def region_cell(p, t: MapTensors):
    """Indices (ix, iy) of the region-grid cell holding p (clipped to the grid)."""
    x0, y0, cw, ch = t.region_grid_frame
    gx, gy = t.region_grid.shape[0], t.region_grid.shape[1]
    ix = jnp.clip(jnp.floor((p[0] - x0) / cw).astype(jnp.int32), 0, gx - 1)
    iy = jnp.clip(jnp.floor((p[1] - y0) / ch).astype(jnp.int32), 0, gy - 1)
    return ix, iy


def regions_of(p, t: MapTensors, tol):
    """Regions containing p (closed): (C,) int32 region ids and (C,) bool validity."""
    ids = t.region_grid[region_cell(p, t)]  # (C,)
    inside = inside_halfplanes(p, t.region_halfplanes[jnp.maximum(ids, 0)], tol)  # (C,)
    return ids, inside & (ids >= 0)


def mvg_words_of(ids, ok, t: MapTensors):
    """The MVG rows of the valid regions ``ids`` (…, C) ORed, as packed words (…, W) (MapTensors
    ``mvg_words``): the regions MVG-adjacent to some region of the point. 32 regions per word, so a
    grid cell listing many regions costs C·N/32 here, not C·N."""
    rows = jnp.where(ok[..., None], t.mvg_words[jnp.maximum(ids, 0)], 0)  # (…, C, W)
    return jax.lax.reduce(rows, jnp.zeros((), rows.dtype), jax.lax.bitwise_or, (rows.ndim - 2,))


def membership_words(ids, ok, W: int):
    """The valid regions ``ids`` (…, C) as packed words (…, W), bit b of word w ↔ region 32·w + b,
    built by comparisons, not gathers: ANDed with :func:`mvg_words_of` words it tests MVG adjacency."""
    ids = ids.astype(jnp.int32)
    word = jnp.where(ok, ids >> 5, -1)  # (…, C)
    bit = jnp.left_shift(jnp.ones((), jnp.int32), ids & 31)
    hits = word[..., None] == jnp.arange(W, dtype=jnp.int32)  # (…, C, W)
    return jax.lax.reduce(jnp.where(hits, bit[..., None], jnp.zeros((), jnp.int32)), jnp.zeros((), jnp.int32),
                          jax.lax.bitwise_or, (hits.ndim - 2,))


def word_bits(words, regions):
    """Whether each region of ``regions`` (K…) is set in packed words (…, W). → (…, K…) bool"""
    return ((words[..., regions >> 5] >> (regions & 31)) & 1) == 1


def seen_rows(words, N: int):
    """The packed words (…, W) unpacked to (…, N) bool."""
    return word_bits(words, jnp.arange(N))


def regions_seen(ids_a, ok_a, ids_b, t: MapTensors):
    """For each region of list b, whether some (valid) region of list a is MVG-adjacent to it. → (Cb,)
    bool; surveillance holds iff it is true for some valid region of b."""
    return (t.mvg[jnp.maximum(ids_a, 0)[:, None], jnp.maximum(ids_b, 0)[None, :]] & ok_a[:, None]).any(axis=0)


def segments_clear_from(p, Q, t: MapTensors, tol):
    """segment_clear(p, q) for every row q of Q (R, 2). → (R,) bool

    The tests of :func:`_edge_blocks`, with a ``lax.scan`` over the edges that carries
    a blocked mask: batched, this keeps (B, R) arrays instead of materialising (B, R, E) ones, which
    was measured 4× faster (CALIBRATION.md)."""
    d = Q - p  # (R, 2)
    ld = jnp.sqrt((d * d).sum(-1)) + _tiny(d)
    u = d / ld[:, None]

    def body(blocked, edge):
        (a, b), wedge = edge
        return blocked | _edge_blocks(p, Q, d, ld, u, a, b, wedge, tol), None

    blocked, _ = jax.lax.scan(body, jnp.zeros(Q.shape[0], bool), ((t.edges[:, 0], t.edges[:, 1]), t.edge_wedge))
    return ~blocked


def reflex_direct(p, t: MapTensors, tol, vis=None):
    """|p − u| for reflex vertices u visible from p, inf otherwise; ``vis`` (R,) is
    segments_clear_from(p, reflex vertices) where the caller has it (pe_jax.visibility). Where ``t``
    has the field's reflex tiles (MapTensors.has_reflex_tiles), only the vertices of p's tile are
    tested, against its walls only (:func:`reflex_direct_in_tile`: the same answers). → (R,)"""
    if vis is None and t.has_reflex_tiles:
        return reflex_direct_in_tile(p, t, tol)
    vis = segments_clear_from(p, t.reflex_xy, t, tol) if vis is None else vis
    dist = jnp.sqrt(((t.reflex_xy - p) ** 2).sum(-1))
    return jnp.where(vis | (dist <= tol), dist, jnp.inf)


def reflex_direct_in_tile(p, t: MapTensors, tol):
    """:func:`reflex_direct` from p's tile of the field (MapTensors.field_tile_reflex, field_tile_walls;
    pe_jax.visibility.reflex_tiles): the tile's L vertices against its O walls, an (L, O) plane of
    :func:`_edge_blocks` on segments_clear_from's numbers, instead of all R vertices against all E
    walls. A vertex not listed is hidden from the whole tile and a wall not listed blocks none of
    the listed, so the answers are segments_clear_from's (tests/test_visibility.py). → (R,)"""
    i, j = field_cell(p, t)
    tile = (i // FIELD_TILE_SIDE, j // FIELD_TILE_SIDE)
    verts, walls = t.field_tile_reflex[tile], t.field_tile_walls[tile]  # (L,), (O,)
    Q = t.reflex_xy[jnp.maximum(verts, 0)]
    k = jnp.maximum(walls, 0)
    d = Q - p
    dist = jnp.sqrt((d * d).sum(-1))
    ld = dist + _tiny(d)
    u = d / ld[:, None]
    blocks = _edge_blocks(p, Q[:, None], d[:, None], ld[:, None], u[:, None], t.edges[k, 0][None], t.edges[k, 1][None],
                          t.edge_wedge[k][None], tol)  # (L, O)
    seen = ~(blocks & (walls >= 0)[None]).any(-1)
    listed = jnp.where(verts >= 0, verts, t.reflex_xy.shape[0])  # padding: dropped below
    return jnp.full(t.reflex_xy.shape[0], jnp.inf, dist.dtype).at[listed].set(
        jnp.where(seen | (dist <= tol), dist, jnp.inf), mode="drop")


def geodesic_to_reflex(p, direct, t: MapTensors, tol):
    """Geodesic d(p, v) for every reflex v and the point q before v on that path (q = p when v is
    visible). ``direct`` = reflex_direct(p). → distances (R,), q (R, 2)."""
    dist, best_u = min_plus(direct, t.reflex_dist, with_argmin=True)  # over the first bend u, (R_v,)
    R = t.reflex_xy.shape[0]
    prev = t.reflex_pred[best_u, jnp.arange(R)]
    q = jnp.where((direct <= dist + tol)[:, None], p[None, :], t.reflex_xy[prev])
    return jnp.minimum(dist, direct), q


def angle_tol(x):
    """The angle tolerance of sector tests for x's float type: 1e-9 rad (precompute's) in float64,
    100 ulps of 1 in float32, where 1e-9 rad is below the rounding of a direction."""
    return max(1e-9, 100 * float(jnp.finfo(jnp.result_type(x)).eps))


def rounding_directions(v_idx, q, t: MapTensors, tol, ang_tol=None):
    """Admissible rounding directions (definitions §5) at reflex vertices v_idx (T,) for an evader whose
    geodesic arrives from q (T, 2): φ = v → q in sector A → ccw only, B → cw only, M → both.
    → (T, 2) bool [ccw, cw]."""
    ang_tol = angle_tol(q) if ang_tol is None else ang_tol
    v = t.reflex_xy[v_idx]
    phi = q - v
    th = _angle_ccw(t.reflex_e_a[v_idx], phi)
    sweep = t.reflex_sweep[v_idx]
    th = jnp.where(th > 2 * jnp.pi - ang_tol, 0.0, th)
    in_a = th <= sweep - jnp.pi + ang_tol
    in_b = (th > jnp.pi + ang_tol) & (th <= sweep + ang_tol)
    at_v = (phi * phi).sum(-1) <= tol * tol  # the evader stands on v: φ is undefined, both count
    ccw = ~in_b | at_v
    cw = ~in_a | at_v
    return jnp.stack([ccw, cw], axis=-1)


def rounding_directions_by_cross(v_idx, q, t: MapTensors, tol, ang_tol=None):
    """:func:`rounding_directions` with cross products instead of angles (no arctan2: the field mode
    classifies thousands of directions per step). Sector A is the convex wedge e_a → −e_b, B the
    convex wedge −e_a → e_b open at −e_a; the tolerances agree to O(ang_tol³). → (T, 2) bool"""
    ang_tol = angle_tol(q) if ang_tol is None else ang_tol
    phi = q - t.reflex_xy[v_idx]
    norm = jnp.sqrt((phi * phi).sum(-1))
    u = phi / jnp.maximum(norm, _tiny(phi))[..., None]
    ea, eb = t.reflex_e_a[v_idx], t.reflex_e_b[v_idx]
    in_a = (cross(ea, u) >= -ang_tol) & (cross(u, -eb) >= -ang_tol)
    in_b = (cross(-ea, u) > ang_tol) & (cross(u, eb) >= -ang_tol)
    at_v = norm <= tol
    return jnp.stack([~in_b | at_v, ~in_a | at_v], axis=-1)


def segment_candidates(p, segs):
    """The points of segments (…, 2, 2) nearest p can be: the ends and the foot of the perpendicular
    from p. → (…, 3, 2) [a, b, foot]"""
    a, b = segs[..., 0, :], segs[..., 1, :]
    ab = b - a
    L2 = jnp.maximum((ab * ab).sum(-1), _tiny(ab))
    s = jnp.clip(((p - a) * ab).sum(-1) / L2, 0.0, 1.0)
    foot = a + s[..., None] * ab
    return jnp.stack([a, b, foot], axis=-2)


def distance_to_segments(p, direct, segs, ok, from_reflex, t: MapTensors, tol, vis=None):
    """Geodesic distance from p to each of T sets of segments: segs (T, S, 2, 2) with validity ok
    (T, S) and from_reflex (R, T) the exact d(u, set) of every reflex vertex u. The nearest point of a
    segment is an end or the foot of the perpendicular from the last bend (p or a reflex vertex).
    ``direct`` = reflex_direct(p); ``vis`` (T, S, 3), where the caller has it, whether p sees each
    :func:`segment_candidates` point. Sets with no valid segment give inf. → (T,)"""
    via = min_plus(direct, from_reflex)  # (T,)
    cands = segment_candidates(p, segs)  # (T, S, 3, 2)
    if vis is None:
        vis = segments_clear_from(p, cands.reshape(-1, 2), t, tol).reshape(cands.shape[:-1])
    dist = jnp.sqrt(((cands - p) ** 2).sum(-1))
    direct_seg = jnp.where(vis & ok[..., None], dist, jnp.inf).min(axis=(-1, -2))
    return jnp.minimum(via, direct_seg)


def distance_to_omega(p, direct, v_idx, d_idx, t: MapTensors, tol, vis=None):
    """Geodesic d(p, Ω(v, δ)) for the states (v_idx, d_idx) (T,); empty borders give inf. → (T,)"""
    return distance_to_segments(p, direct, t.omega_segments[v_idx, d_idx], t.omega_segment_valid[v_idx, d_idx],
                                t.omega_from_reflex[:, v_idx, d_idx], t, tol, vis)


def distance_to_prevention_ray(p, direct, v_idx, d_idx, t: MapTensors, tol, vis=None):
    """Geodesic d(p, ρ(v, δ)) to the whole prevention rays of the states (T,). → (T,)"""
    segs = t.prevention_ray[v_idx, d_idx][:, None]  # (T, 1, 2, 2)
    ok = jnp.ones(segs.shape[:2], dtype=bool)
    return distance_to_segments(p, direct, segs, ok, t.ray_from_reflex[:, v_idx, d_idx], t, tol, vis)


def closest_points_of_regions(p, t: MapTensors, tol):
    """The Euclidean closest point x0 of each closed region to p (p itself inside it, within tol)
    and whether p is inside. → (N, 2), (N,) bool"""
    inside = inside_halfplanes(p, t.region_halfplanes, tol)
    a, b = t.region_edges[..., 0, :], t.region_edges[..., 1, :]  # (N, M, 2)
    ab = b - a
    s = jnp.clip(((p - a) * ab).sum(-1) / jnp.maximum((ab * ab).sum(-1), _tiny(ab)), 0.0, 1.0)
    foot = a + s[..., None] * ab
    d2 = jnp.where(t.region_valid, ((foot - p) ** 2).sum(-1), jnp.inf)
    k = first_argmin(d2)
    x0 = jnp.take_along_axis(foot, k[:, None, None], axis=1)[:, 0]
    return jnp.where(inside[:, None], p[None, :], x0), inside


def distances_to_regions(p, direct, seen, t: MapTensors, tol, clear=None, x0=None):
    """Geodesic d(p, R) to every closed region R (docs/step.md "The eq. 3.1 guard"): 0 inside R, else
    min(|p x0| if p sees x0, min over visible reflex w of |p w| + d(w, R)); ``seen`` (N,) marks the
    regions some region of p is MVG-adjacent to (p sees all of them), ``direct`` = reflex_direct(p)
    (visible vertices within tol of p excluded where the caller needs a first bend), ``clear`` (N,)
    where the caller has it: segments_clear_from(p, x0), and ``x0`` (N, 2) the closest points, where
    the caller has them (closest_points_of_regions'; ``inside`` is tested here).
    → distances (N,), x0 (N, 2), straight (N,) bool (the straight leg to x0 is the geodesic)"""
    straight_len, x0, inside = straight_legs(p, seen, t, tol, clear, x0)
    via = min_plus(direct, t.reflex_region_dist) if t.reflex_xy.shape[0] else jnp.full(
        straight_len.shape, jnp.inf, straight_len.dtype)
    dist = jnp.where(inside, 0.0, jnp.minimum(straight_len, via))
    return dist, x0, inside | (straight_len <= via + tol)


def straight_legs(p, seen, t: MapTensors, tol, clear=None, x0=None):
    """The straight part of :func:`distances_to_regions` (same arguments): |p x0| to each region's
    closest point x0 where p sees it (or R is in ``seen``, or p is inside R: then x0 = p and the
    length is 0), inf elsewhere. → lengths (N,), x0 (N, 2), inside (N,) bool"""
    if x0 is None:
        x0, inside = closest_points_of_regions(p, t, tol)
    else:
        inside = inside_halfplanes(p, t.region_halfplanes, tol)
    sees = seen | inside | (segments_clear_from(p, x0, t, tol) if clear is None else clear)
    return jnp.where(sees, jnp.sqrt(((x0 - p) ** 2).sum(-1)), jnp.inf), x0, inside


# Rows per block of min_plus' loop (measured on office128's fields: 8, 16 and 32 gave the same time).
MIN_PLUS_BLOCK = 16


def first_true(mask):
    """The lowest index along the last axis where ``mask`` (…, K) holds, 0 if nowhere (jnp.argmax's
    choice), by a min over indices: XLA's CPU backend runs argmax and argmin as variadic (value,
    index) reductions, measured slower on the kernel's short axes (README, "Scale"); the kernel
    takes every argmax and argmin this way. → (…) int32"""
    K = mask.shape[-1]
    first = jnp.min(jnp.where(mask, jnp.arange(K, dtype=jnp.int32), K), axis=-1)
    return jnp.where(first == K, 0, first)


def first_argmin(x):
    """jnp.argmin(x, axis=-1) for x (…, K) without NaN (the lowest index of the least value), by
    :func:`first_true`. → (…) int32"""
    return first_true(x == x.min(axis=-1, keepdims=True))


def min_plus(v, M, with_argmin: bool = False):
    """min over k of v[k] + M[k, :] for v (K,), M (K, N). → (N,), and with ``with_argmin`` also the
    least k attaining it (jnp.argmin's choice) (N,) int32.

    A loop over row blocks with a running minimum: at once, XLA's CPU backend
    materialised the (K, N) plane for every vmapped point before reducing it (it rewrites long
    reductions into reduce-windows, which take no fused producer): 12 GB for the guard field's
    chunks of 1024 nodes on office128, its peak RSS, and 5× the time."""
    K, N = M.shape
    nb = -(-K // MIN_PLUS_BLOCK)
    pad = nb * MIN_PLUS_BLOCK - K
    v = jnp.pad(v, (0, pad), constant_values=jnp.inf).reshape(nb, MIN_PLUS_BLOCK)
    M = jnp.pad(M, ((0, pad), (0, 0))).reshape(nb, MIN_PLUS_BLOCK, N)

    def block(carry, blk):
        low, arg = carry
        vb, Mb, first = blk
        plane = vb[:, None] + Mb
        b_low = jnp.min(plane, axis=0)
        better = b_low < low  # strictly: an earlier block keeps a tie, as argmin does
        b_arg = first + jnp.argmin(plane, axis=0).astype(jnp.int32) if with_argmin else arg
        return (jnp.where(better, b_low, low), jnp.where(better, b_arg, arg)), None

    start = (jnp.full((N,), jnp.inf, M.dtype), jnp.zeros((N,), jnp.int32))
    firsts = jnp.arange(nb, dtype=jnp.int32) * MIN_PLUS_BLOCK
    low, arg = jax.lax.scan(block, start, (v, M, firsts))[0]
    return (low, arg) if with_argmin else low


def min_plus_rows(v, M, rows, count):
    """:func:`min_plus` over the rows ``rows[:count]`` of M only: min over them of v[k] + M[k, :], for
    v (K,), M (K, N), rows (L,) int with L a multiple of MIN_PLUS_BLOCK (pad it with any row: a term
    taken twice changes no minimum), count () int, which may be traced (a loop of ⌈count / block⌉
    steps). Equal to min_plus(v, M) wherever the rows listed hold every finite v[k]. → (N,)"""
    b = MIN_PLUS_BLOCK

    def block(g, low):
        r = jax.lax.dynamic_slice(rows, (g * b,), (b,))
        return jnp.minimum(low, (v[r][:, None] + M[r]).min(axis=0))

    return jax.lax.fori_loop(0, (count + b - 1) // b, block, jnp.full(M.shape[1:], jnp.inf, M.dtype))


def prevention_distances(d_regions, t: MapTensors, blocks=None, count=None):
    """d(p, Prev(R)) = min over the regions R' MVG-adjacent to R of d(p, R'), from d_regions (N,). → (N,)

    A loop over the MVG's non-empty blocks only (MapTensors.mvg_block_*, the regions in Morton order),
    each taking the least d(p, R') of its b rows into its b columns: the dense min-plus' values in a
    quarter of its work on office256 (26 % of the blocks hold an edge). With ``blocks`` (L,) int and
    ``count`` () int (may be traced): over the blocks ``blocks[:count]`` only, which gives the same
    values wherever the blocks left out have no finite d_regions in their rows."""
    b = t.mvg_block_edges.shape[1]
    N = d_regions.shape[0]
    nb = -(-N // b)
    order = t.mvg_block_order
    d = jnp.full((nb * b,), jnp.inf, d_regions.dtype).at[:N].set(d_regions[order])

    def block(low, r, c, edges):
        best = jnp.where(edges, jax.lax.dynamic_slice(d, (r * b,), (b,))[:, None], jnp.inf).min(0)
        return jax.lax.dynamic_update_slice(low, jnp.minimum(jax.lax.dynamic_slice(low, (c * b,), (b,)), best), (c * b,))

    start = jnp.full((nb * b,), jnp.inf, d_regions.dtype)
    if blocks is None:
        low = jax.lax.scan(lambda low, blk: (block(low, *blk), None), start,
                           (t.mvg_block_rows, t.mvg_block_cols, t.mvg_block_edges))[0]
    else:
        low = jax.lax.fori_loop(0, count, lambda i, low: block(
            low, t.mvg_block_rows[blocks[i]], t.mvg_block_cols[blocks[i]], t.mvg_block_edges[blocks[i]]), start)
    return jnp.zeros((N,), d_regions.dtype).at[order].set(low[:N])
