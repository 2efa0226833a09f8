"""Building MapTensors (:mod:`precompute.maptensors`) from the geometry and the Ω-borders at one
speed ratio: regions as half-planes, graphs as matrices, Ω as masks and segments, exact distances
between reflex vertices and to the borders, the grids of the region lookup and the distance field.
"""

from __future__ import annotations

import numpy as np
import shapely

from precompute.build import MapGeometry
from precompute.maptensors import GUARD_CODE_DTYPE, GUARD_CODE_MAX, MapTensors, no_tiles
from precompute.omega import OmegaResult, state_ray_index
from precompute.starts import distances_to_regions


def build_tensors(geom: MapGeometry, omega: OmegaResult, field_nodes: int = 65536) -> MapTensors:
    """Fill MapTensors from the geometry and the Ω-borders at one speed ratio; the distance field's
    grid gets about ``field_nodes`` nodes (its values are left for pe_jax.fields to fill)."""
    R, N = geom.num_reflex, geom.num_regions
    # regions as half-planes: ccw rings, so inside is to the left of every edge
    rings = [np.asarray(r.exterior.coords)[:-1] for r in geom.regions]
    M = max(len(r) for r in rings)
    hp = np.zeros((N, M, 3))
    hp[:, :, 2] = 1.0  # padding rows 0·x ≤ 1
    region_edges = np.zeros((N, M, 2, 2))
    valid = np.zeros((N, M), dtype=bool)
    for j, ring in enumerate(rings):
        a, b = ring, np.roll(ring, -1, axis=0)
        d = b - a
        n = np.stack([d[:, 1], -d[:, 0]], axis=1)  # outward normal of a ccw ring
        n /= np.linalg.norm(n, axis=1, keepdims=True)
        hp[j, : len(ring), :2] = n
        hp[j, : len(ring), 2] = (n * a).sum(axis=1)
        region_edges[j, : len(ring), 0], region_edges[j, : len(ring), 1] = a, b
        valid[j, : len(ring)] = True
    bbox = np.array([r.bounds for r in geom.regions]).reshape(N, 4)

    K = max(len(s) for s in omega.legs.samples) if R else 1
    samples = np.zeros((R, 2, K, 2))
    mask = np.zeros((R, 2, K), dtype=bool)
    ray = np.zeros((R, 2, 2, 2))
    segs_list = {}
    for v in range(R):
        for d in (0, 1):
            xy = omega.legs.samples[state_ray_index((v, d))]
            samples[v, d, : len(xy)] = xy
            samples[v, d, len(xy):] = xy[-1]
            mask[v, d, : len(xy)] = omega.masks[(v, d)]
            r = geom.prevention_ray(v, d)
            ray[v, d] = [r.start, r.end]
            segs_list[(v, d)] = omega.segments((v, d))
    # padded to a power of two so that most speed ratios give the same shapes (no recompilation in sweeps)
    S = 1 << (max([len(s) for s in segs_list.values()] + [1]) - 1).bit_length()
    segs = np.zeros((R, 2, S, 2, 2))
    seg_valid = np.zeros((R, 2, S), dtype=bool)
    for (v, d), lst in segs_list.items():
        for k, s in enumerate(lst):
            segs[v, d, k] = s
            seg_valid[v, d, k] = True
    # d(u, Ω(v, δ)) = min over the border's segments; padding segments are masked out
    from_reflex = np.full((R, R, 2), np.inf)
    if R and seg_valid.any():
        flat = segs[seg_valid]  # (Z, 2, 2)
        owner = np.argwhere(seg_valid)  # (Z, 3): v, δ, k
        dist = geom.geodesic.reflex_to_segments(flat[:, 0], flat[:, 1])  # (R, Z)
        for z, (v, d, _) in enumerate(owner):
            from_reflex[:, v, d] = np.minimum(from_reflex[:, v, d], dist[:, z])
    ray_from_reflex = np.full((R, R, 2), np.inf)
    if R:
        ray_from_reflex = geom.geodesic.reflex_to_segments(ray[:, :, 0].reshape(-1, 2), ray[:, :, 1].reshape(-1, 2)).reshape(R, R, 2)
    pred = geom.geodesic.next_hop.T.copy() if R else np.zeros((0, 0), dtype=np.int32)
    if R:
        np.fill_diagonal(pred, np.arange(R))
    grid, frame = region_grid(geom)
    grid_threats = region_grid_threat_slots(geom.threats, grid)
    field_frame, inside, cell_edges = field_grid(geom, field_nodes)
    t = MapTensors(
        edges=geom.edges.copy(),
        region_halfplanes=hp,
        region_valid=valid,
        region_edges=region_edges,
        region_bbox=bbox,
        mvg=geom.mvg_mat.copy(),
        mvg_words=mvg_words(geom.mvg_mat),
        **mvg_blocks(geom.mvg_mat, bbox),
        threats=geom.threats.copy(),
        reflex_xy=np.array([v.xy for v in geom.reflex]).reshape(R, 2),
        reflex_e_a=np.array([v.e_a for v in geom.reflex]).reshape(R, 2),
        reflex_e_b=np.array([v.e_b for v in geom.reflex]).reshape(R, 2),
        reflex_sweep=np.array([v.sweep for v in geom.reflex]).reshape(R),
        reflex_dist=geom.geodesic.D.copy(),
        prevention_ray=ray,
        omega_samples=samples,
        omega_mask=mask,
        omega_segments=segs,
        omega_segment_valid=seg_valid,
        omega_from_reflex=from_reflex,
        ray_from_reflex=ray_from_reflex,
        reflex_pred=pred.astype(np.int32),
        rvg_adjacent=rvg_matrix(geom),
        edge_wedge=edge_wedges(geom.edges),
        region_grid=grid,
        region_grid_frame=frame,
        region_grid_threats=grid_threats,
        region_reflex=region_reflex(geom),
        reflex_region_dist=(distances_to_regions(geom, np.array([v.xy for v in geom.reflex]).reshape(R, 2))
                            if R else np.zeros((0, N))),
        field_frame=field_frame,
        field_node_inside=inside,
        field_cell_edges=cell_edges,
        field_values=np.zeros((0, 0, 5 * R)),
        field_admissible=np.zeros((0, 0, R), dtype=np.uint8),
        field_tile_reflex=no_tiles(),
        field_tile_walls=no_tiles(),
        guard_values=np.zeros((0, 0, 2 * N), GUARD_CODE_DTYPE),
        guard_quantum=np.array(guard_quantum(geom)),
    )
    t.validate()
    return t


#: Bytes of the (cells, C, R, 2) temporary that :func:`region_grid_threat_slots` takes at a time (it
#: makes two): at once, office256's was 1.1 GB each (README, "Scale").
THREAT_BLOCK_BYTES = 16 * 2**20


def region_grid_threat_slots(threats: np.ndarray, grid: np.ndarray) -> np.ndarray:
    """Per region-grid cell, the threats (v, δ) that the regions of the cell hold together, as
    flattened indices 2v + δ in ascending order, −1 padded: (GX, GY, T) int16, T the most any cell
    holds (at least 1), the kernel's static number of threat slots. A point's regions are among its
    cell's, so its threats are a subset of its cell's list in the same order: the kernel gathers the
    list and masks it by the point's own regions instead of compacting 2R flags per step.
    ``threats`` (N, R, 2) bool, ``grid`` (GX, GY, C) region indices, −1 padded."""
    gx, gy, C = grid.shape
    R = threats.shape[1]
    if 2 * R > np.iinfo(np.int16).max:
        raise ValueError(f"{R} reflex vertices: the threat slots' int16 indices hold at most {np.iinfo(np.int16).max // 2}")
    cells = grid.reshape(-1, C)
    block = max(1, THREAT_BLOCK_BYTES // max(1, threats[0].size * C))
    lists = []
    for s in range(0, len(cells), block):
        g = cells[s : s + block]
        union = (threats[np.maximum(g, 0)] & (g >= 0)[..., None, None]).any(axis=1).reshape(len(g), -1)  # (cells, 2R)
        counts = union.sum(axis=1)
        width = int(counts.max(initial=0))
        # a stable sort puts each cell's threats first, in ascending order
        first = np.argsort(~union, axis=1, kind="stable")[:, :width]
        lists.append(np.where(np.arange(width) < counts[:, None], first, -1).astype(np.int16))
    T = max([1] + [lst.shape[1] for lst in lists])
    slots = np.full((len(cells), T), -1, np.int16)
    s = 0
    for lst in lists:
        slots[s : s + len(lst), : lst.shape[1]] = lst
        s += len(lst)
    return slots.reshape(gx, gy, T)


def guard_quantum(geom: MapGeometry) -> float:
    """The length of one code of the guard's field (MapTensors.guard_values): the longest geodesic
    distance in W over GUARD_CODE_MAX, bounded from above without computing it. A shortest path is
    straight, or it runs straight to a reflex vertex u, along the reflex graph to w and straight on,
    so it is at most 2·diag + max D[u, w] with diag the bounding box's diagonal. The 1 % margin
    covers the rounding of the distances the codes are made from."""
    xmin, ymin, xmax, ymax = geom.spec.polygon.bounds
    diag = float(np.hypot(xmax - xmin, ymax - ymin))
    D = geom.geodesic.D
    longest = 2 * diag + (float(D[np.isfinite(D)].max()) if D.size else 0.0)
    return 1.01 * longest / GUARD_CODE_MAX


def mvg_words(mvg: np.ndarray) -> np.ndarray:
    """The MVG's rows packed 32 regions to an int32 word: (N, N) bool → (N, ⌈N/32⌉) int32, bit b of
    word w ↔ region 32·w + b. The kernel ORs the rows of a point's regions a word at a time: with
    unpacked rows that OR cost (regions per grid cell) × N per candidate, measured 97 % of a random-walk
    step on a generated floor whose fan of bitangents put 33 regions in one grid cell."""
    N = mvg.shape[0]
    W = max(1, -(-N // 32))
    bits = np.zeros((N, W * 32), dtype=bool)
    bits[:, :N] = mvg
    packed = np.packbits(bits.reshape(N, W, 32), axis=-1, bitorder="little")  # (N, W, 4) bytes, low first
    return np.ascontiguousarray(packed).view("<u4").reshape(N, W).view(np.int32)


#: Side of the MVG's blocks (office256's guard field: 1.75 ms a node with 16, 1.90 with 32).
MVG_BLOCK_SIDE = 16


def _morton(xy: np.ndarray, bits: int = 16) -> np.ndarray:
    """Morton (Z-order) codes of points (N, 2) in their bounding box. → (N,) int64"""
    lo, span = xy.min(0), np.maximum(np.ptp(xy, axis=0), 1e-300)
    q = ((xy - lo) / span * (2**bits - 1)).astype(np.int64)
    code = np.zeros(len(xy), np.int64)
    for i in range(bits):
        code |= (((q[:, 0] >> i) & 1) << (2 * i)) | (((q[:, 1] >> i) & 1) << (2 * i + 1))
    return code


def mvg_blocks(mvg: np.ndarray, region_bbox: np.ndarray, b: int = MVG_BLOCK_SIDE) -> dict:
    """The MVG (N, N) as its non-empty b × b blocks, the regions taken in the Morton order of their
    bounding boxes' centres (N, 4), so that nearby regions, which see each other, share blocks
    (office256: 26 % of the blocks hold an edge, against 98 % in the regions' own order). The kernel's
    d(·, Prev(R)) loops over these blocks only (pe_jax.geometry.prevention_distances). → the
    MapTensors fields mvg_block_order (N,), mvg_block_rows (K,), mvg_block_cols (K,), mvg_block_edges (K, b, b)"""
    N = len(mvg)
    order = np.argsort(_morton((region_bbox[:, :2] + region_bbox[:, 2:]) / 2), kind="stable")
    nb = -(-N // b)
    padded = np.zeros((nb * b, nb * b), bool)
    padded[:N, :N] = mvg[np.ix_(order, order)]
    blocks = padded.reshape(nb, b, nb, b).transpose(0, 2, 1, 3)  # (row block, col block, b, b)
    rows, cols = np.nonzero(blocks.any(axis=(2, 3)))
    return dict(mvg_block_order=order.astype(np.int32), mvg_block_rows=rows.astype(np.int32),
                mvg_block_cols=cols.astype(np.int32), mvg_block_edges=blocks[rows, cols])


def region_reflex(geom: MapGeometry) -> np.ndarray:
    """(N, R) bool: reflex vertex v touches region j (the regions around v, from the incidence table)."""
    out = np.zeros((geom.num_regions, geom.num_reflex), dtype=bool)
    for v, pairs in enumerate(geom.incidence):
        for r, _ in pairs:
            out[r, v] = True
    return out


def rvg_matrix(geom: MapGeometry) -> np.ndarray:
    """The RVG as an (R, R) boolean matrix."""
    R = geom.num_reflex
    m = np.zeros((R, R), dtype=bool)
    for a, b in geom.rvg.edges:
        if a != b:
            m[a, b] = m[b, a] = True
    return m


def edge_wedges(edges: np.ndarray) -> np.ndarray:
    """(E, 2, 2): at the start vertex w of each edge, unit directions to the next vertex and to the
    previous one (the start of the edge that ends at w). W on the left: free space near w is the
    counter-clockwise sweep from the first direction to the second."""
    start, end = edges[:, 0], edges[:, 1]
    # the edge ending at w precedes it in ring order; rings are stored consecutively
    prev_start = np.empty_like(start)
    for k in range(len(edges)):
        prev_start[k] = edges[np.flatnonzero(np.all(edges[:, 1] == start[k], axis=1))[0], 0]
    to_next = end - start
    to_prev = prev_start - start
    to_next /= np.linalg.norm(to_next, axis=1, keepdims=True)
    to_prev /= np.linalg.norm(to_prev, axis=1, keepdims=True)
    return np.stack([to_next, to_prev], axis=1)


def region_grid(geom: MapGeometry, target_cells: int = 65536) -> tuple[np.ndarray, np.ndarray]:
    """A uniform grid over W's bounding box listing, per cell, the regions that overlap it (closed),
    so the kernel tests a handful of regions per point instead of all of them."""
    xmin, ymin, xmax, ymax = geom.spec.polygon.bounds
    w, h = max(xmax - xmin, 1e-12), max(ymax - ymin, 1e-12)
    cell = float(np.sqrt(w * h / target_cells))
    gx, gy = max(1, int(np.ceil(w / cell))), max(1, int(np.ceil(h / cell)))
    cw, ch = w / gx, h / gy
    pad = geom.spec.tol.inside_growth
    ix, iy = np.meshgrid(np.arange(gx), np.arange(gy), indexing="ij")
    boxes = shapely.box(xmin + ix.ravel() * cw - pad, ymin + iy.ravel() * ch - pad,
                        xmin + (ix.ravel() + 1) * cw + pad, ymin + (iy.ravel() + 1) * ch + pad)
    tree = shapely.STRtree(np.array(geom.regions, dtype=object))
    cell_idx, reg_idx = tree.query(boxes, predicate="intersects")
    counts = np.bincount(cell_idx, minlength=len(boxes))
    C = max(1, int(counts.max()))
    grid = np.full((len(boxes), C), -1, dtype=np.int32)
    order = np.argsort(cell_idx, kind="stable")
    cell_idx, reg_idx = cell_idx[order], reg_idx[order]
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
    grid[cell_idx, np.arange(len(cell_idx)) - starts[cell_idx]] = reg_idx
    return grid.reshape(gx, gy, C), np.array([xmin, ymin, cw, ch])


def field_grid(geom: MapGeometry, nodes: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The distance field's square grid over W's bounding box (one cell of margin around it): frame
    (x0, y0, h, margin), which nodes lie in the closed W, and per cell the boundary edges that come
    within ``margin`` = h of it. A segment between two points of a cell, and a move of length ≤ h from
    a point of a cell, can only meet those edges, so the kernel tests a handful instead of all."""
    xmin, ymin, xmax, ymax = geom.spec.polygon.bounds
    h = float(np.sqrt(max(xmax - xmin, 1e-12) * max(ymax - ymin, 1e-12) / nodes))
    x0, y0 = xmin - h, ymin - h
    gx = int(np.ceil((xmax + h - x0) / h)) + 1
    gy = int(np.ceil((ymax + h - y0) / h)) + 1
    X, Y = np.meshgrid(x0 + h * np.arange(gx), y0 + h * np.arange(gy), indexing="ij")
    grown = geom.spec.polygon.buffer(geom.spec.tol.inside_growth)
    inside = shapely.contains_xy(grown, X.ravel(), Y.ravel()).reshape(gx, gy)
    margin = h
    ix, iy = np.meshgrid(np.arange(gx - 1), np.arange(gy - 1), indexing="ij")
    boxes = shapely.box((x0 + ix * h - margin).ravel(), (y0 + iy * h - margin).ravel(),
                        (x0 + (ix + 1) * h + margin).ravel(), (y0 + (iy + 1) * h + margin).ravel())
    lines = shapely.linestrings(geom.edges)
    tree = shapely.STRtree(lines)
    cell_idx, edge_idx = tree.query(boxes, predicate="intersects")
    counts = np.bincount(cell_idx, minlength=len(boxes))
    O = max(1, int(counts.max()))
    cell_edges = np.full((len(boxes), O), -1, dtype=np.int32)
    order = np.lexsort((edge_idx, cell_idx))
    cell_idx, edge_idx = cell_idx[order], edge_idx[order]
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
    cell_edges[cell_idx, np.arange(len(cell_idx)) - starts[cell_idx]] = edge_idx
    return np.array([x0, y0, h, margin]), inside, cell_edges.reshape(gx - 1, gy - 1, O)
