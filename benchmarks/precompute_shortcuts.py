"""How much the precompute's shortcuts save, and where the Ω stage's memory goes (the README's "Scale").

    .venv/bin/python benchmarks/precompute_shortcuts.py blocks office256
    .venv/bin/python benchmarks/precompute_shortcuts.py groups office128
    .venv/bin/python benchmarks/precompute_shortcuts.py first-builds zigzag4 tests/data/gen_office16.geojson office58
    .venv/bin/python benchmarks/precompute_shortcuts.py omega-peak office256
    .venv/bin/python benchmarks/precompute_shortcuts.py cached-omega office128

- ``blocks``: the share of non-empty MVG_BLOCK_SIDE × MVG_BLOCK_SIDE blocks of the MVG in the Morton order of
  tensors.mvg_blocks and in the regions' own order (the blocked Prev(R) of the kernel and the guard field).
- ``groups``: the share of region pairs the MVG's group prune (precompute.graphs._groups_blocked)
  decides, and the MVG's time.
- ``first-builds``: each field built once, culled and plain (fields.with_field / guard_field with
  ``culled=True`` / ``False``), each in a fresh process with no compile cache: what a user's first
  run pays, and why fields.CULL_FROM_TESTS is where it is.
- ``omega-peak``: the peak RSS after the geometry (from the cache) and after leg_distances, the
  largest part of Ω.
- ``cached-omega``: Ω at Vp/Ve = 1.5 from the cached geometry and from a freshly built one, and the
  segment tests (shapely ``covers``) against each one's grown W, one thread: an unpickled geometry
  was 3× slower until precompute.geodesic.Geodesic prepared it again.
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


def cached_omega(name: str) -> None:
    import shapely

    from precompute import geometry as PG
    from precompute.build import build_geometry, cached_geometry
    from precompute.omega import compute_omega
    from sims.maps import resolve_map

    PG.THREADED_FROM = 10**12  # one thread: the preparation alone
    spec = resolve_map(name)
    for how, load in (("cached", cached_geometry), ("built", build_geometry)):
        geom = load(spec)
        t0 = time.perf_counter()
        compute_omega(geom, 1.5)
        t1 = time.perf_counter()
        rng = np.random.default_rng(0)
        lo, hi = np.array(spec.polygon.bounds[:2]), np.array(spec.polygon.bounds[2:])
        shapely.covers(geom.geodesic.grown, shapely.linestrings(np.stack([rng.uniform(lo, hi, (100_000, 2)),
                                                                          rng.uniform(lo, hi, (100_000, 2))], axis=1)))
        print(f"{name}, {how} geometry: Ω {t1 - t0:.2f} s, covers of 100,000 segments {time.perf_counter() - t1:.2f} s")


def main() -> None:
    if len(sys.argv) < 3 or sys.argv[1] not in ("blocks", "groups", "first-builds", "omega-peak", "cached-omega"):
        sys.exit(__doc__)
    what, names = sys.argv[1], sys.argv[2:]
    if what == "first-builds":
        first_builds(names)
    else:
        for name in names:
            {"blocks": blocks, "groups": groups, "omega-peak": omega_peak, "cached-omega": cached_omega}[what](name)


if __name__ == "__main__":
    main()
