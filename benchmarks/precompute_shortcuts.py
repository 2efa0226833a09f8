"""How much the precompute's shortcuts save, and where the Ω stage's memory goes (the README's "Scale").

    .venv/bin/python benchmarks/precompute_shortcuts.py blocks office256
    .venv/bin/python benchmarks/precompute_shortcuts.py groups office128
    .venv/bin/python benchmarks/precompute_shortcuts.py first-builds zigzag4 tests/data/gen_office16.geojson office58
    .venv/bin/python benchmarks/precompute_shortcuts.py omega-peak office256
    .venv/bin/python benchmarks/precompute_shortcuts.py tensors-peak office256
    .venv/bin/python benchmarks/precompute_shortcuts.py cached-omega office128
    .venv/bin/python benchmarks/precompute_shortcuts.py mvg office256
    .venv/bin/python benchmarks/precompute_shortcuts.py threads office256
    .venv/bin/python benchmarks/precompute_shortcuts.py guard-build office256
    .venv/bin/python benchmarks/precompute_shortcuts.py guard-peak office256
    .venv/bin/python benchmarks/precompute_shortcuts.py guard-sub-batches office256
    .venv/bin/python benchmarks/precompute_shortcuts.py frame-widths office256
    .venv/bin/python benchmarks/precompute_shortcuts.py field-parts office256
    .venv/bin/python benchmarks/precompute_shortcuts.py visible office58 office128 office256
    .venv/bin/python benchmarks/precompute_shortcuts.py field-breakdown office256
    .venv/bin/python benchmarks/precompute_shortcuts.py compiles office256
    .venv/bin/python benchmarks/precompute_shortcuts.py reflex-tiles office58 office256
    .venv/bin/python benchmarks/precompute_shortcuts.py malloc-stages office58 office256
    .venv/bin/python benchmarks/precompute_shortcuts.py save-tensors office256

Run from a worktree of another commit with ``PYTHONPATH=WORKTREE`` to time that commit's code.

- ``blocks``: the share of non-empty MVG_BLOCK_SIDE × MVG_BLOCK_SIDE blocks of the MVG in the Morton order of
  tensors.mvg_blocks and in the regions' own order (the blocked Prev(R) of the kernel and the guard field).
- ``groups``: the share of region pairs the MVG's group prune (precompute.graphs._groups_blocked)
  decides, and the MVG's time.
- ``first-builds``: each field built once, culled and plain (fields.with_field / guard_field with
  ``culled=True`` / ``False``), each in a fresh process with no compile cache: what a user's first
  run pays, and why fields.CULL_FROM_TESTS is where it is.
- ``omega-peak``: the peak RSS after the geometry (from the cache) and after leg_distances, the
  largest part of Ω.
- ``tensors-peak``: build_tensors from the cached geometry and Ω at Vp/Ve = 1.5, under tracemalloc
  (NumPy's allocations included): its traced peak and time, the peaks of the calls that made the
  largest temporaries (precompute.starts.distances_to_regions, whose region table holds every reflex
  vertex's distance to every region; the threat-slot count), and the guard field's quantum against
  the field's √2·h.
- ``cached-omega``: Ω at Vp/Ve = 1.5 and the tensor build from the cached geometry and from a freshly
  built one, and the segment tests (shapely ``covers``) against each one's grown W, with one thread
  and with the default threading: an unpickled geometry was 3× slower until
  precompute.geodesic.Geodesic prepared it again.
- ``mvg``: the MVG built twice from the cached geometry (equal to the cached matrix?), then once
  under cProfile: the largest costs.
- ``threads``: 2,000 random chords from every reflex vertex through precompute.geometry.segments_inside,
  one thread against the default.
- ``guard-build``: the culled guard field's time a node on a seeded sample of whole tiles, built
  twice (the first compiles).
- ``guard-peak``: the peak RSS before and after the culled guard field of a seeded sample of whole
  tiles (about 16,000 nodes) and its time a node built again, with one chunk in flight and with two
  (fields.guard_field's ``in_flight``), each in a fresh process (ru_maxrss is a process' peak).
- ``guard-sub-batches``: that build (the second of two) at sub-batches of 256, 128, 64 and 32 nodes
  (fields.GUARD_SUB_BATCH).
- ``frame-widths``: pe_jax.visibility's tile tests (``_flat_tests``) on 2²⁰ random (frame, wall)
  pairs, frames 8, 4 and 2 vertices wide (visibility._compact_sets).
- ``field-parts``: both culled fields on that sample, chunk by chunk: the time a node of the query
  points, of their visibility (pe_jax.visibility) and of the values, the second of two passes.
- ``field-breakdown``: both culled fields built whole (from the cached geometry and Ω at Vp/Ve =
  1.5), each split by part: the query points, pe_jax.visibility's tile tests (the coarsest level
  against every wall, the flat lists of the finer levels), its node tests, its NumPy bookkeeping, the
  values, and the CPU time over the wall time of each build (2.0: both cores busy). Compiling included.
  The distance field's parts overlap (two chunks in flight, in threads): they add up to more than its
  wall time.
- ``compiles``: the user's first guarded run (``pe-jax simulate NAME --vp 1.5 --ve 1 --guard eq31 --n 16
  --steps 1``, an empty cache, in a subprocess with ``JAX_LOG_COMPILES=1``): its wall time, and how
  many programs XLA compiled, for how long, by function.
- ``reflex-tiles``: pe_jax.visibility.reflex_tiles built twice (the first compiles), its tables'
  widths against the plain sweep's R·E tests, and geometry.reflex_direct at 4,096 random points from
  the tiles and plain (alternating, medians; the same answers?).
- ``malloc-stages``: each stage of a fresh build (geometry, Ω and tensors at Vp/Ve = 1.5, the
  distance field, the guard field), its wall, user and system time and minor page faults
  (getrusage), in a fresh process with pe_jax's malloc options (precompute.machine.keep_freed_memory)
  and in one with ``PE_JAX_NO_MALLOC_DEFAULTS=1``, alternating, twice.
- ``save-tensors``: the map's tensors with the distance field (from the cached geometry) written
  with np.savez_compressed and with precompute.maptensors.save_tensors, twice each, alternating: the
  time, the file's size, the time to load it back, and whether the arrays are equal.
- ``visible``: on 2,000 random field nodes (500 for the regions), how many reflex vertices each sees
  and how many regions it has a straight leg to (and in how many of the MVG's row blocks).
"""

from __future__ import annotations

import os
import resource
import subprocess
import sys
import time

import numpy as np


def _peak_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def blocks(name: str) -> None:
    from precompute.build import cached_geometry
    from precompute.tensors import MVG_BLOCK_SIDE, mvg_blocks
    from sims.maps import resolve_map

    geom = cached_geometry(resolve_map(name))
    box = np.array([r.bounds for r in geom.regions])
    b, N = MVG_BLOCK_SIDE, geom.num_regions
    nb = -(-N // b)
    own = np.zeros((nb * b, nb * b), bool)
    own[:N, :N] = geom.mvg_mat
    own_share = own.reshape(nb, b, nb, b).any(axis=(1, 3)).mean()
    print(f"{name}: {N} regions, {nb}² blocks of {b}: non-empty {len(mvg_blocks(geom.mvg_mat, box)['mvg_block_rows']) / nb**2:.1%} "
          f"in the Morton order, {own_share:.1%} in the regions' own order")


def groups(name: str) -> None:
    from precompute import graphs
    from precompute.build import build_geometry
    from sims.maps import resolve_map

    seen = []
    real = graphs._groups_blocked
    graphs._groups_blocked = lambda *a: seen.append(real(*a)) or seen[-1]
    geom = build_geometry(resolve_map(name))
    group, blocked = seen[0]
    ii, jj = np.triu_indices(geom.num_regions, k=1)
    print(f"{name}: {geom.num_regions} regions in {group.max() + 1} groups; the group prune decides "
          f"{blocked[group[ii], group[jj]].mean():.1%} of {len(ii):,} pairs; MVG {geom.timings['MVG']:.1f} s")


def first_builds(names: list[str]) -> None:
    code = ("import sys, time; import pe_jax; from pe_jax import fields as F; from precompute.build import cached_geometry; "
            "from precompute.omega import compute_omega; from precompute.tensors import build_tensors; "
            "from precompute.tolerances import kernel_tolerance; from sims.maps import resolve_map; "
            "n, which, culled = sys.argv[1], sys.argv[2], sys.argv[3] == '1'; s = resolve_map(n); g = cached_geometry(s); "
            "t = build_tensors(g, compute_omega(g, 1.5)); tol = kernel_tolerance(s.tol.scale, x64=False); "
            "fn = F.with_field if which == 'field' else F.guard_field; t0 = time.perf_counter(); fn(t, tol, culled=culled); "
            "q = 13 * t.num_reflex if which == 'field' else t.num_regions + t.num_reflex; "
            "print(f'{time.perf_counter() - t0:.1f} {q * len(t.edges)}')")
    env = {**os.environ, "JAX_COMPILATION_CACHE_DIR": ""}
    print("| field | plain tests a node | culled s | plain s |\n|---|---|---|---|")
    for name in names:
        for which in ("field", "guard"):
            out = {c: subprocess.run([sys.executable, "-c", code, name, which, c], capture_output=True, text=True,
                                     env=env, check=True).stdout.split() for c in ("1", "0")}
            print(f"| {name} {which} | {int(out['0'][1]):,} | {out['1'][0]} | {out['0'][0]} |", flush=True)


def omega_peak(name: str) -> None:
    from precompute.build import cached_geometry
    from precompute.omega import leg_distances
    from sims.maps import resolve_map

    geom = cached_geometry(resolve_map(name))
    print(f"{name}: peak RSS after the geometry {_peak_mb():,.0f} MB")
    t0 = time.perf_counter()
    leg_distances(geom)
    print(f"  after leg_distances ({time.perf_counter() - t0:.1f} s): {_peak_mb():,.0f} MB")


def tensors_peak(name: str) -> None:
    import functools
    import tracemalloc

    from precompute import tensors as T
    from precompute.build import cached_geometry
    from precompute.omega import compute_omega
    from sims.maps import resolve_map

    geom = cached_geometry(resolve_map(name))
    omega = compute_omega(geom, 1.5)
    calls, before = {}, [0]  # before: the build's peak up to the last reset of tracemalloc's peak

    def traced(fn):
        @functools.wraps(fn)
        def call(*a, **k):
            base, peak = tracemalloc.get_traced_memory()
            before[0] = max(before[0], peak)
            tracemalloc.reset_peak()
            out = fn(*a, **k)
            calls[fn.__name__] = (tracemalloc.get_traced_memory()[1] - base) / 2**20
            return out
        return call

    for fn in ("distances_to_regions", "most_threats_in_a_cell"):  # the second is absent before commit cbabb07
        if hasattr(T, fn):
            setattr(T, fn, traced(getattr(T, fn)))
    tracemalloc.start()
    t0 = time.perf_counter()
    t = T.build_tensors(geom, omega)
    took, peak = time.perf_counter() - t0, max(before[0], tracemalloc.get_traced_memory()[1]) / 2**20
    tracemalloc.stop()
    print(f"{name}: build_tensors {took:.1f} s, traced peak {peak:,.0f} MB; "
          + ", ".join(f"{fn} +{mb:,.0f} MB" for fn, mb in calls.items()))
    if hasattr(t, "guard_quantum"):
        h = float(t.field_frame[2])
        print(f"  guard quantum {float(t.guard_quantum):.4g} ({float(t.guard_quantum) / (np.sqrt(2) * h):.1%} of √2·h = {np.sqrt(2) * h:.4g})")


def cached_omega(name: str) -> None:
    import shapely

    from precompute import geometry as PG
    from precompute.build import build_geometry, cached_geometry
    from precompute.omega import compute_omega
    from precompute.tensors import build_tensors
    from sims.maps import resolve_map

    spec = resolve_map(name)
    default = getattr(PG, "THREADED_FROM", None)  # None: a commit without threaded segment tests
    # one thread first: a threaded call prepares the geometry it is given again, as a side effect
    for how, load, threaded_from in (("cached", cached_geometry, 10**12), ("cached", cached_geometry, default),
                                     ("built", build_geometry, 10**12)):
        if threaded_from is None:
            continue
        PG.THREADED_FROM = threaded_from
        geom = load(spec)  # loaded afresh for each row
        t0 = time.perf_counter()
        omega = compute_omega(geom, 1.5)
        t1 = time.perf_counter()
        build_tensors(geom, omega)
        t2 = time.perf_counter()
        rng = np.random.default_rng(0)
        lo, hi = np.array(spec.polygon.bounds[:2]), np.array(spec.polygon.bounds[2:])
        shapely.covers(geom.geodesic.grown, shapely.linestrings(np.stack([rng.uniform(lo, hi, (100_000, 2)),
                                                                          rng.uniform(lo, hi, (100_000, 2))], axis=1)))
        threads = "one thread" if threaded_from == 10**12 else "threaded"
        print(f"{name}, {how} geometry, {threads}: Ω {t1 - t0:.2f} s, tensors {t2 - t1:.2f} s, covers of 100,000 "
              f"segments {time.perf_counter() - t2:.2f} s")


def mvg(name: str) -> None:
    import cProfile
    import pstats

    from precompute import graphs, threats
    from precompute.build import cached_geometry
    from sims.maps import resolve_map

    spec = resolve_map(name)
    g = cached_geometry(spec)
    for _ in range(2):
        t0 = time.perf_counter()
        m = graphs.mutual_visibility_graph(g.regions, spec, g.edges)
        same = np.array_equal(threats.mvg_matrix(m, g.num_regions), g.mvg_mat)
        print(f"{name}: MVG {time.perf_counter() - t0:.1f} s, equal to the cached one: {same}")
    prof = cProfile.Profile()
    prof.runcall(graphs.mutual_visibility_graph, g.regions, spec, g.edges)
    pstats.Stats(prof).sort_stats("tottime").print_stats(8)


def threads(name: str) -> None:
    from precompute import geometry as PG
    from precompute.build import cached_geometry
    from sims.maps import resolve_map

    spec = resolve_map(name)
    g = cached_geometry(spec)
    rng = np.random.default_rng(0)
    lo, hi = np.array(spec.polygon.bounds[:2]), np.array(spec.polygon.bounds[2:])
    a = np.repeat(np.array([v.xy for v in g.reflex]), 2000, axis=0)
    b = rng.uniform(lo, hi, (len(a), 2))
    default, answers = PG.THREADED_FROM, []
    for label, threaded_from in (("one thread", 10**12), ("threaded", default)) * 2:
        PG.THREADED_FROM = threaded_from
        t0 = time.perf_counter()
        answers.append(PG.segments_inside(spec, a, b, g.geodesic.grown))
        print(f"{name}: {len(a):,} segments, {label}: {time.perf_counter() - t0:.2f} s")
    print(f"  the same answers: {all(np.array_equal(x, answers[0]) for x in answers)}")


def _tensors(name: str):
    from precompute.build import cached_geometry
    from precompute.omega import compute_omega
    from precompute.tensors import build_tensors
    from precompute.tolerances import kernel_tolerance
    from sims.maps import resolve_map

    spec = resolve_map(name)
    g = cached_geometry(spec)
    return g, build_tensors(g, compute_omega(g, 1.5)), kernel_tolerance(spec.tol.scale, x64=False)


def guard_build(name: str) -> None:
    import jax

    from pe_jax import fields

    sys.path.insert(0, os.path.dirname(__file__))
    from precompute_costs import tile_sample

    _, t, tol = _tensors(name)
    part = t._replace(field_node_inside=tile_sample(t, 4096, np.random.default_rng(0)))
    k = int(part.field_node_inside.sum())
    for label in ("compiling", "built again"):
        t0 = time.perf_counter()
        jax.block_until_ready(fields.guard_field(part, tol))
        print(f"{name}, guard field on {k} nodes in whole tiles, {label}: {1e3 * (time.perf_counter() - t0) / k:.3f} ms a node")


def guard_peak(name: str) -> None:
    code = ("import os, sys, time, resource; import numpy as np, jax; sys.path.insert(0, sys.argv[3]); "
            "from precompute_shortcuts import _tensors; from precompute_costs import tile_sample; from pe_jax import fields as F; "
            "name, n = sys.argv[1], int(sys.argv[2]); _, t, tol = _tensors(name); "
            "part = t._replace(field_node_inside=tile_sample(t, 16000, np.random.default_rng(0))); "
            "peak = lambda: resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024; before = peak(); "
            "kw = {} if n == 1 else {'in_flight': n}; t0 = time.perf_counter(); "
            "jax.block_until_ready(F.guard_field(part, tol, **kw)); t1 = time.perf_counter(); "
            "jax.block_until_ready(F.guard_field(part, tol, **kw)); k = int(part.field_node_inside.sum()); "
            "print(f'{k} nodes, {n} in flight: peak {before:,.0f} MB before the guard field, {peak():,.0f} MB after; '"
            "f'{1e3 * (time.perf_counter() - t1) / k:.3f} ms a node built again')")
    for in_flight in (1, 2):
        out = subprocess.run([sys.executable, "-c", code, name, str(in_flight), os.path.dirname(os.path.abspath(__file__))],
                             capture_output=True, text=True, check=True).stdout.strip().splitlines()[-1]
        print(f"{name}, guard field on a sample of {out}", flush=True)


def guard_sub_batches(name: str) -> None:
    import jax

    from pe_jax import fields

    sys.path.insert(0, os.path.dirname(__file__))
    from precompute_costs import tile_sample

    _, t, tol = _tensors(name)
    part = t._replace(field_node_inside=tile_sample(t, 4096, np.random.default_rng(0)))
    k = int(part.field_node_inside.sum())
    for sub_batch in (256, 128, 64, 32):
        jax.block_until_ready(fields.guard_field(part, tol, sub_batch=sub_batch))  # compiles
        t0 = time.perf_counter()
        jax.block_until_ready(fields.guard_field(part, tol, sub_batch=sub_batch))
        print(f"{name}, guard field on {k} nodes, sub-batches of {sub_batch}: {1e3 * (time.perf_counter() - t0) / k:.3f} ms a node")


def frame_widths(name: str) -> None:
    import jax
    import jax.numpy as jnp

    import pe_jax.tensors as PT
    from pe_jax import visibility as VIS

    _, t, tol = _tensors(name)
    dev = PT.to_device(t)
    tol_ = jnp.asarray(tol, dev.edges.dtype)
    rng = np.random.default_rng(0)
    frames_n, n = 20_000, 1 << 20
    frame_ids = jnp.asarray(np.sort(rng.integers(0, frames_n, n)).astype(np.int32))
    edge_ids = jnp.asarray(rng.integers(0, t.edges.shape[0], n).astype(np.int32))
    lo = np.asarray(t.reflex_xy)[rng.integers(0, t.num_reflex, frames_n)] + rng.uniform(-5, 5, (frames_n, 2))
    for width in (8, 4, 2):
        verts = lo[:, None, :] + rng.uniform(-20, 20, (frames_n, width, 2))
        frames = VIS._frames_padded(lo, lo + 2.0, verts, tol, dev.edges.dtype)
        run = lambda: jax.block_until_ready(VIS._flat_tests(frame_ids, edge_ids, frames, dev.edges, tol_))  # noqa: E731
        run()
        t0 = time.perf_counter()
        for _ in range(3):
            run()
        print(f"{name}, tile tests of frames {width} vertices wide: {1e9 * (time.perf_counter() - t0) / 3 / n:.0f} ns a (frame, wall) pair")


def field_parts(name: str) -> None:
    import jax
    import jax.numpy as jnp

    import pe_jax.tensors as PT
    from pe_jax import fields as F
    from pe_jax import visibility as VIS

    sys.path.insert(0, os.path.dirname(__file__))
    from precompute_costs import tile_sample

    _, t, tol = _tensors(name)
    part = t._replace(field_node_inside=tile_sample(t, 4096, np.random.default_rng(0)))
    R = part.num_reflex
    part = part._replace(field_values=np.zeros((0, 0, 5 * R)), field_admissible=np.zeros((0, 0, R), np.uint8))
    dev = PT.to_device(part)
    tol_ = jnp.asarray(tol, dev.edges.dtype)
    gy = part.field_node_inside.shape[1]
    reflex_prev = F._reflex_prevention_distances(dev)
    guard_values = lambda xs, pts, vis: F._guard_chunk_from(xs, pts, vis, dev, tol_, reflex_prev)  # noqa: E731
    distance_values = lambda xs, pts, vis: F._values_chunk_from(xs, pts, vis, dev, tol_)  # noqa: E731
    for field, chunk, query_fn, sets, values_fn in (
            ("distance field", 2048, F._queries_chunk, F._distance_target_sets(part), distance_values),
            ("guard field", 4096, F._guard_queries_chunk, F._guard_target_sets(part), guard_values)):
        chunks = F._node_chunks(part, chunk, by_tiles=True)
        for label in ("compiling", "again"):
            spent, k = np.zeros(3), 0
            for rows, block in chunks:
                xs = jnp.asarray(np.concatenate([block, np.repeat(block[-1:], chunk - len(block), axis=0)]), dev.edges.dtype)
                t0 = time.perf_counter()
                pts, known = jax.block_until_ready(query_fn(xs, dev, tol_))
                t1 = time.perf_counter()
                vis = VIS.visible(np.stack(np.divmod(rows, gy), axis=1), xs, pts, sets[2], sets[0], sets[1], dev, tol_,
                                  known=None if known is None else np.asarray(known))
                t2 = time.perf_counter()
                jax.block_until_ready(values_fn(xs, pts, jnp.asarray(vis)))
                spent += np.diff([t0, t1, t2, time.perf_counter()])
                k += len(rows)
            q, v, c = 1e3 * spent / k
            print(f"{name}, {field} on {k} nodes in {len(chunks)} chunks of {chunk}, {label}: ms a node: queries {q:.3f}, "
                  f"visibility {v:.3f}, values {c:.3f}, in all {q + v + c:.3f}")


def visible(name: str) -> None:
    import jax
    import jax.numpy as jnp

    import pe_jax.geometry as G
    import pe_jax.tensors as PT
    from pe_jax import fields

    _, t, tol = _tensors(name)
    dev = PT.to_device(t)
    tol = jnp.asarray(tol, dev.edges.dtype)
    pts, _ = fields.field_nodes(t)
    sel = jnp.asarray(pts[np.random.default_rng(0).choice(len(pts), 2000, replace=False)], dev.edges.dtype)
    N = t.num_regions

    def straight(x):  # the regions with a straight leg: distances_to_regions' ``sees``
        x0, inside = G.closest_points_of_regions(x, dev, tol)
        ids, ok = G.regions_of(x, dev, tol)
        return G.seen_rows(G.mvg_words_of(ids, ok, dev), N) | inside | G.segments_clear_from(x, x0, dev, tol)

    count = jax.jit(jax.vmap(lambda x: jnp.isfinite(G.reflex_direct(x, dev, tol)).sum()))
    c = np.concatenate([np.asarray(count(sel[i : i + 250])) for i in range(0, 2000, 250)])
    print(f"{name}: R {t.num_reflex}; reflex vertices a node sees: median {np.median(c):.0f}, 99th percentile "
          f"{np.percentile(c, 99):.0f}, max {c.max()}")
    S = np.concatenate([np.asarray(jax.jit(jax.vmap(straight))(sel[i : i + 50])) for i in range(0, 500, 50)])
    b = t.mvg_block_edges.shape[1]
    pos = np.empty(N, int)
    pos[t.mvg_block_order] = np.arange(N)
    blocks = np.array([len(np.unique(pos[np.flatnonzero(s)] // b)) for s in S])
    n = S.sum(1)
    print(f"  regions with a straight leg (500 nodes): median {np.median(n):.0f}, 90th percentile {np.percentile(n, 90):.0f}, "
          f"max {n.max()} of {N}; row blocks: median {np.median(blocks):.0f}, max {blocks.max()} of {-(-N // b)}")


def reflex_tiles(name: str) -> None:
    import jax
    import jax.numpy as jnp

    import pe_jax.geometry as G
    import pe_jax.tensors as PT
    from pe_jax import visibility as VIS
    from precompute.maptensors import FIELD_TILE_SIDE
    from precompute.starts import random_starts

    g, t, tol = _tensors(name)
    dev = PT.to_device(t)
    tol = jnp.asarray(tol, dev.edges.dtype)
    for label in ("compiling", "built again"):
        t0 = time.perf_counter()
        verts, walls = VIS.reflex_tiles(dev, tol, FIELD_TILE_SIDE)
        print(f"{name}, reflex tiles of {FIELD_TILE_SIDE} × {FIELD_TILE_SIDE} cells, {label}: {time.perf_counter() - t0:.1f} s")
    nv, nw = (verts >= 0).sum(-1), (walls >= 0).sum(-1)
    used = nv > 0
    R, E = t.num_reflex, t.edges.shape[0]
    print(f"  {verts.shape[0]} × {verts.shape[1]} tiles: vertices L = {verts.shape[2]} (99th percentile {np.percentile(nv[used], 99):.0f}, "
          f"median {np.median(nv[used]):.0f}), walls O = {walls.shape[2]} (99th percentile {np.percentile(nw[used], 99):.0f}, "
          f"median {np.median(nw[used]):.0f}): L·O = {verts.shape[2] * walls.shape[2]} tests a sweep against R·E = {R * E}")
    tiled = dev._replace(field_tile_reflex=jnp.asarray(verts), field_tile_walls=jnp.asarray(walls))
    E0, _ = random_starts(g, 4096, np.random.default_rng(0))
    xs = jnp.asarray(E0, dev.edges.dtype)
    sweep = jax.jit(jax.vmap(lambda p, tt: G.reflex_direct(p, tt, tol), in_axes=(0, None)))
    same = np.array_equal(np.asarray(sweep(xs, tiled)), np.asarray(sweep(xs, dev)))
    times = {"plain": [], "tiled": []}
    for _ in range(7):  # alternating, medians
        for label, tt in (("plain", dev), ("tiled", tiled)):
            t0 = time.perf_counter()
            jax.block_until_ready(sweep(xs, tt))
            times[label].append(time.perf_counter() - t0)
    plain, tile = (1e6 * np.median(times[k]) / len(xs) for k in ("plain", "tiled"))
    print(f"  the sweep of 4096 random points: plain {plain:.2f} µs a point, from the tiles {tile:.2f} ({tile / plain:.2f}); "
          f"the same answers: {same}")


def field_breakdown(name: str) -> None:
    import collections

    import jax

    from pe_jax import fields as F
    from pe_jax import visibility as VIS

    _, t, tol = _tensors(name)
    spent = collections.Counter()

    def timed(mod, fn):
        real = getattr(mod, fn)

        def call(*a, **k):
            t0 = time.perf_counter()
            out = jax.block_until_ready(real(*a, **k))
            spent[fn] += time.perf_counter() - t0
            return out
        setattr(mod, fn, call)

    for fn in ("_frames_of", "_dense_tests", "_flat_tests", "_flat_blocks", "visible"):
        timed(VIS, fn)
    for fn in ("_queries_chunk", "_values_chunk_from", "_guard_queries_chunk", "_guard_chunk_from"):
        timed(F, fn)
    k = int(np.asarray(t.field_node_inside).sum())
    for field, build in (("distance field", lambda: F.with_field(t, tol)), ("guard field", lambda: F.guard_field(t, tol))):
        spent.clear()
        cpu0, t0 = time.process_time(), time.perf_counter()
        jax.block_until_ready(build())
        wall = time.perf_counter() - t0
        tests = spent["_frames_of"] + spent["_dense_tests"] + spent["_flat_tests"]
        numpy_part = spent["visible"] - tests - spent["_flat_blocks"]
        queries = spent["_queries_chunk"] + spent["_guard_queries_chunk"]
        values = spent["_values_chunk_from"] + spent["_guard_chunk_from"]
        rest = wall - queries - spent["visible"] - values
        print(f"{name}, {field} on {k:,} nodes: {wall:.1f} s (CPU / wall {(time.process_time() - cpu0) / wall:.2f}): "
              f"queries {queries:.1f}, visibility {spent['visible']:.1f} (tile tests {tests:.1f}: frames {spent['_frames_of']:.1f}, "
              f"coarsest {spent['_dense_tests']:.1f}, finer {spent['_flat_tests']:.1f}; node tests {spent['_flat_blocks']:.1f}; NumPy {numpy_part:.1f}), "
              f"values {values:.1f}" + (f", the rest {rest:.1f}" if rest >= 0 else f" (summed over the {F.CHUNKS_IN_FLIGHT} chunks in flight)"), flush=True)


def compiles(name: str) -> None:
    import re
    import tempfile

    with tempfile.TemporaryDirectory() as cache, tempfile.TemporaryDirectory() as out:
        env = {**os.environ, "PE_JAX_CACHE": cache, "JAX_LOG_COMPILES": "1"}
        cmd = [sys.executable, "-m", "pe_jax_cli", "simulate", name, "--vp", "1.5", "--ve", "1", "--guard", "eq31",
               "--n", "16", "--steps", "1", "-o", os.path.join(out, "run")]
        t0 = time.perf_counter()
        log = subprocess.run(cmd, capture_output=True, text=True, env=env, check=True).stderr
        wall = time.perf_counter() - t0
    count, secs = {}, {}
    for fn, s in re.findall(r"Finished XLA compilation of jit\((\w+)\) in ([\d.]+) sec", log):
        count[fn] = count.get(fn, 0) + 1
        secs[fn] = secs.get(fn, 0.0) + float(s)
    lowering = sum(float(s) for s in re.findall(r"Finished (?:tracing|jaxpr to MLIR module conversion)\S* .*? in ([\d.]+) sec", log))
    top = sorted(secs, key=secs.get, reverse=True)[:8]
    print(f"{name}, a user's first guarded run: {wall:.1f} s; {sum(count.values())} programs compiled, XLA {sum(secs.values()):.1f} s, "
          f"tracing and lowering {lowering:.1f} s; " + ", ".join(f"{fn} {count[fn]} × {secs[fn]:.1f} s" for fn in top))


_STAGES = """
import resource, sys, tempfile, time, os
os.environ["PE_JAX_CACHE"] = tempfile.mkdtemp()
import pe_jax
import jax
from pe_jax.simulate import map_tensors, with_field, with_guard_field
from precompute.build import build_geometry
from sims.maps import resolve_map

def usage():
    r = resource.getrusage(resource.RUSAGE_SELF)
    return time.perf_counter(), r.ru_utime, r.ru_stime, r.ru_minflt
last = usage()
def mark(stage):
    global last
    now = usage()
    wall, user, system, faults = (a - b for a, b in zip(now, last))
    print(f"  {stage:18s} wall {wall:6.1f} s, user {user:6.1f} s, system {system:5.1f} s, {faults / 1e6:5.2f} M faults", flush=True)
    last = usage()
geom = build_geometry(resolve_map(sys.argv[1])); mark("geometry")
t, _ = map_tensors(geom, 1.5, 1.0); mark("Ω and tensors")
t = with_field(geom, t); mark("distance field")
t = with_guard_field(geom, t); mark("guard field")
"""


def malloc_stages(name: str) -> None:
    for _ in range(2):
        for label, env in (("pe_jax's malloc options", {}), ("glibc's defaults", {"PE_JAX_NO_MALLOC_DEFAULTS": "1"})):
            base = {k: v for k, v in os.environ.items() if k != "PE_JAX_NO_MALLOC_DEFAULTS"}
            print(f"{name}, {label}:", flush=True)
            subprocess.run([sys.executable, "-c", _STAGES, name], env={**base, **env}, check=True)


def tensor_files(name: str) -> None:
    import json
    import tempfile

    from pe_jax.simulate import with_field
    from precompute import maptensors as M

    g, t, _ = _tensors(name)
    t = with_field(g, t)
    meta = {"map": name}

    def numpy_savez(path):
        with open(path, "wb") as fh:
            np.savez_compressed(fh, __metadata__=np.frombuffer(json.dumps({"format_version": M.FORMAT_VERSION, **meta}).encode(),
                                                               dtype=np.uint8), **t._asdict())

    with tempfile.TemporaryDirectory() as tmp:
        for _ in range(2):
            for label, save in (("np.savez_compressed", numpy_savez), (f"save_tensors (zlib level {M.TENSOR_ZIP_LEVEL})",
                                                                          lambda p: M.save_tensors(p, t, meta))):
                path = os.path.join(tmp, "t.npz")
                t0 = time.perf_counter()
                save(path)
                t1 = time.perf_counter()
                back, _ = M.load_tensors(path)
                t2 = time.perf_counter()
                same = all(np.array_equal(a, b) for a, b in zip(t, back))
                print(f"{name}, {label}: write {t1 - t0:.2f} s, {os.path.getsize(path) / 1e6:.1f} MB, "
                      f"load {t2 - t1:.2f} s, the same arrays: {same}", flush=True)


SUBCOMMANDS = {"blocks": blocks, "groups": groups, "omega-peak": omega_peak, "tensors-peak": tensors_peak, "cached-omega": cached_omega, "mvg": mvg,
               "threads": threads, "guard-build": guard_build, "guard-peak": guard_peak, "guard-sub-batches": guard_sub_batches,
               "frame-widths": frame_widths, "field-parts": field_parts, "visible": visible,
               "field-breakdown": field_breakdown, "compiles": compiles, "reflex-tiles": reflex_tiles,
               "malloc-stages": malloc_stages, "save-tensors": tensor_files}


def main() -> None:
    if len(sys.argv) < 3 or (sys.argv[1] not in SUBCOMMANDS and sys.argv[1] != "first-builds"):
        sys.exit(__doc__)
    what, names = sys.argv[1], sys.argv[2:]
    if what == "first-builds":
        first_builds(names)
    else:
        for name in names:
            SUBCOMMANDS[what](name)


if __name__ == "__main__":
    main()
