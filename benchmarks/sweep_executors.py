"""One sweep, two executors: ``--executor local`` against ``--executor dask --workers 2`` (issue 6).

    python benchmarks/sweep_executors.py [--repeats 3] [--sharded] [--json out/bench/sweep_executors.json]

The sweep: spike, random_walk vs s_set, 8 ratios (Vp/Ve 1.0, 1.2, …, 2.4) × 8192 trajectories ×
100 steps, chunks of 4096 trajectories (16 chunk tasks and 8 tensors tasks on Dask). The tensors are
built once before any timing, in a fresh cache directory, so both executors load them from the cache.
Each repeat runs the local sweep, then the Dask sweep (which starts and closes its LocalCluster: that
is part of its wall time, as it is for a user), and asserts that every per-trajectory table and
summary.csv are identical to the first local run's.

Reported (medians over repeats):

- ``wall_s``: the whole :func:`sims.sweep.run_sweep` call (geometry, cluster start and stop, compiles,
  simulation, writing); ``points_s``: the part spent computing points (the executor's loop);
- ``task_s``: simulation seconds summed over the tasks (measured inside each task, compiles included);
- ``speedup``: local wall / Dask wall;
- ``overhead_per_task_s`` = (workers · Dask points_s − Dask task_s) / chunk tasks: worker time not
  spent simulating (scheduling, moving arguments and results, loading tensors, idle workers at the
  end), per chunk task;
- with ``--sharded``, a third row: the local executor in a fresh process that sees ``--workers`` CPU
  devices (``XLA_FLAGS=--xla_force_host_platform_device_count=N``), each batch sharded over them
  (wall time includes that process' start and JAX import); the other rows run one CPU device a
  process (pe_jax's default would be one per core, sharded where the tensors are small);
- ``noop_task_s``: the wall time per task of 64 tasks that do nothing but return a chunk-sized result
  (14 columns × 4096 rows), on a warm two-worker cluster: Dask's own cost per task.

pe-jax is imported from a copy of pe_jax/, precompute/ and sims/ made at the start (``--no-snapshot``:
from the working tree), so that an edit during the run cannot change the code under measurement (the
Dask executor refuses workers whose pe-jax source differs from the driver's). These machines are
shared and noisy: the load average before and after is recorded; compare medians of one run, not
numbers across runs.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

MAP, PAIR = "spike", ("random_walk", "s_set")
RATIOS = [1.0, 1.2, 1.4, 1.6, 1.8, 2.0, 2.2, 2.4]


def _noop(rows: int, i: int) -> dict:
    return {"columns": {f"c{k}": np.full(rows, i, dtype=np.float64) for k in range(14)}, "seconds": 0.0}


def noop_task_seconds(workers: int, rows: int, tasks: int = 64) -> float:
    from distributed import wait

    from sims.sweep.executors import DaskExecutor

    with DaskExecutor(workers=workers) as ex:
        c = ex.client
        wait(c.map(_noop, [rows] * workers, range(workers), pure=False))  # warm: workers up, function known
        t0 = time.perf_counter()
        futs = c.map(_noop, [rows] * tasks, range(tasks), pure=False)
        for f in futs:
            f.result()
        return (time.perf_counter() - t0) / tasks


def snapshot(work: Path) -> Path:
    """Copy pe_jax/, precompute/ and sims/ into ``work`` and import them from there — this process,
    the Dask workers (spawned: they get this sys.path) and the sharded subprocess (PYTHONPATH) — so
    that an edit of the working tree during the benchmark cannot change what is measured."""
    root = Path(__file__).resolve().parents[1]
    src = work / "src"
    for pkg in ("pe_jax", "precompute", "sims"):
        shutil.copytree(root / pkg, src / pkg, ignore=shutil.ignore_patterns("__pycache__"))
    sys.path.insert(0, str(src))
    os.environ["PYTHONPATH"] = os.pathsep.join(p for p in (str(src), os.environ.get("PYTHONPATH")) if p)
    return src


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("-n", type=int, default=8192)
    ap.add_argument("--steps", type=int, default=100)
    ap.add_argument("--chunk", type=int, default=4096)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--json", default="out/bench/sweep_executors.json")
    ap.add_argument("--no-snapshot", dest="snapshot", action="store_false",
                    help="import pe-jax from the working tree (default: from a copy made at the start)")
    ap.add_argument("--sharded", action="store_true",
                    help="also the local executor in a process with --workers CPU devices (XLA_FLAGS), "
                         "each batch sharded over them")
    args = ap.parse_args()

    work = Path(tempfile.mkdtemp(prefix="pe-jax-bench-sweep-"))
    os.environ["PE_JAX_CACHE"] = str(work / "cache")  # before pe_jax reads it; the workers inherit it
    src = snapshot(work) if args.snapshot else None
    import pe_jax  # (from the snapshot; imports no JAX)

    # the local and Dask rows on one CPU device a process (pe_jax would make one per core and shard);
    # the sharded row sets its own count. Before JAX starts; the workers inherit it.
    os.environ["XLA_FLAGS"] = pe_jax.with_host_devices(os.environ.get("XLA_FLAGS", ""), 1)
    import jax

    from pe_jax.simulate import cached_tensors
    from sims.sweep import load_geometry, run_sweep, sweep_differences
    from sims.sweep.executors import source_fingerprint

    assert src is None or Path(pe_jax.__file__).resolve().is_relative_to(src.resolve()), pe_jax.__file__

    load_before = os.getloadavg()
    geom = load_geometry(MAP)
    t0 = time.perf_counter()
    for r in RATIOS:
        cached_tensors(geom, r, 1.0)
    tensors_s = time.perf_counter() - t0

    def sweep(kind: str, k: int) -> dict:
        out = work / f"{kind}-{k}"
        t0 = time.perf_counter()
        if kind == "sharded":  # a fresh process with N CPU devices: JAX fixes its devices when it starts
            code = (f"from sims.sweep import run_sweep\nrun_sweep({MAP!r}, {RATIOS!r}, [{PAIR!r}], {args.n}, "
                    f"{args.steps}, {str(out)!r}, chunk={args.chunk}, progress=False, plots=False)")
            env = {**os.environ, "XLA_FLAGS": pe_jax.with_host_devices(os.environ["XLA_FLAGS"], args.workers)}
            subprocess.run([sys.executable, "-c", code], env=env, check=True)
        else:
            extra = {"executor": "dask", "workers": args.workers} if kind == "dask" else {}
            run_sweep(MAP, RATIOS, [PAIR], args.n, args.steps, out, chunk=args.chunk, progress=False,
                      plots=False, **extra)
        wall = time.perf_counter() - t0
        m = json.loads((out / "manifest.json").read_text())
        inv = m["invocations"][-1]
        task_s = sum(p["wall_s"] for p in m["points"].values())
        print(f"{kind} #{k}: wall {wall:.1f} s, points {inv['points_s']:.1f} s, task time {task_s:.1f} s",
              file=sys.stderr, flush=True)
        return {"wall_s": wall, "points_s": inv["points_s"], "task_s": task_s, "out": out,
                "tasks": inv["executor"].get("tasks")}

    kinds = ("local", "dask") + (("sharded",) if args.sharded else ())
    runs = {kind: [] for kind in kinds}
    identical = True
    for k in range(args.repeats):
        for kind in kinds:
            runs[kind].append(sweep(kind, k))
            identical &= not sweep_differences(runs["local"][0]["out"], runs[kind][k]["out"])
    assert identical, "the Dask tables differ from the local ones"
    chunk_tasks = len(RATIOS) * -(-args.n // args.chunk)
    med = {kind: {key: statistics.median(r[key] for r in rs) for key in ("wall_s", "points_s", "task_s")}
           for kind, rs in runs.items()}
    d = med["dask"]
    overhead = (args.workers * d["points_s"] - d["task_s"]) / chunk_tasks
    noop = noop_task_seconds(args.workers, args.chunk)
    report = {
        "sweep": {"map": MAP, "pair": list(PAIR), "ratios": RATIOS, "n": args.n, "steps": args.steps,
                  "chunk": args.chunk, "chunk_tasks": chunk_tasks, "tensors_tasks": len(RATIOS)},
        "workers": args.workers, "repeats": args.repeats, "median": med,
        "runs": {kind: [{k: v for k, v in r.items() if k != "out"} for r in rs] for kind, rs in runs.items()},
        "speedup": med["local"]["wall_s"] / d["wall_s"],
        "sharded_speedup": med["local"]["wall_s"] / med["sharded"]["wall_s"] if args.sharded else None,
        "points_speedup": med["local"]["points_s"] / d["points_s"],
        "overhead_per_task_s": overhead, "noop_task_s": noop, "tables_identical": identical,
        "tensors_prebuilt_s": tensors_s, "load_before": load_before, "load_after": os.getloadavg(),
        "cpus": os.cpu_count(), "python": platform.python_version(), "jax": jax.__version__,
        "pe_jax": pe_jax.__version__, "source": source_fingerprint(), "snapshot": args.snapshot,
        "backend": jax.default_backend(),
    }
    print("| executor | wall s | points s | task s (sum) |")
    print("|---|---|---|---|")
    labels = {"local": "local", "dask": f"dask, {args.workers} workers",
              "sharded": f"local, {args.workers} CPU devices (sharded)"}
    for kind in kinds:
        m = med[kind]
        print(f"| {labels[kind]} | {m['wall_s']:.1f} | {m['points_s']:.1f} | {m['task_s']:.1f} |")
    print(f"\nspeedup (local wall / dask wall) {report['speedup']:.2f}; points only {report['points_speedup']:.2f}; "
          f"overhead per chunk task {overhead:.3f} s; no-op task {noop * 1e3:.1f} ms; tables identical: {identical}; "
          f"load average before {load_before[0]:.2f}, after {report['load_after'][0]:.2f}")
    if args.json:
        path = Path(args.json)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(report, indent=1) + "\n")
        print(f"wrote {path}")


if __name__ == "__main__":
    main()
