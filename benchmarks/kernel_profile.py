"""Where one adversary-vs-S-set step spends its time: each piece of the kernel step, jitted and
vmapped over a batch on its own, in µs per trajectory (median of 3 after compilation).

    .venv/bin/python benchmarks/kernel_profile.py [MAP] [--n 4096] [--fusions K] [--sub-batches M ...]

Prefix ``taskset -c 0`` to measure one core (XLA's CPU backend otherwise uses all of them).

The pieces overlap (the step contains the others); compare them with the whole step in the same run.
Then XLA's cost analysis of the compiled step (flops and bytes per trajectory, and the rate the
measured step time implies) and, with ``--fusions K``, the K fusions that took longest in a profiler
trace of the step (their output shapes say which part of the step they are).
"""

from __future__ import annotations

import argparse
import collections
import glob
import gzip
import json
import re
import tempfile
import time

import pe_jax  # noqa: F401  (sets the XLA flags before JAX starts)

import jax
import jax.numpy as jnp
import numpy as np

import pe_jax.kernel as K
from pe_jax.simulate import cached_tensors, kernel_setup
from pe_jax.spec import RunSpec
from precompute.starts import random_starts
from precompute.build import build_geometry
from sims.maps import resolve_map


def _in_sub_batches(step, m: int):
    """vmap of ``step`` over sub-batches of m trajectories, one after the other (lax.map)."""

    def run(s):
        n = s.E.shape[0]
        if n % m:
            raise SystemExit(f"--sub-batches {m} must divide --n {n}")
        parts = jax.tree_util.tree_map(lambda x: x.reshape(n // m, m, *x.shape[1:]), s)
        out = jax.lax.map(jax.vmap(step), parts)
        return jax.tree_util.tree_map(lambda x: x.reshape(n, *x.shape[2:]), out)

    return run


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("map", nargs="?", default="office58")
    ap.add_argument("--n", type=int, default=4096)
    ap.add_argument("--fusions", type=int, default=0, metavar="K", help="list the K slowest fusions of the step")
    ap.add_argument("--sub-batches", type=int, nargs="*", default=[], metavar="M",
                    help="also time the whole step run as lax.map over sub-batches of M trajectories (cache fit)")
    ap.add_argument("--evader", default="adversary", help="the evader policy of the whole step (default adversary)")
    ap.add_argument("--guard", default="none", choices=("none", "eq31"), help="the S set judged by (default none)")
    ap.add_argument("--vp", type=float, default=1.1, help="pursuer speed (evader 1; default 1.1)")
    args = ap.parse_args()
    geom = build_geometry(resolve_map(args.map))
    tensors, _ = cached_tensors(geom, args.vp, 1.0)
    spec = RunSpec(vp=args.vp, ve=1.0, dt=0.05, steps=1, n=args.n, seed=0, evader=args.evader, guard=args.guard)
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
        **{f"whole step, lax.map over {m}s": (_in_sub_batches(lambda s: K.step(cfg, prm, t, s, 0.0, 0.0, 1), m), (s0,))
           for m in args.sub_batches},
        "adversary move": (jax.vmap(lambda s, c: K.adversary_step(cfg, prm, t, s, c)), (s0, ctx)),
        f"judge {O} options": (jax.vmap(lambda s, c: K.judge_many(cfg, prm, t, c, options(s))), (s0, ctx)),
        "dashes (with the visibility sweep)": (jax.vmap(dashes), (s0, ctx)),
        "visibility sweep E → reflex": (jax.vmap(lambda s: K._reflex_direct_from(s.E, t, prm.tol)), (s0,)),
        "pursuer context (candidates)": (jax.vmap(lambda p: K.reply_context(cfg, prm, t, p)), (s0.P,)),
        "most urgent threat": (jax.vmap(lambda s: K.most_urgent(cfg, prm, t, s.E, s.P)), (s0,)),
    }
    print(f"{args.map}, batch {args.n}, {cfg.n_headings} pursuer headings, {cfg.evader_headings} adversary "
          f"headings, {cfg.max_threats} threat slots ({jax.devices()[0].device_kind})")
    medians = {}
    for name, (fn, xs) in pieces.items():
        f = jax.jit(fn)
        jax.block_until_ready(f(*xs))
        runs = []
        for _ in range(3):
            t0 = time.perf_counter()
            jax.block_until_ready(f(*xs))
            runs.append(time.perf_counter() - t0)
        medians[name] = np.median(runs) / args.n
        print(f"  {name:38s} {medians[name] * 1e6:8.2f} µs per trajectory")

    step_fn, step_args = pieces["whole step"]
    compiled = jax.jit(step_fn).lower(*step_args).compile()
    cost = compiled.cost_analysis()
    cost = cost[0] if isinstance(cost, list) else cost
    flops, moved = cost.get("flops", 0.0) / args.n, cost.get("bytes accessed", 0.0) / args.n
    per_s = 1 / medians["whole step"]
    print(f"XLA cost of one step: {flops / 1e3:.0f} kflop and {moved / 1e3:.0f} kB per trajectory; at "
          f"{per_s:,.0f} steps/s that is {flops * per_s / 1e9:.1f} GFLOP/s and {moved * per_s / 1e9:.1f} GB/s")
    if args.fusions:
        step_jit = jax.jit(step_fn)
        jax.block_until_ready(step_jit(*step_args))
        with tempfile.TemporaryDirectory() as trace_dir:
            with jax.profiler.trace(trace_dir, create_perfetto_trace=True):
                jax.block_until_ready(step_jit(*step_args))
            (path,) = glob.glob(f"{trace_dir}/**/perfetto_trace.json.gz", recursive=True)
            events = json.load(gzip.open(path))["traceEvents"]
        shapes = {}
        for line in compiled.as_text().splitlines():  # "%name = f32[4096,53,33]{2,1,0} fusion(...)"
            name, eq, rest = line.strip().partition(" = ")
            if eq and " fusion(" in rest:
                shapes[name.lstrip("%")] = re.sub(r"\{[^}]*\}", "", rest.split(" fusion(")[0])
        spent = collections.Counter()
        for e in events:
            if e.get("ph") == "X" and e["name"] in shapes:
                spent[e["name"]] += e.get("dur", 0)
        print("slowest fusions of the step (µs per trajectory, output shape):")
        for name, us in spent.most_common(args.fusions):
            print(f"  {name:34s} {us / args.n:8.2f}  {shapes[name]}")


if __name__ == "__main__":
    main()
