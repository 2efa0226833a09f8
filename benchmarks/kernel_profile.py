"""Where one adversary-vs-S-set step spends its time: each piece of the kernel step, jitted and
vmapped over a batch on its own, in µs per trajectory (median of 3 after compilation).

    .venv/bin/python benchmarks/kernel_profile.py [MAP] [--n 4096]

The pieces overlap (the step contains the others); compare them with the whole step in the same run.
"""

from __future__ import annotations

import argparse
import time

import pe_jax  # noqa: F401  (sets the XLA flags before JAX starts)

import jax
import jax.numpy as jnp
import numpy as np

import pe_jax.kernel as K
from pe_jax.simulate import RunSpec, cached_tensors, kernel_setup, random_starts
from precompute.build import build_geometry
from sims.maps import resolve_map


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("map", nargs="?", default="office58")
    ap.add_argument("--n", type=int, default=4096)
    args = ap.parse_args()
    geom = build_geometry(resolve_map(args.map))
    tensors, _ = cached_tensors(geom, 1.1, 1.0)
    spec = RunSpec(vp=1.1, ve=1.0, dt=0.05, steps=1, n=args.n, seed=0, evader="adversary")
    t, cfg, prm, dtype = kernel_setup(geom, tensors, spec)
    E0, P0 = random_starts(geom, args.n, np.random.default_rng(0))
    s0 = K.initial_state(E0.astype(dtype), P0.astype(dtype), np.zeros(args.n, dtype))
    ctx = jax.jit(jax.vmap(lambda p: K.reply_context(cfg, prm, t, p)))(s0.P)
    O = 1 + cfg.evader_headings + cfg.max_threats

    def options(s):
        return jnp.tile(s.E[None], (O, 1)) + jnp.linspace(0, 0.01, O, dtype=s.E.dtype)[:, None]

    def dashes(s, c):
        direct, hop = K._reflex_direct_from(s.E, t, prm.tol)
        return jax.vmap(lambda v, d: K.dash(cfg, prm, t, s.E, v, d, direct, hop))(c.slots.v, c.slots.d)

    pieces = {
        "whole step": (jax.vmap(lambda s: K.step(cfg, prm, t, s, 0.0, 0.0, 1)), (s0,)),
        "adversary move": (jax.vmap(lambda s, c: K.adversary_step(cfg, prm, t, s, c)), (s0, ctx)),
        f"judge {O} options": (jax.vmap(lambda s, c: K.judge_many(cfg, prm, t, c, options(s))), (s0, ctx)),
        "dashes (with the visibility sweep)": (jax.vmap(dashes), (s0, ctx)),
        "visibility sweep E → reflex": (jax.vmap(lambda s: K._reflex_direct_from(s.E, t, prm.tol)), (s0,)),
        "pursuer context (candidates)": (jax.vmap(lambda p: K.reply_context(cfg, prm, t, p)), (s0.P,)),
        "most urgent threat": (jax.vmap(lambda s: K.most_urgent(cfg, prm, t, s.E, s.P)), (s0,)),
    }
    print(f"{args.map}, batch {args.n}, {cfg.n_headings} pursuer headings, {cfg.evader_headings} adversary "
          f"headings, {cfg.max_threats} threat slots ({jax.devices()[0].device_kind})")
    for name, (fn, xs) in pieces.items():
        f = jax.jit(fn)
        jax.block_until_ready(f(*xs))
        runs = []
        for _ in range(3):
            t0 = time.perf_counter()
            jax.block_until_ready(f(*xs))
            runs.append(time.perf_counter() - t0)
        print(f"  {name:38s} {np.median(runs) / args.n * 1e6:8.2f} µs per trajectory")


if __name__ == "__main__":
    main()
