"""What one chunk of each field costs, and the exact start guard (the numbers in the README's "Scale").

    .venv/bin/python benchmarks/precompute_costs.py office128 [--guard-chunk 1024] [--field-chunk 2048]
        [--sample 8192] [--starts 512]

For a bundled map, float32: the plain fields (every segment test against every wall,
``culled=False``): the compiled guard-field chunk's and distance-field chunk's temporary memory
(XLA's ``memory_analysis()``) and their time per node (the best of 2 runs after compiling, on the
map's first field nodes); the fields as they are built (``culled=True``: pe_jax.visibility's tiles,
the MVG's blocks) on a seeded sample of whole coarsest tiles, the second of two builds, with the
ratio to the plain chunk's time per node; and the exact eq. 3.1 guard at t = 0
(``kernel.exact_guard_slack``, what ``start_guarded`` costs) per start over random starts. The
geometry, Ω at Vp/Ve = 1.5 and tensors are built first (office256: about 75 s).
"""

from __future__ import annotations

import argparse
import time

import numpy as np


def best_of(f, *args, repeats: int = 2) -> float:
    """Seconds of the fastest of ``repeats`` calls after a first (compiling) one."""
    import jax

    jax.block_until_ready(f(*args))
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(f(*args))
        times.append(time.perf_counter() - t0)
    return min(times)


def tile_sample(t, nodes: int, rng) -> np.ndarray:
    """A field_node_inside mask (GX, GY) of the nodes of randomly chosen whole coarsest tiles
    (pe_jax.fields.coarse_tiles), about ``nodes`` of them."""
    from pe_jax.fields import coarse_tiles, field_nodes

    _, rows = field_nodes(t)
    tile = coarse_tiles(rows, t)
    ids, counts = np.unique(tile, return_counts=True)
    pick = rng.permutation(len(ids))
    chosen = ids[pick[: np.searchsorted(np.cumsum(counts[pick]), nodes) + 1]]
    mask = np.zeros(np.asarray(t.field_node_inside).size, dtype=bool)
    mask[rows[np.isin(tile, chosen)]] = True
    return mask.reshape(np.asarray(t.field_node_inside).shape)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("map")
    ap.add_argument("--guard-chunk", type=int, default=1024, help="nodes per guard-field chunk (fields.guard_field's)")
    ap.add_argument("--field-chunk", type=int, default=2048, help="nodes per distance-field chunk (fields.with_field's)")
    ap.add_argument("--sample", type=int, default=8192, help="nodes (in whole tiles) of the culled builds")
    ap.add_argument("--starts", type=int, default=512)
    args = ap.parse_args()

    import pe_jax  # noqa: F401  (XLA flags before JAX)

    import jax
    import jax.numpy as jnp

    import pe_jax.kernel as K
    from pe_jax import fields
    from pe_jax import tensors as PT
    from pe_jax.simulate import kernel_setup
    from pe_jax.spec import RunSpec
    from precompute.build import build_geometry
    from precompute.omega import compute_omega
    from precompute.starts import random_starts
    from precompute.tensors import build_tensors
    from precompute.tolerances import kernel_tolerance
    from sims.maps import resolve_map

    spec = resolve_map(args.map)
    geom = build_geometry(spec)
    t = build_tensors(geom, compute_omega(geom, 1.5))
    dev = PT.to_device(t)
    tol = jnp.asarray(kernel_tolerance(spec.tol.scale, x64=False), dev.edges.dtype)
    nodes, _ = fields.field_nodes(t)
    print(f"{args.map}: R {t.num_reflex}, N {t.num_regions}, {len(nodes)} field nodes")
    plain = {}
    for name, fn, chunk in (("guard field", fields._guard_chunk, args.guard_chunk),
                            ("distance field", fields._values_chunk, args.field_chunk)):
        xs = jnp.asarray(nodes[:chunk], dev.edges.dtype)
        compiled = fn.lower(xs, dev, tol).compile()
        temp = compiled.memory_analysis().temp_size_in_bytes
        s = best_of(compiled, xs, dev, tol)
        plain[name] = s / len(xs)
        print(f"  {name}, plain, chunk of {len(xs)} nodes: temp {temp / 1e6:,.0f} MB, {s:.2f} s, {1e3 * s / len(xs):.2f} ms a node, "
              f"so ~{s / len(xs) * len(nodes):.0f} s for the field")
    part = t._replace(field_node_inside=tile_sample(t, args.sample, np.random.default_rng(0)))
    k = int(part.field_node_inside.sum())
    tol_f = float(tol)
    for name, build in (("guard field", fields.guard_field), ("distance field", fields.with_field)):
        build(part, tol_f)  # compiles
        t0 = time.perf_counter()
        jax.block_until_ready(jax.tree_util.tree_leaves(build(part, tol_f)))
        s = time.perf_counter() - t0
        print(f"  {name}, culled, {k} nodes in whole tiles: {s:.2f} s, {1e3 * s / k:.3f} ms a node "
              f"({plain[name] * k / s:.1f}x the plain), so ~{s / k * len(nodes):.0f} s for the field")
    run = RunSpec(vp=1.5, ve=1.0, steps=1, n=args.starts, guard="eq31", geodesic="exact")
    kt, _, prm, dtype = kernel_setup(geom, t, run)
    E0, P0 = random_starts(geom, args.starts, np.random.default_rng(0))
    guard = jax.jit(jax.vmap(lambda e, p: K.exact_guard_slack(prm, kt, e, p)))
    s = best_of(guard, jnp.asarray(E0, dtype), jnp.asarray(P0, dtype))
    print(f"  exact start guard, {args.starts} starts: {s:.2f} s, {1e3 * s / args.starts:.2f} ms a start")


if __name__ == "__main__":
    main()
