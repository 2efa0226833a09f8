"""What compiling one kernel costs: tracing and lowering, XLA's compile, and the size of the
optimised program, for trace strides and XLA flags side by side (median of ``--repeats``, each
configuration in a fresh process with no compile cache, so that every run compiles from scratch).

    .venv/bin/python benchmarks/compile_costs.py [MAP] [--evader E] [--pursuer P] [--steps T]
        [--n B] [--strides K ...] [--xla-flags FLAGS ...] [--repeats R] [--x64]
        [--geodesic exact|field] [--guard none|eq31]

Compilation is most of ``make test`` (each test compiles its own kernels) and the first seconds of
every ``pe-jax simulate``. The kernel is two programs (pe_jax.kernel.simulate_batch): the start's
accounting, which every evader, pursuer, horizon and stride on a map shares, and the rollout; both
are measured, and the rollout's numbers are printed apart. Examples: the trace stride's copy of the step,
``compile_costs.py spike --evader waypoints --pursuer static --steps 60 --strides 0 6 7``; LLVM's
optimisation level (the test suite compiles at -O1: tests/xla_flags.py),
``compile_costs.py zigzag4 --evader adversary --x64 --xla-flags '' --xla-flags=--xla_backend_optimization_level=0``.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile

CHILD = r"""
import json, sys, time
case = json.loads(sys.argv[1])
import pe_jax  # noqa: F401  (the XLA defaults, before JAX starts)
import jax
jax.config.update("jax_enable_x64", case["x64"])
import numpy as np
import pe_jax.kernel as K
from pe_jax.simulate import cached_tensors, with_guard_field
from pe_jax.spec import RunSpec
from precompute.build import build_geometry
from precompute.starts import random_starts
from sims.maps import resolve_map

geom = build_geometry(resolve_map(case["map"]))
inner = geom.spec.polygon.representative_point().coords[0]  # the waypoints' values do not change the program
spec = RunSpec(vp=1.2, ve=1.0, dt=0.05, n=case["n"], steps=case["steps"], trace_stride=case["stride"],
               evader=case["evader"], pursuer=case["pursuer"], geodesic=case["geodesic"], guard=case["guard"],
               waypoints=(inner,) * 2 if case["evader"] == "waypoints" else ())
t, _ = cached_tensors(geom, spec.vp, spec.ve, field=spec.geodesic == "field")
if spec.guard == "eq31" and spec.geodesic == "field":
    t = with_guard_field(geom, t)
dtype = np.float64 if case["x64"] else np.float32
prm = spec.kernel_params(geom.spec.tol.scale, dtype)
cfg = spec.kernel_config(t, prm)
E0, P0 = random_starts(geom, case["n"], np.random.default_rng(0))
s0 = K.initial_state(E0.astype(dtype), P0.astype(dtype), np.zeros(case["n"], dtype))
keys = jax.random.split(jax.random.key(0), case["n"])
# the kernel's two programs (pe_jax.kernel.simulate_batch): the start's accounting, shared by every
# configuration with the same start_config, then the rollout (a started state has s0's shapes)
out = {}
for name, fn, args in (("start", K._start_program, (K.start_config(cfg), prm, t, s0)),
                       ("rollout", K.rollout_batch, (cfg, prm, t, s0, keys))):
    t0 = time.perf_counter()
    lowered = fn.trace(*args).lower()
    t1 = time.perf_counter()
    compiled = lowered.compile()
    t2 = time.perf_counter()
    out.update({f"{name}_trace_lower_s": t1 - t0, f"{name}_compile_s": t2 - t1,
                f"{name}_hlo_instructions": sum(" = " in line for line in compiled.as_text().splitlines())})
for k in ("trace_lower_s", "compile_s", "hlo_instructions"):
    out[k] = out["start_" + k] + out["rollout_" + k]
print(json.dumps(out))
"""


def measure(case: dict, flags: str, repeats: int) -> dict:
    runs = []
    for _ in range(repeats):
        with tempfile.TemporaryDirectory() as cache:
            env = {**os.environ, "XLA_FLAGS": flags, "JAX_COMPILATION_CACHE_DIR": cache, "PE_JAX_CACHE": cache}
            done = subprocess.run([sys.executable, "-c", CHILD, json.dumps(case)], capture_output=True, text=True,
                                  env=env, check=False)
            if done.returncode:
                sys.exit(done.stderr[-3000:])
            runs.append(json.loads(done.stdout.strip().splitlines()[-1]))
    return {k: statistics.median(r[k] for r in runs) for k in runs[0]}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("map", nargs="?", default="spike")
    ap.add_argument("--evader", default="random_walk")
    ap.add_argument("--pursuer", default="s_set")
    ap.add_argument("--steps", type=int, default=60)
    ap.add_argument("--n", type=int, default=128)
    ap.add_argument("--strides", type=int, nargs="*", default=[0], metavar="K", help="trace strides (0: no trace)")
    ap.add_argument("--xla-flags", action="append", default=None, metavar="FLAGS",
                    help="XLA_FLAGS to compare (repeatable; default: the environment's)")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--x64", action="store_true", help="float64, as the agreement tests run")
    ap.add_argument("--geodesic", choices=("exact", "field"), default="exact")
    ap.add_argument("--guard", choices=("none", "eq31"), default="none")
    args = ap.parse_args()
    rows = []
    for flags in args.xla_flags or [os.environ.get("XLA_FLAGS", "")]:
        for stride in args.strides:
            case = dict(map=args.map, evader=args.evader, pursuer=args.pursuer, steps=args.steps, n=args.n,
                        stride=stride, x64=args.x64, geodesic=args.geodesic, guard=args.guard)
            row = {**case, "xla_flags": flags, **measure(case, flags, args.repeats)}
            rows.append(row)
            print(f"stride {stride:3d}  XLA_FLAGS={flags!r:45s} trace+lower {row['trace_lower_s']:5.1f} s  "
                  f"compile {row['compile_s']:5.1f} s  {row['hlo_instructions']:6.0f} HLO instructions (the "
                  f"rollout's: {row['rollout_trace_lower_s']:.1f} s, {row['rollout_compile_s']:.1f} s, "
                  f"{row['rollout_hlo_instructions']:.0f})", flush=True)
    print(json.dumps(rows))


if __name__ == "__main__":
    main()
