"""Property tests of the geometry (definitions §2) on random polygons, with and without holes.

Maps come from the strategies in ``tests/polygons.py`` and go through ``parse_map`` and
``build_geometry`` exactly as a user's map would. Each property has a CI test (the ``ci`` hypothesis
profile of conftest.py) and a long ``@pytest.mark.slow`` variant (``pytest -m slow``).
"""

from __future__ import annotations

import itertools
import os
from collections import defaultdict

import numpy as np
import pytest
import shapely
from hypothesis import event, example, given, note, settings
from hypothesis import strategies as st
from hypothesis.control import currently_in_test_context
from polygons import (
    MAX_VERTICES,
    any_maps,
    exterior_reflex_count,
    is_clean,
    maps_with_holes,
    maps_without_holes,
    oriented,
    reflex_count,
    spec_of,
    vertex_count,
)
from shapely.geometry import LineString, Point

from precompute.build import MapGeometry, build_geometry

REL = 1e-9  # relative tolerance on areas, lengths and distances
SLOW = settings(settings.get_profile("slow"))
seeds = st.integers(0, 2**32 - 1)


def slow(f):
    """The long variant of a property test: marked ``slow`` and run only when ``-m`` names it."""
    f = pytest.mark.skipif(
        "'slow' not in (config.getoption('markexpr') or '')", reason="long property run; opt in with -m slow"
    )(f)
    return pytest.mark.slow(f)


#: test name → (exterior reflex vertices, holes, vertices) of every map its examples built; read by
#: test_generator_statistics at the end of the module (a run of that test alone finds it empty)
SEEN: dict[str, list[tuple[int, int, int]]] = defaultdict(list)


def map_stats(rings) -> tuple[int, int, int]:
    return exterior_reflex_count(rings), len(rings) - 1, vertex_count(rings)


def build(rings) -> MapGeometry:
    if currently_in_test_context():
        note(f"rings = {rings!r}")
        n_reflex, n_holes, _ = stats = map_stats(rings)
        event("exterior reflex vertices", "none" if n_reflex == 0 else "1" if n_reflex == 1 else "2+")
        event("holes", str(n_holes))
        test = os.environ.get("PYTEST_CURRENT_TEST", "?").split("::")[-1].split(" ")[0]
        SEEN[test].append(stats)
    return build_geometry(spec_of(rings))


def atol(geom: MapGeometry) -> float:
    return REL * max(1.0, geom.spec.tol.scale)


def sample_points(geom: MapGeometry, rng: np.random.Generator, k: int, on_boundary: int = 0) -> np.ndarray:
    """k points of W: by rejection from its bounding box, the first ``on_boundary`` of them on ∂W."""
    W = geom.spec.polygon
    minx, miny, maxx, maxy = W.bounds
    out = []
    while len(out) < k - on_boundary:
        xy = rng.uniform([minx, miny], [maxx, maxy], size=(4 * k, 2))
        inside = shapely.covers(W, shapely.points(xy))
        out.extend(xy[inside].tolist())
    pts = np.array(out[: k - on_boundary]).reshape(-1, 2)
    if on_boundary:
        ring = W.boundary  # W is closed: its boundary points are in W
        bpts = shapely.get_coordinates(shapely.line_interpolate_point(ring, rng.uniform(0, ring.length, on_boundary)))
        pts = np.vstack([bpts, pts])
    return pts


# ----------------------------------------------------------------------------------------------
# the checks (shared by the CI and the slow variants)


def check_partition(geom: MapGeometry) -> None:
    W = geom.spec.polygon
    regions = geom.regions
    assert regions, "no regions"
    # area tolerances: relative, plus the noise of vertices snapped to the noding grid (a band of
    # the grid's width along a region's boundary); the latter is negligible near the origin
    grid = geom.spec.tol.snap_grid
    for k, r in enumerate(regions):
        assert r.is_valid, f"region {k} is not a valid polygon"
        assert r.area > 0, f"region {k} has no area"
        assert not r.interiors, f"region {k} has holes"
        noise = 2 * grid * r.length
        assert abs(r.area - r.convex_hull.area) <= REL * r.area + noise, f"region {k} is not convex"
        assert r.difference(W).area <= REL * W.area + noise, f"region {k} leaves W"
    arr = np.array(regions, dtype=object)
    a, b = shapely.STRtree(arr).query(arr, predicate="intersects")
    m = a < b
    overlap = shapely.area(shapely.intersection(arr[a[m]], arr[b[m]])).sum()
    noise = 2 * grid * sum(r.length for r in regions)
    assert overlap <= REL * W.area + noise, f"region interiors overlap (total area {overlap})"
    total = sum(r.area for r in regions)
    assert abs(total - W.area) <= REL * W.area + noise, f"regions cover {total}, the map has {W.area}"
    # the partition is the arrangement of the rays and bitangents: each of them runs along region
    # boundaries (sampled at interior points), so no region is cut by one of them
    bnd = shapely.union_all(shapely.boundary(arr))
    segs = [(r.start, r.end, f"ray {r.which} of reflex vertex {r.vertex}") for r in geom.rays]
    for b in geom.bitangents:
        segs.append((geom.reflex[b.i].xy, geom.reflex[b.j].xy, f"bitangent {b.i}-{b.j}"))
        segs += [(e[0], e[1], f"extension of bitangent {b.i}-{b.j}") for e in (b.ext_i, b.ext_j) if e is not None]
    t = np.linspace(0.05, 0.95, 7)[:, None]
    for a, b, what in segs:
        pts = shapely.points(np.asarray(a) + t * (np.asarray(b) - np.asarray(a)))
        gap = shapely.distance(bnd, pts).max()
        assert gap <= 10 * max(geom.spec.tol.length, grid), f"{what} is not on the region boundaries (off by {gap})"


def outside_area(hull, W, grid: float) -> tuple[float, float]:
    """area(hull \\ W) by two overlays, exact and snapped to ``grid``.

    GEOS overlays are not robust for near-collinear input: for a hull whose edge runs along a
    hole's edge (GEOS 3.14.1) ``hull.difference(W)`` returned the whole hole, while the snapped
    overlay (and point sampling) gave 0. A verdict fails only when both overlays disagree with it.
    """
    return hull.difference(W).area, hull.difference(W, grid_size=grid).area


def check_graphs(geom: MapGeometry, rng: np.random.Generator, far: bool = False) -> None:
    """``far``: the map lies far from the origin, where "zero area" is not resolvable from a sliver
    of blocked hull; then a non-adjacent pair only needs a positive area outside W."""
    n = geom.num_regions
    M = geom.mvg_mat
    assert M.shape == (n, n)
    assert (M == M.T).all(), "mvg_mat is not symmetric"
    assert M.diagonal().all(), "a region is not MVG-adjacent to itself"
    assert all(geom.mvg.has_edge(i, i) for i in range(n)), "MVG lacks a self-loop"
    assert set(geom.mvg.nodes) == set(range(n)) and set(geom.ag.nodes) == set(range(n))
    G = np.zeros((n, n), dtype=bool)
    for i, j in geom.mvg.edges():
        G[i, j] = G[j, i] = True
    assert (G == M).all(), "mvg_mat disagrees with the MVG"
    for i, j in geom.ag.edges():
        assert i != j, "AG has a self-loop"
        assert M[i, j], f"AG edge {i}-{j} is not an MVG edge"
    # AG against its definition (shared boundary of positive length), on every pair
    if n > 1:
        ii, jj = np.triu_indices(n, k=1)
        bnd = shapely.boundary(np.array(geom.regions, dtype=object))
        shared = shapely.length(shapely.intersection(bnd[ii], bnd[jj]))
        for i, j, s in zip(ii, jj, shared):
            assert geom.ag.has_edge(int(i), int(j)) == bool(s > atol(geom)), f"AG wrong on {i}-{j} (shared {s})"
    # MVG against its definition: A ~ B iff conv(A ∪ B) \ W has zero area; spot checks of both kinds
    W = geom.spec.polygon
    pairs = [(int(i), int(j)) for i, j in zip(*np.triu_indices(n, k=1))]
    adj = [p for p in pairs if M[p]]
    non = [p for p in pairs if not M[p]]
    pick = []
    for group in (adj, non):
        if group:
            idx = rng.choice(len(group), size=min(4, len(group)), replace=False)
            pick += [group[k] for k in idx]
    grid = geom.spec.tol.snap_grid
    for i, j in pick:
        hull = geom.regions[i].union(geom.regions[j]).convex_hull
        out = outside_area(hull, W, grid)
        # "zero": a relative area, plus the noise of region vertices snapped to the noding grid
        zero = REL * hull.area + 10 * grid * hull.length
        if M[i, j]:
            assert min(out) <= zero, f"regions {i}, {j} MVG-adjacent but conv \\ W has area {out}"
        else:
            assert max(out) > (0.0 if far else zero), f"regions {i}, {j} not MVG-adjacent but conv \\ W has area {out}"


def check_geodesic_points(geom: MapGeometry, rng: np.random.Generator) -> None:
    tol = atol(geom)
    W = geom.spec.polygon
    pts = sample_points(geom, rng, 7, on_boundary=2)
    if geom.num_reflex:  # a reflex vertex is a point of W too
        pts = np.vstack([pts, geom.reflex[int(rng.integers(geom.num_reflex))].xy])
    D = geom.geodesic.distances(pts, pts)
    E = np.linalg.norm(pts[:, None] - pts[None], axis=-1)
    note(f"points = {pts.tolist()!r}")
    assert np.isfinite(D).all(), "a geodesic distance is infinite in a connected map"
    assert (np.abs(np.diagonal(D)) <= tol).all(), "d(p, p) != 0"
    assert (D >= E - tol).all(), "geodesic shorter than Euclidean"
    assert (np.abs(D - D.T) <= tol).all(), "geodesic distance is not symmetric"
    for i, j in itertools.combinations(range(len(pts)), 2):
        if W.covers(LineString([pts[i], pts[j]])):
            assert abs(D[i, j] - E[i, j]) <= tol, f"visible pair {i}, {j}: d = {D[i, j]}, |pq| = {E[i, j]}"
    # triangle inequality over every triple
    assert (D[:, None, :] <= D[:, :, None] + D[None, :, :] + tol).all(), "triangle inequality fails"
    # batching: a sub-block equals the block of the whole matrix, and distance() agrees
    sub = geom.geodesic.distances(pts[:3], pts[3:])
    assert np.allclose(sub, D[:3, 3:], rtol=0, atol=tol)
    assert abs(geom.geodesic.distance(pts[0], pts[-1]) - D[0, -1]) <= tol


def check_geodesic_paths(geom: MapGeometry, rng: np.random.Generator) -> None:
    tol = atol(geom)
    Wb = geom.spec.polygon.buffer(1e-7)
    reflex_xy = np.array([v.xy for v in geom.reflex]).reshape(-1, 2)
    pts = sample_points(geom, rng, 6, on_boundary=1)
    D = geom.geodesic.distances(pts, pts)
    for i, j in itertools.combinations(range(len(pts)), 2):
        p, q = pts[i], pts[j]
        length, path = geom.geodesic.path(p, q)
        note(f"path {p.tolist()} -> {q.tolist()}: {length}, {path.tolist()}")
        assert path.ndim == 2 and len(path) >= 2
        assert np.allclose(path[0], p, atol=tol) and np.allclose(path[-1], q, atol=tol), "path misses its ends"
        assert Wb.covers(LineString(path)), "path leaves W"
        poly_len = float(np.linalg.norm(np.diff(path, axis=0), axis=1).sum())
        assert abs(poly_len - length) <= tol, f"path length {poly_len} != reported {length}"
        assert abs(length - D[i, j]) <= tol, f"path length {length} != distance {D[i, j]}"
        for b in path[1:-1]:  # a shortest path bends only at reflex vertices
            assert np.min(np.linalg.norm(reflex_xy - b, axis=1)) <= tol, f"path bends at {b}, not a reflex vertex"


def check_geodesic_segments(geom: MapGeometry, rng: np.random.Generator) -> None:
    tol = atol(geom)
    W = geom.spec.polygon
    g = geom.geodesic
    pts = sample_points(geom, rng, 5, on_boundary=1)
    # segments: every inflection ray, plus random segments of W
    segs = [(r.start, r.end) for r in geom.rays]
    ends = sample_points(geom, rng, 8)
    for a, b in zip(ends[0::2], ends[1::2]):
        if W.covers(LineString([a, b])):
            segs.append((a, b))
    if not segs:
        return
    A = np.array([s[0] for s in segs])
    B = np.array([s[1] for s in segs])
    dist, nearest = g.to_segments(pts, A, B)
    assert dist.shape == (len(pts), len(segs)) and nearest.shape == (len(pts), len(segs), 2)
    assert np.isfinite(dist).all()
    dA, dB = g.distances(pts, A), g.distances(pts, B)
    assert (dist <= dA + tol).all(), "distance to a segment exceeds the distance to its first end"
    assert (dist <= dB + tol).all(), "distance to a segment exceeds the distance to its second end"
    lines = shapely.linestrings(np.stack([A, B], axis=1))
    for i, p in enumerate(pts):
        eu = shapely.distance(Point(p), lines)
        assert (dist[i] >= eu - tol).all(), "geodesic distance to a segment below the Euclidean one"
        # the reported nearest point lies on the segment and realises the distance
        on = shapely.distance(shapely.points(nearest[i]), lines)
        assert (on <= tol).all(), "nearest point is not on its segment"
        dn = g.distances(p[None], nearest[i])[0]
        assert np.allclose(dn, dist[i], rtol=0, atol=10 * tol), f"d(p, nearest) {dn} != {dist[i]}"
        # and no sampled point of the segment is closer
        for t in (0.25, 0.5, 0.75):
            dt = g.distances(p[None], A + t * (B - A))[0]
            assert (dist[i] <= dt + tol).all(), f"a point at t={t} of a segment is closer than the minimum"


# ----------------------------------------------------------------------------------------------
# CI variants


@given(maps_without_holes())
def test_partition_without_holes(rings):
    check_partition(build(rings))


@given(maps_with_holes())
def test_partition_with_holes(rings):
    check_partition(build(rings))


# a hull whose edge runs along a hole's edge: GEOS's overlay puts the hole inside it (see outside_area)
GEOS_TRAP = [
    [(0.3, 0.0), (0.483, 0.1294), (0.3031, 0.175), (-0.483, 0.1294), (-0.2898, -0.0776)],
    [(-0.121, -0.0002), (-0.208, 0.05), (-0.121, 0.1002)],
]


@given(any_maps(), seeds)
@example(GEOS_TRAP, 0)
def test_region_graphs(rings, seed):
    check_graphs(build(rings), np.random.default_rng(seed))


@given(any_maps(), seeds)
def test_geodesic_distances(rings, seed):
    check_geodesic_points(build(rings), np.random.default_rng(seed))


@given(any_maps(), seeds)
def test_geodesic_paths(rings, seed):
    check_geodesic_paths(build(rings), np.random.default_rng(seed))


@given(any_maps(), seeds)
def test_geodesic_to_segments(rings, seed):
    check_geodesic_segments(build(rings), np.random.default_rng(seed))


# ----------------------------------------------------------------------------------------------
# long variants (pytest -m slow)


@slow
@SLOW
@given(any_maps())
def test_partition_slow(rings):
    check_partition(build(rings))


@slow
@SLOW
@given(any_maps(), seeds)
def test_region_graphs_slow(rings, seed):
    check_graphs(build(rings), np.random.default_rng(seed))


@slow
@SLOW
@given(any_maps(), seeds)
def test_geodesic_distances_slow(rings, seed):
    check_geodesic_points(build(rings), np.random.default_rng(seed))


@slow
@SLOW
@given(any_maps(), seeds)
def test_geodesic_paths_slow(rings, seed):
    check_geodesic_paths(build(rings), np.random.default_rng(seed))


@slow
@SLOW
@given(any_maps(), seeds)
def test_geodesic_to_segments_slow(rings, seed):
    check_geodesic_segments(build(rings), np.random.default_rng(seed))


# ----------------------------------------------------------------------------------------------
# the strategies themselves, and invariance of the geometry under similarities


@given(any_maps())
def test_generated_maps_are_clean(rings):
    spec = spec_of(rings)
    assert spec.warnings == (), spec.warnings  # nothing to repair: valid by construction
    assert len(spec.exterior) == len(rings[0])
    assert [len(h) for h in spec.holes] == [len(h) for h in rings[1:]]
    assert vertex_count(rings) <= MAX_VERTICES
    assert np.array_equal(spec.exterior, np.asarray(rings[0]))  # already ccw, no closing point
    for h, sh in zip(rings[1:], spec.holes):
        assert np.array_equal(sh, np.asarray(h))  # already cw
    # far from degenerate: turns, edge lengths and clearances (polygons.py's thresholds)
    assert is_clean(rings)
    assert spec.polygon.is_valid


SIMILARITIES = {
    "mirror": lambda p: (-p[0], p[1]),
    "rot90": lambda p: (-p[1], p[0]),
    "scale8": lambda p: (8.0 * p[0], 8.0 * p[1]),
    "scale1/16": lambda p: (p[0] / 16.0, p[1] / 16.0),
    "shift1000": lambda p: (p[0] + 1000.0, p[1] - 1000.0),  # inexact for the star maps' decimals
    "scale1000": lambda p: (1000.0 * p[0], 1000.0 * p[1]),  # inexact
    "scale1e-3": lambda p: (1e-3 * p[0], 1e-3 * p[1]),  # inexact
}


def transformed(rings, f):
    out = []
    for k, ring in enumerate(rings):
        r = [tuple(float(c) for c in f(p)) for p in ring]
        out.append(oriented(r, ccw=k == 0))
    return out


@given(any_maps(), st.sampled_from(sorted(SIMILARITIES)))
def test_geometry_invariant_under_similarities(rings, name):
    """Tolerances are relative to the map's size: a moved, turned or scaled map has the same structure."""
    a = build(rings).summary()
    b = build(transformed(rings, SIMILARITIES[name])).summary()
    for s in (a, b):
        s.pop("name"), s.pop("area")
    assert a == b, {k: (a[k], b[k]) for k in a if a[k] != b[k]}


# ----------------------------------------------------------------------------------------------
# regressions for bugs the properties above found (fixed in precompute/ meanwhile; see the report)

STAIRCASE = [[(0.0, 0.0), (3.0, 0.0), (3.0, 1.0), (2.0, 1.0), (2.0, 2.0), (1.0, 2.0), (1.0, 3.0), (0.0, 3.0)]]
# reflex (2, 1) and (1, 2) see each other (a bitangent) but are not joined by a polygon edge


@pytest.mark.parametrize("name", ["shift1e6", "scale1e-9"])
def test_bitangent_polygon_edge_flag_is_scale_free(name):
    # was np.allclose(vi.next_xy, vj.xy) (rtol=1e-5, atol=1e-8): true for any nearby vertex far
    # from the origin, and for every vertex of a tiny map
    f = {"shift1e6": lambda p: (p[0] + 1e6, p[1] + 1e6), "scale1e-9": lambda p: (1e-9 * p[0], 1e-9 * p[1])}[name]
    for rings in (STAIRCASE, transformed(STAIRCASE, f)):
        geom = build(rings)
        assert [(b.i, b.j) for b in geom.bitangents] == [(0, 1)]
        assert not geom.bitangents[0].is_polygon_edge
        assert not geom.rvg.edges[0, 1]["polygon_edge"]


# A star map far from the origin (offset 1e5, size 0.9): its reflex vertex has two inflection rays;
# snap rounding on a grid (1e-11 * size) finer than the float spacing there (1.5e-11) dropped both
# and left one non-convex region.
FAR_STAR = [[(100000.3, 100000.0), (100000.2898, 100000.0776), (100000.2598, 100000.15),
             (100000.2475, 100000.2475), (99999.4204, 99999.8447)]]  # fmt: skip


@pytest.mark.parametrize("offset", [0.0, 1e5])
def test_star_far_from_origin_is_partitioned(offset):
    rings = transformed(FAR_STAR, lambda p: (round(p[0] - 1e5, 4) + offset, round(p[1] - 1e5, 4) + offset))
    geom = build(rings)
    assert len(geom.rays) == 2
    check_partition(geom)
    assert geom.num_regions == 3


FAR = 1e5


# a pair blocked by a sliver smaller than the tolerances can resolve 1e5 away from the origin
FAR_SLIVER = [
    [(0.55, 0.0), (0.3381, 0.0906), (0.6062, 0.35), (0.6718, 0.6718), (0.0776, 0.2898), (0.0, 0.9),
     (-0.1035, 0.3864), (-0.175, 0.3031), (-0.6062, 0.35), (-0.2898, 0.0776), (-0.65, 0.0),
     (-0.2898, -0.0776), (-0.5, -0.866), (-0.0776, -0.2898), (0.0, -0.3), (0.2121, -0.2121)],
    [(-0.1766, 0.0383), (0.1766, 0.0383), (0.1766, -0.1383), (-0.1766, -0.1383)],
]  # fmt: skip


@given(any_maps(), seeds)
@example(FAR_SLIVER, 1)
def test_maps_far_from_origin(rings, seed):
    """The same properties for maps moved 1e5 away from the origin (1e5 sizes away)."""
    geom = build(transformed(rings, lambda p: (p[0] + FAR, p[1] - FAR)))
    check_partition(geom)
    check_graphs(geom, np.random.default_rng(seed), far=True)


# ----------------------------------------------------------------------------------------------
# long variants of the invariance tests (pytest -m slow)


@slow
@SLOW
@given(any_maps(), st.sampled_from(sorted(SIMILARITIES)))
def test_geometry_invariant_under_similarities_slow(rings, name):
    test_geometry_invariant_under_similarities.hypothesis.inner_test(rings, name)


@slow
@SLOW
@given(any_maps(), seeds)
def test_maps_far_from_origin_slow(rings, seed):
    test_maps_far_from_origin.hypothesis.inner_test(rings, seed)


# ----------------------------------------------------------------------------------------------
# the generators' statistics (issue 15): most maps not convex, some with holes, all small

MIN_SHARE_REFLEX = 0.8  # maps whose exterior has a reflex vertex (holes aside)
MIN_SHARE_HOLES = 0.15  # maps with at least one hole


def shares(stats: list[tuple[int, int, int]]) -> dict:
    a = np.asarray(stats).reshape(-1, 3)
    return {
        "maps": len(a),
        "reflex": float(np.mean(a[:, 0] > 0)),
        "holes": float(np.mean(a[:, 1] > 0)),
        "two holes": float(np.mean(a[:, 1] > 1)),
        "vertices": (int(a[:, 2].min()), float(a[:, 2].mean()), int(a[:, 2].max())),
    }


def fmt_shares(d: dict) -> str:
    lo, mean, hi = d["vertices"]
    return (
        f"{d['maps']} maps: exterior reflex {d['reflex']:.0%}, holes {d['holes']:.0%} (two {d['two holes']:.0%}),"
        f" vertices {lo}..{hi} (mean {mean:.1f})"
    )


def test_generator_statistics():
    """Measure the maps the property tests get (the loaded profile: ``ci``, 60 derandomized examples).

    A @given sample of :func:`any_maps` of its own (derandomized, no database: the same maps every
    run) must have ≥ 80 % maps with a reflex exterior vertex, ≥ 15 % with holes and ≤ MAX_VERTICES
    vertices; so must the pool of maps the property tests above built, when they ran first in this
    session (pytest -s prints both)."""
    drawn: list[tuple[int, int, int]] = []

    @settings(database=None, derandomize=True)
    @given(any_maps())
    def sample(rings):
        drawn.append(map_stats(rings))
        assert reflex_count(rings) >= exterior_reflex_count(rings) + sum(len(h) > 0 for h in rings[1:])

    sample()
    own = shares(drawn)
    print(f"\nany_maps() sample: {fmt_shares(own)}")
    pooled = [s for test in SEEN for s in SEEN[test]]
    for test in sorted(SEEN):
        print(f"  {test}: {fmt_shares(shares(SEEN[test]))}")
    checks = [("sample", own)]
    if pooled:
        checks.append(("property tests", shares(pooled)))
        print(f"  all property tests: {fmt_shares(checks[-1][1])}")
    for what, d in checks:
        assert d["reflex"] >= MIN_SHARE_REFLEX, f"{what}: only {d['reflex']:.0%} of the maps are non-convex"
        assert d["holes"] >= MIN_SHARE_HOLES, f"{what}: only {d['holes']:.0%} of the maps have holes"
        assert d["vertices"][2] <= MAX_VERTICES, f"{what}: a map has {d['vertices'][2]} vertices"


def test_threaded_segment_tests_are_the_single_threaded_ones(geometry, monkeypatch):
    """precompute.geometry.segments_inside splits long lists over threads, each with its own prepared
    copy of W: the answers are the one-thread answers, segment for segment (office58, random chords
    from every reflex vertex, so both answers occur)."""
    from precompute import geometry as PG

    g = geometry("office58")
    spec = g.spec
    rng = np.random.default_rng(5)
    lo, hi = np.array(spec.polygon.bounds[:2]), np.array(spec.polygon.bounds[2:])
    a = np.repeat(np.array([v.xy for v in g.reflex]), 200, axis=0)
    b = rng.uniform(lo, hi, (len(a), 2))
    grown = PG.grown_polygon(spec)
    monkeypatch.setattr(PG, "THREADED_FROM", 10**12)
    one = PG.segments_inside(spec, a, b, grown)
    monkeypatch.setattr(PG, "THREADED_FROM", 100)
    monkeypatch.setattr(PG, "usable_cores", lambda: 3)  # three threads, whatever the machine
    threaded = PG.segments_inside(spec, a, b, grown)
    np.testing.assert_array_equal(threaded, one)
    assert 0 < one.sum() < len(one)


def test_blocked_min_plus_is_the_min_plus_at_once(geometry, monkeypatch):
    """precompute.geodesic.min_plus reduces a few rows at a time (Ω's peak on office256 was the whole
    (P, R, R) temporary): the same values as at once, inf entries included (office58's to_reflex,
    blocks of 3 rows)."""
    from precompute import geodesic as PGd

    g = geometry("office58")
    rng = np.random.default_rng(6)
    lo, hi = np.array(g.spec.polygon.bounds[:2]), np.array(g.spec.polygon.bounds[2:])
    direct = g.geodesic.to_reflex_direct(rng.uniform(lo, hi, (50, 2)))
    R = direct.shape[1]
    monkeypatch.setattr(PGd, "MIN_PLUS_BLOCK_BYTES", 3 * R * R * 8)
    at_once = (direct[:, :, None] + g.geodesic.D[None]).min(axis=1)
    np.testing.assert_array_equal(PGd.min_plus(direct, g.geodesic.D), at_once)
    assert np.isinf(direct).any() and np.isfinite(at_once).any()
