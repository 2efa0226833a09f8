"""Which of its query points each field node sees, with the walls culled by tiles of nodes.

The fields (:mod:`pe_jax.fields`) need, at every node x, the closed-W segment test x → q
(:func:`pe_jax.geometry.segments_clear_from`) for thousands of query points q: the reflex vertices,
the ends and feet of the Ω-border and prevention-ray segments, the regions' closest points. Against
all E walls that is most of the fields' cost, and it grows as R² per node (office256: 8.7 ms a
node). Yet from a small square of nodes most queries are hidden behind one wall, and the rest can
meet only a few walls. So the nodes are grouped into square tiles of k × k nodes, coarse to fine
(:data:`TILE_LEVELS`), and every query point belongs to a *target set* T (a point, a segment, a
region: the query lies in conv(T)). For a tile Q and a target set T, one wall edge e = a → b is

- a **certificate** that no node of Q sees any query of T, when every segment from Q to T crosses e
  properly: the line of e separates Q from T, and a lies to the left of every line x → y (x ∈ Q,
  y ∈ T) and b to its right (or the mirror), each by more than :data:`CERT_MARGIN` tolerances.
  Each of these distances is a concave function of x for fixed y and of y for fixed x (a linear
  function minus a multiple of |y − x|), so it is least at a corner of Q and a vertex of T: checking
  those pairs proves it for the whole tile. Then the kernel's test finds the proper crossing too.
- or a **candidate**, unless an axis separates e from the hull conv(Q ∪ T) by more than
  :data:`CULL_MARGIN` tolerances: the bounding box, the line of e, or a line through a corner of Q and
  a vertex of T that supports the hull. An edge so far from every segment of the hull cannot block
  one: each of :func:`pe_jax.geometry._edge_blocks`' tests needs the edge within the tolerance of the
  segment.

A finer tile tests only its parent's candidates, and a node only its finest tile's, with the same
``_edge_blocks`` on the same numbers as ``segments_clear_from``: the answers are the same
(``tests/test_fields.py`` checks it node for node). The coarsest level is tested against every wall
at once; the finer ones and the nodes as flat lists of (tile or node, query, wall) triples.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from pe_jax import geometry as G
from precompute.maptensors import FIELD_TILE_SIDE, no_tiles

#: Tile sides in nodes, coarse to fine; each divides the one before. On office256's fields (ms a
#: node, distance / guard, chunks of 4096 nodes, before the guard's blocked Prev): (16, 4) 0.44 /
#: 2.84, (32, 8) 0.55 / 2.84, (32, 8, 2) 0.37 / 2.90, (64, 16, 4) 0.37 / 2.25.
TILE_LEVELS = (64, 16, 4)
#: A certificate needs its separations to exceed this many tolerances (the kernel's own test needs
#: one; the rest absorbs the rounding of the two computations).
CERT_MARGIN = 3.0
#: An edge is culled only when an axis separates it from the hull by more than this many tolerances.
CULL_MARGIN = 10.0
#: The coarsest level's (tile, set) pairs go through in blocks of this many (against every wall), the
#: flat lists in chunks of FLAT_CHUNK. Every shape a jitted test sees is one of few (:func:`_bucket`),
#: since each new one compiles: a last, partial block is padded to the block over 1, 4 or 16, and the
#: frames to FRAME_BUCKET·FRAME_GROWTH^k. With a power of two for each, office256's first run compiled
#: these tests 70 times, now 37: about 7 s less compiling, given back in padding (its wall time did not
#: move beyond the noise; benchmarks/precompute_shortcuts.py compiles, the README's "Scale").
DENSE_BLOCK = 2048
FLAT_CHUNK = 1 << 20
FRAME_BUCKET = 4096
FRAME_GROWTH = 8


def _bucket(n: int, smallest: int, factor: int) -> int:
    """The least smallest·factor^k (k ≥ 0) that holds n: a padded length from few."""
    size = smallest
    while size < n:
        size *= factor
    return size


def _blocks(n: int, block: int):
    """(start, length, padded length) of the blocks that cover n items (one empty block if n is 0,
    so that callers get outputs of length 0 without a case of their own); a partial block is padded
    to block/16, block/4 or block."""
    for start in range(0, max(n, 1), block):
        m = min(block, n - start)
        yield start, m, min(_bucket(m, max(block // 16, 1), 4), block)


def _frames(lo, hi, verts, tol):
    """What the edge tests need of one tile (lo, hi corners (2,)) and one target set (V, 2): the hull's
    points (4 + V, 2: the tile's corners first) and bounding box, and for every (corner i, vertex j)
    the unit direction of the line i → j (4, V, 2), whether it is degenerate (corner on the vertex), and which side
    of it the whole hull lies on (+1 left, −1 right, 0 neither: not a supporting line)."""
    corners = jnp.stack([lo, jnp.stack([hi[0], lo[1]]), jnp.stack([lo[0], hi[1]]), hi])  # (4, 2)
    pts = jnp.concatenate([corners, verts])  # (4 + V, 2)
    d = verts[None, :, :] - corners[:, None, :]  # (4, V, 2)
    ld = jnp.sqrt((d * d).sum(-1))
    degenerate = ld <= tol
    n = d / jnp.where(degenerate, 1.0, ld)[..., None]
    side = G.cross(n[:, :, None, :], pts[None, None, :, :] - corners[:, None, None, :])  # (4, V, 4 + V)
    slack = CULL_MARGIN * tol / 2
    support = jnp.where((side >= -slack).all(-1), 1, jnp.where((side <= slack).all(-1), -1, 0))
    support = jnp.where(degenerate, 0, support).astype(jnp.int8)
    return dict(pts=pts, lo=pts.min(0), hi=pts.max(0), n=n, degenerate=degenerate, support=support)


def _edge_tests(f, a, b, tol):
    """(certificate, candidate) of the wall a → b for one frame of :func:`_frames` (module docstring)."""
    cm, m = CERT_MARGIN * tol, CULL_MARGIN * tol
    e = b - a
    le = jnp.sqrt((e * e).sum(-1))
    side_e = G.cross(e, f["pts"] - a) / le  # (4 + V,): of the hull's points from the edge's line
    nq = 4
    sep = ((side_e[:nq] < -cm).all() & (side_e[nq:] > cm).all()) | ((side_e[:nq] > cm).all() & (side_e[nq:] < -cm).all())
    corners = f["pts"][:nq, None, :]  # the tile's, first in pts
    sa = G.cross(f["n"], a - corners)  # (4, V): of a from each line corner → vertex
    sb = G.cross(f["n"], b - corners)
    ok = ~f["degenerate"]
    straddle = (ok & (sa > cm) & (sb < -cm)).all() | (ok & (sa < -cm) & (sb > cm)).all()
    box = (jnp.maximum(a, b) >= f["lo"] - m).all() & (jnp.minimum(a, b) <= f["hi"] + m).all()
    line_apart = (side_e > m).all() | (side_e < -m).all()
    beyond = ((f["support"] == 1) & (sa < -m) & (sb < -m)) | ((f["support"] == -1) & (sa > m) & (sb > m))
    return sep & straddle, box & ~line_apart & ~beyond.any()


@jax.jit
def _frames_of(lo, hi, verts, tol):
    """:func:`_frames` for each (tile, set) pair: lo, hi (P, 2), verts (P, V, 2)."""
    return jax.vmap(lambda l, h, v: _frames(l, h, v, tol))(lo, hi, verts)


@jax.jit
def _dense_tests(frames, edges, tol):
    """Every frame (P) against every edge (E, 2, 2) → certified (P,), candidates (P, E)."""
    def one(f):
        cert, cand = jax.vmap(lambda e: _edge_tests(f, e[0], e[1], tol))(edges)
        return cert.any(), cand
    return jax.vmap(one)(frames)


@jax.jit
def _flat_tests(frame_ids, edge_ids, frames, edges, tol):
    """Frame ``frame_ids[k]`` against edge ``edge_ids[k]`` for each triple k → certificate, candidate (F,)."""
    def one(i, k):
        f = jax.tree_util.tree_map(lambda a: a[i], frames)
        return _edge_tests(f, edges[k, 0], edges[k, 1], tol)
    return jax.vmap(one)(frame_ids, edge_ids)


@jax.jit
def _flat_blocks(node_ids, query_ids, edge_ids, points, queries, edges, wedges, tol):
    """Whether wall ``edge_ids[k]`` blocks node ``node_ids[k]``'s query ``query_ids[k]`` (points
    (K, 2), queries (K, Q, 2)) for each triple k, with segments_clear_from's numbers. → (F,) bool"""
    p = points[node_ids]
    q = queries[node_ids, query_ids]
    d = q - p
    ld = jnp.sqrt((d * d).sum(-1)) + G._tiny(d)
    u = d / ld[:, None]
    e = edges[edge_ids]
    return G._edge_blocks(p, q, d, ld, u, e[:, 0], e[:, 1], wedges[edge_ids], tol)


def _pad(a, n):
    return np.concatenate([a, np.repeat(a[-1:] if len(a) else np.zeros((1,) + a.shape[1:], a.dtype), n - len(a), axis=0)])


def _frames_padded(lo, hi, verts, tol, dtype, n=None):
    """:func:`_frames_of`, the inputs padded to n rows (default: :func:`_bucket`'s FRAME_BUCKET·FRAME_GROWTH^k)."""
    n = _bucket(len(lo), FRAME_BUCKET, FRAME_GROWTH) if n is None else n
    return _frames_of(jnp.asarray(_pad(lo, n), dtype), jnp.asarray(_pad(hi, n), dtype), jnp.asarray(_pad(verts, n), dtype), tol)


#: The narrowest frame: points go at a segment's width, so that the distance field's sets (reflex
#: vertices and segments) compile one width, as before widths were used.
MIN_WIDTH = 2


def _compact_sets(set_verts):
    """Each set's distinct vertices first, padded by repeating its first (the same hull), and its
    width: the least power of two that holds them (at least MIN_WIDTH, at most V). A frame's tests
    cost about its width (office256, a (frame, wall) pair: 249 ns at 8 vertices, 141 at 4, 96 at 2;
    benchmarks/precompute_shortcuts.py frame-widths),
    and most sets are padded: regions of 3 or 4 vertices to the map's most, points to 2 or more.
    → (T, V, 2), (T,) int"""
    V = set_verts.shape[1]
    same = (set_verts[:, :, None, :] == set_verts[:, None, :, :]).all(-1)  # (T, V, V)
    new = ~np.tril(same, k=-1).any(-1)  # not equal to an earlier vertex
    packed = np.take_along_axis(set_verts, np.argsort(~new, axis=1, kind="stable")[..., None], axis=1)
    count = new.sum(1)
    packed = np.where((np.arange(V) < count[:, None])[..., None], packed, packed[:, :1])
    return packed, np.minimum(1 << np.ceil(np.log2(np.maximum(count, MIN_WIDTH))).astype(np.int64), V)


def _flat_by_width(tri_group, tri_edge, g_lo, g_hi, g_set, verts, width, edges, tol, dtype):
    """:func:`_flat_tests` of each triple (group ``tri_group[k]``, wall ``tri_edge[k]``), the frames of
    the groups (tile corners g_lo, g_hi (G, 2), set g_set (G,)) built at their sets' width
    (:func:`_compact_sets`: ``verts``, ``width``). → certificate, candidate (F,) bool"""
    cert, cand = np.empty(len(tri_group), bool), np.empty(len(tri_group), bool)
    g_width = width[g_set]
    pos = np.empty(len(g_set), np.int64)
    for w in np.unique(g_width):
        groups = np.flatnonzero(g_width == w)
        pos[groups] = np.arange(len(groups))
        tri = np.flatnonzero(g_width[tri_group] == w)
        frames = _frames_padded(g_lo[groups], g_hi[groups], verts[g_set[groups], :w], tol, dtype)
        cert[tri], cand[tri] = _run_flat(_flat_tests, (pos[tri_group[tri]], tri_edge[tri]), frames, edges, tol)
    return cert, cand


def _expand(counts):
    """For groups of counts[g] members: each member's group and its index within it. → (g, i)"""
    counts = np.asarray(counts, np.int64)
    owner = np.repeat(np.arange(len(counts)), counts)
    return owner, np.arange(len(owner)) - np.repeat(np.cumsum(counts) - counts, counts)


def _ragged(keys, n):
    """Members of each of n groups given each member's group ``keys``: (order, start, count) with
    the members of group g at order[start[g] : start[g] + count[g]]."""
    order = np.argsort(keys, kind="stable")
    count = np.bincount(keys, minlength=n)
    return order, np.cumsum(count) - count, count


def _run_flat(fn, idx, *rest):
    """``fn(*index arrays, *rest)`` over the flat index arrays ``idx`` (each (n,)) in chunks of
    FLAT_CHUNK. → tuple of its outputs as NumPy (n,)"""
    outs = []
    for s, m, size in _blocks(len(idx[0]), FLAT_CHUNK):
        res = fn(*(jnp.asarray(_pad(a[s : s + m].astype(np.int32), size)) for a in idx), *rest)
        outs.append([np.asarray(r)[:m] for r in (res if isinstance(res, tuple) else (res,))])
    return tuple(np.concatenate(parts) for parts in zip(*outs))


def _uncertified_groups(keys, levels, overlap, set_verts, set_valid, t, tol):
    """The tile hierarchy of the module docstring over the points or cells with grid indices ``keys``
    (K, 2) int, coarse to fine by ``levels``: a tile of side k holds the keys k·i … k·i + k − 1, and
    its box runs from node k·i to node k·i + k − 1 + ``overlap`` (0 for nodes; 1 for cells, whose box
    reaches the next node). → the finest level's tiles (T, 2) keys, each key's tile (K,), and the (tile,
    set) groups no wall certifies: g_tile (G,), g_set (G,), their candidate walls g_edge[g_start[g] :
    g_start[g] + g_count[g]] (g_count (G,))."""
    dtype = t.edges.dtype
    x0, y0, h = (float(v) for v in np.asarray(t.field_frame)[:3])
    gx, gy = t.field_node_inside.shape

    def squares(tile_keys, k):
        i0, j0 = tile_keys[:, 0] * k, tile_keys[:, 1] * k
        lo = np.stack([x0 + h * i0, y0 + h * j0], 1)
        hi = np.stack([x0 + h * np.minimum(i0 + k - 1 + overlap, gx - 1), y0 + h * np.minimum(j0 + k - 1 + overlap, gy - 1)], 1)
        return lo, hi

    # groups: (tile, set) pairs not certified, each with its candidate walls g_edge[g_start[g] : + g_count[g]]
    k0 = levels[0]
    tiles, key_tile = np.unique(keys // k0, axis=0, return_inverse=True)
    sets = np.flatnonzero(set_valid)
    g_tile, g_set = np.repeat(np.arange(len(tiles)), len(sets)), np.tile(sets, len(tiles))
    lo, hi = squares(tiles, k0)
    set_verts, width = _compact_sets(np.asarray(set_verts))
    cert, cand = np.empty(len(g_tile), bool), np.empty((len(g_tile), t.edges.shape[0]), bool)
    for w in np.unique(width[g_set]):
        of_width = np.flatnonzero(width[g_set] == w)
        for s, m, size in _blocks(len(of_width), DENSE_BLOCK):
            rows = of_width[s : s + m]
            frames = _frames_padded(lo[g_tile[rows]], hi[g_tile[rows]], set_verts[g_set[rows], :w], tol, dtype, size)
            c, k = _dense_tests(frames, t.edges, tol)
            cert[rows], cand[rows] = np.asarray(c)[:m], np.asarray(k)[:m]
    g_tile, g_set, cand = g_tile[~cert], g_set[~cert], cand[~cert]
    owner, g_edge = np.nonzero(cand)
    g_count = np.bincount(owner, minlength=len(g_tile))

    for k in levels[1:]:
        children, key_tile = np.unique(keys // k, axis=0, return_inverse=True)
        parent = np.unique(children * k // k0, axis=0, return_inverse=True)[1].ravel()
        c_order, c_start, c_count = _ragged(parent, len(tiles))
        # every child of a group's tile inherits the group's set and walls
        grp, i = _expand(c_count[g_tile])
        c_tile, c_set = c_order[c_start[g_tile[grp]] + i], g_set[grp]
        g_start = np.cumsum(g_count) - g_count
        cg, i = _expand(g_count[grp])  # triples: child group, parent wall
        tri_edge = g_edge[g_start[grp[cg]] + i]
        lo, hi = squares(children, k)
        c_cert, c_cand = _flat_by_width(cg, tri_edge, lo[c_tile], hi[c_tile], c_set, set_verts, width, t.edges, tol, dtype)
        keep = np.bincount(cg[c_cert], minlength=len(c_tile)) == 0
        sel = keep[cg] & c_cand
        g_tile, g_set = c_tile[keep], c_set[keep]
        g_edge, g_count = tri_edge[sel], np.bincount((np.cumsum(keep) - 1)[cg[sel]], minlength=len(g_tile))
        tiles, k0 = children, k
    return tiles, key_tile.ravel(), g_tile, g_set, g_edge, g_count


def visible(node_ij, points, queries, query_set, set_verts, set_valid, t, tol, levels=None, known=None):
    """Whether each node sees each of its query points: ``segments_clear_from(points[n], queries[n])``
    for every node n, computed with the tiles of the module docstring.

    node_ij (K, 2) int: the nodes' grid indices; points (K, 2) and queries (K, Q, 2) in the device
    dtype (jax arrays); query_set (Q,) int: each query's target set, whose vertices set_verts (T, V, 2)
    (NumPy; pad by repeating a vertex) hold every query of the set in their hull, for every node;
    set_valid (T,) bool: the sets wanted (the queries of the others are reported unseen, untested);
    ``t`` the device tensors; ``levels`` the tile sides (default :data:`TILE_LEVELS`); ``known`` (K, Q)
    bool (NumPy): pairs the caller needs no answer for, reported seen, untested. → (K, Q) bool (NumPy)"""
    levels = TILE_LEVELS if levels is None else levels
    K, Q = queries.shape[:2]
    T = len(set_verts)
    tiles, node_tile, g_tile, g_set, g_edge, g_count = _uncertified_groups(
        np.asarray(node_ij), levels, 0, set_verts, set_valid, t, tol)

    # the nodes of each group's tile × the queries of its set, node by node (so that a node's
    # queries are read in order): seen unless one of the group's walls blocks it
    by_tile = np.argsort(g_tile, kind="stable")
    g_start = np.cumsum(g_count) - g_count
    owner, i = _expand(g_count[by_tile])
    g_edge = g_edge[g_start[by_tile][owner] + i]
    g_tile, g_set, g_count = g_tile[by_tile], g_set[by_tile], g_count[by_tile]
    q_order, q_start, q_count = _ragged(np.asarray(query_set), T)
    item_group, i = _expand(q_count[g_set])  # a tile's items: its groups' queries
    item_query = q_order[q_start[g_set[item_group]] + i]
    items = np.bincount(g_tile[item_group], minlength=len(tiles))
    item_start = np.cumsum(items) - items
    n_order, n_start, n_count = _ragged(node_tile, len(tiles))
    pt, i = _expand(n_count * items)
    node = n_order[n_start[pt] + i // items[pt]]
    item = item_start[pt] + i % items[pt]
    pg, query = item_group[item], item_query[item]
    del pt, i, item  # pair-sized: freed before the triples are made (office256's guard: 9 M pairs a chunk)
    if known is not None:
        ask = ~known[node, query]
        node, pg, query = node[ask], pg[ask], query[ask]
    g_start = np.cumsum(g_count) - g_count
    tp, i = _expand(g_count[pg])  # triples: pair, wall
    tri_edge = g_edge[g_start[pg[tp]] + i]
    (blocked,) = _run_flat(_flat_blocks, (node[tp], query[tp], tri_edge), points, queries, t.edges,
                           t.edge_wedge, tol)
    vis = np.zeros((K, Q), bool) if known is None else known & set_valid[query_set][None, :]
    vis[node, query] = np.bincount(tp[blocked], minlength=len(node)) == 0
    return vis


def reflex_tiles(t, tol, side: int = FIELD_TILE_SIDE, levels=None):
    """For every square tile of ``side`` × ``side`` field cells: the reflex vertices that some point of
    the tile's box may see, and every wall that may block a segment from the box to one of them (the
    tile hierarchy of the module docstring, by cells: ``levels`` in cells, coarse to fine, ending at
    ``side``; default :data:`TILE_LEVELS` then ``side``). A vertex left out is hidden from the whole box
    by a certificate, and a wall left out cannot block such a segment, so
    ``segments_clear_from`` of a point of the box against those walls, at those vertices, is the
    plain test's answer (``tests/test_visibility.py``). ``t``: the device tensors.
    → vertices (TX, TY, L) int32 and walls (TX, TY, O) int32, −1 padded, ascending, TX = ⌈(GX − 1)/side⌉
    (both (0, 0, 1) for a map without reflex vertices)"""
    levels = tuple(TILE_LEVELS if levels is None else levels) + (side,)
    gx, gy = t.field_node_inside.shape
    R = t.reflex_xy.shape[0]
    inside = np.asarray(t.field_node_inside)
    near_wall = (np.asarray(t.field_cell_edges) >= 0).any(-1)
    # a cell holds points of W if a corner is in W or a wall comes near it
    open_cell = inside[:-1, :-1] | inside[1:, :-1] | inside[:-1, 1:] | inside[1:, 1:] | near_wall
    cells = np.argwhere(open_cell)
    TX, TY = -(-(gx - 1) // side), -(-(gy - 1) // side)
    if R == 0 or len(cells) == 0:  # nothing to sweep: no tiles (the kernel's plain test, of no vertices)
        return no_tiles(), no_tiles()
    xy = np.asarray(t.reflex_xy, np.float64)
    tiles, _, g_tile, g_set, g_edge, g_count = _uncertified_groups(
        cells, levels, 1, np.repeat(xy[:, None], 2, axis=1), np.ones(R, bool), t, tol)
    g_owner = np.repeat(np.arange(len(g_tile)), g_count)
    vert_pairs = np.unique(np.stack([g_tile, g_set], 1), axis=0)
    wall_pairs = np.unique(np.stack([g_tile[g_owner], g_edge], 1), axis=0)

    def table(pairs):
        count = np.bincount(pairs[:, 0], minlength=len(tiles))
        out = np.full((TX, TY, max(1, int(count.max(initial=0)))), -1, np.int32)
        _, i = _expand(count)
        out[tiles[pairs[:, 0], 0], tiles[pairs[:, 0], 1], i] = pairs[:, 1]
        return out

    return table(vert_pairs), table(wall_pairs)
