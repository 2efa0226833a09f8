"""How often the field mode's pruned guard minimum is certified exact (pe_jax.kernel.field_guard_slacks):
runs a guarded batch from random starts with traces, then judges every step's pair (P_t, E_{t+1})
again and counts the minima the lower bound does not certify (those the step replaced by a lower bound).

    .venv/bin/python benchmarks/guard_certification.py [MAP] [--vp 1.1] [--evader random_walk] [--n 4096] [--steps 50]
"""

from __future__ import annotations

import argparse
import dataclasses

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


#: (P_t, E_{t+1}) pairs judged at a time
CHUNK = 4096


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("map", nargs="?", default="office58")
    ap.add_argument("--vp", type=float, default=1.1, help="pursuer speed (evader 1)")
    ap.add_argument("--evader", default="random_walk")
    ap.add_argument("--n", type=int, default=4096)
    ap.add_argument("--steps", type=int, default=50)
    args = ap.parse_args()
    geom = build_geometry(resolve_map(args.map))
    tensors, _ = cached_tensors(geom, args.vp, 1.0)
    spec = RunSpec(vp=args.vp, ve=1.0, dt=0.05, steps=args.steps, n=args.n, seed=0, evader=args.evader,
                   guard="eq31")
    t, cfg, prm, dtype = kernel_setup(geom, tensors, spec)
    E0, P0 = random_starts(geom, args.n, np.random.default_rng(0))
    s0 = K.initial_state(E0.astype(dtype), P0.astype(dtype), np.zeros(args.n, dtype))
    keys = jax.random.split(jax.random.key(0), args.n)
    _, tr = K.simulate_batch(dataclasses.replace(cfg, trace_stride=1), prm, t, s0, keys)
    E = np.concatenate([E0[:, None], np.asarray(tr.E)], axis=1).astype(dtype)  # (n, steps + 1, 2)
    P = np.concatenate([P0[:, None], np.asarray(tr.P)], axis=1).astype(dtype)

    def certified(P_t, E_next):  # the step's main judge: P_t's candidates against E_{t+1}
        ctx = K.reply_context(cfg, prm, t, P_t)
        return K.field_guard_slacks(cfg, prm, t, ctx, E_next[None])[1].all()

    # CHUNK pairs at a time: all of them at once, office128's 102,400 took 31 GB
    judge = jax.jit(lambda Ps, Es: jax.lax.map(lambda pe: certified(*pe), (Ps, Es), batch_size=CHUNK))
    ok = np.asarray(judge(jnp.asarray(P[:, :-1].reshape(-1, 2)), jnp.asarray(E[:, 1:].reshape(-1, 2))))
    ok = ok.reshape(args.n, args.steps)
    print(f"{args.map} ({t.mvg.shape[0]} regions), {args.evader} vs the guarded S set, Vp/Ve = {args.vp}, "
          f"{K.GUARD_REGIONS} regions judged: {(~ok).sum()} of {ok.size} trajectory-steps not certified; "
          f"steps of the batch with any: {(~ok).any(axis=0).sum()} of {args.steps}")


if __name__ == "__main__":
    main()
