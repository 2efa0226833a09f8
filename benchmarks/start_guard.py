"""The start's exact eq. 3.1 guard, whole (``kernel.exact_guard_slack``: N·E segment tests for E_0
and again for P_0) against the batch's way (``kernel.start_guard_slacks``: E_0's exact distances to
GUARD_REGIONS regions, the rest bounded by the guard's field), on random starts, float32, field mode.

    .venv/bin/python benchmarks/start_guard.py [MAP] [--n 4096] [--rounds 5] [--vp 1.5]

Prints how many starts the pruned guard certifies, whether the batch's slacks equal the whole
guard's bit for bit, and the ms a start of each, timed alternately after compiling (medians).
"""

from __future__ import annotations

import argparse
import time

import pe_jax  # noqa: F401  (sets the XLA flags before JAX starts)

import jax
import jax.numpy as jnp
import numpy as np

import pe_jax.kernel as K
from pe_jax.simulate import cached_tensors, kernel_setup
from pe_jax.spec import RunSpec
from precompute.build import build_geometry
from precompute.starts import random_starts
from sims.maps import resolve_map


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("map", nargs="?", default="office58")
    ap.add_argument("--n", type=int, default=4096)
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--vp", type=float, default=1.5, help="pursuer speed (evader 1)")
    args = ap.parse_args()
    geom = build_geometry(resolve_map(args.map))
    tensors, _ = cached_tensors(geom, args.vp, 1.0)
    spec = RunSpec(vp=args.vp, ve=1.0, steps=1, n=args.n, evader="random_walk", guard="eq31")
    t, cfg, prm, dtype = kernel_setup(geom, tensors, spec)
    E0, P0 = random_starts(geom, args.n, np.random.default_rng(0))
    E, P = jnp.asarray(E0.astype(dtype)), jnp.asarray(P0.astype(dtype))
    ways = {"whole": jax.jit(jax.vmap(lambda e, p: K.exact_guard_slack(prm, t, e, p))),
            "batch": jax.jit(lambda e, p: K.start_guard_slacks(cfg, prm, t, e, p))}
    whole, batch = (np.asarray(jax.block_until_ready(f(E, P))) for f in ways.values())
    certified = np.asarray(jax.jit(jax.vmap(lambda e, p: K.pruned_exact_guard_slack(prm, t, e, p)[1]))(E, P))
    ms = {name: [] for name in ways}
    for r in range(args.rounds):
        for name in (ways if r % 2 == 0 else reversed(list(ways))):
            t0 = time.perf_counter()
            jax.block_until_ready(ways[name](E, P))
            ms[name].append(1e3 * (time.perf_counter() - t0) / args.n)
    med = {name: float(np.median(v)) for name, v in ms.items()}
    print(f"{args.map} ({t.mvg.shape[0]} regions, {args.n} starts, prunes: {K.prunes_start_guard(cfg, t)}): "
          f"{int(certified.sum())} certified; batch == whole bit for bit: {np.array_equal(batch, whole)}; "
          f"ms a start, whole {med['whole']:.3f}, batch {med['batch']:.3f} (ratio {med['batch'] / med['whole']:.2f}; "
          f"rounds: whole {[round(x, 3) for x in ms['whole']]}, batch {[round(x, 3) for x in ms['batch']]})")


if __name__ == "__main__":
    main()
