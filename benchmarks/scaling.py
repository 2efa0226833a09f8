"""How precompute time, tensor memory and kernel speed grow with the map (issue 14).

    .venv/bin/python benchmarks/scaling.py [--reflex 16 32 58 128 256] [--n 1024] [--steps 50]
                                           [--field-budget 60] [--out out/scaling]

One generated office floor per reflex count (``pe-jax generate office --reflex R --seed 0``, the
bundled office128/office256 for 128 and 256), plus the bundled office58 as a reference point. Each
map is measured in its own process, so that its peak RSS is its own:

- every geometry stage (``build_geometry``, no cache) and the Ω fixed point at Vp/Ve = 1.5;
- the tensor build (``build_tensors``) and the bytes of the tensors: without the distance field, the
  distance field (``field_values``: 5R columns per node) and the guard's extra tensors (its field,
  2N 16-bit codes per node, and ``region_edges``, ``reflex_region_dist``);
- the distance field and the guard's field: their build rate in nodes/s, timed over chunks after
  the first (which compiles) for up to ``--field-budget`` seconds each. A field that finishes in
  the budget is measured whole; otherwise its time is the rate × its node count (``*_estimated``);
- compile time and updates/s (median of 3; of 1 where the first call took over 30 s) of ``random_walk`` and ``adversary`` against the thesis'
  S set and the guarded one, float32, field mode. Each is timed with ``--steps`` and with 1 step: the
  difference gives the step rate (``updates_per_s``; nan where it is within the noise), and the rest
  the start's accounting per trajectory (``start_ms_per_trajectory``: with the guard, the exact eq.
  3.1 guard at t = 0, which on office256 took 95 % of a 10-step batch); ``updates_per_s_with_start``
  is the plain rate. Where a field did not finish in the budget, its
  missing nodes are filled with copies of the computed ones: the kernel's work does not depend on
  the values (fixed shapes, no data-dependent control flow), so the speed is right, but those runs'
  escape numbers mean nothing and are not reported (``field_placeholder``);
- peak RSS, and the peak after each stage (`peak_rss_mb_after`: where it is reached).

Writes ``OUT/scaling.json`` (one row per map, with the machine and versions), ``OUT/scaling.md`` (the
README's table) and ``OUT/scaling.png``: log–log curves against the region count with the fitted
exponents (least squares on the generated maps). These machines are shared and noisy: compare
numbers of one run.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def _peak_rss_mb() -> float:
    """The process's peak RSS so far (Linux: ru_maxrss in KiB)."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


class _Budget(Exception):
    """Raised from a field's progress callback when its time budget is spent."""


def _field_rate(fn, t, tol, budget: float):
    """Run ``fn(t, tol)`` (a field build, its own chunks) for at most ``budget`` s after its first chunk.
    → (result or None if stopped, first chunk s, nodes/s over the later chunks, seconds spent, nodes done)"""
    marks = []
    t0 = time.perf_counter()

    def progress(done, total):
        marks.append((time.perf_counter(), done))
        if done < total and marks[-1][0] - marks[0][0] > budget:
            raise _Budget

    try:
        out = fn(t, tol, on_progress=progress)
    except _Budget:
        out = None
    first = marks[0][0] - t0
    rate = (marks[-1][1] - marks[0][1]) / max(marks[-1][0] - marks[0][0], 1e-9) if len(marks) > 1 else marks[0][1] / first
    return out, first, rate, marks[-1][0] - t0, marks[-1][1]


def measure_one(name: str, reflex: int | None, args) -> dict:
    """Everything for one map (run in a child process)."""
    import pe_jax  # noqa: F401  (XLA flags before JAX)

    import jax

    from pe_jax import fields
    from pe_jax.simulate import time_batch
    from pe_jax.spec import RunSpec
    from precompute.build import build_geometry
    from precompute.mapio import parse_map
    from precompute.maptensors import GUARD_CODE_DTYPE
    from precompute.omega import compute_omega
    from precompute.starts import random_starts
    from precompute.tensors import build_tensors
    from precompute.tolerances import kernel_tolerance
    from sims.maps import LARGE_MAPS, resolve_map
    from sims.maps.generate import generate

    spec = resolve_map(name) if reflex is None else parse_map(generate("office", reflex, 0).geojson(), name=name)
    row: dict = {"map": name, "map_sha256": spec.sha256, "generated": reflex is not None or name in LARGE_MAPS}
    geom = build_geometry(spec)
    peaks = {"geometry": _peak_rss_mb()}  # the peak RSS after each stage: where the peak is reached
    row.update(reflex=geom.num_reflex, regions=geom.num_regions, edges=len(geom.edges),
               mvg_edges=geom.mvg.number_of_edges() - geom.num_regions, bitangents=len(geom.bitangents),
               geometry_s={k: round(v, 4) for k, v in geom.timings.items()})
    t0 = time.perf_counter()
    omega = compute_omega(geom, args.ratio)
    row["omega_s"] = time.perf_counter() - t0
    peaks["omega"] = _peak_rss_mb()
    t0 = time.perf_counter()
    t = build_tensors(geom, omega)
    row["tensors_s"] = time.perf_counter() - t0
    peaks["tensors"] = _peak_rss_mb()
    f32 = 4
    gx, gy = t.field_node_inside.shape
    guard_other = np.asarray(t.region_edges).nbytes + np.asarray(t.reflex_region_dist).nbytes
    row["bytes"] = {
        # float64 as precompute/ makes them; the kernel moves them to the device in float32 (half)
        "tensors_without_fields": int(sum(np.asarray(a).nbytes for f, a in t._asdict().items()
                                          if f not in ("field_values", "guard_values"))),
        "field_values_f32": int(gx * gy * 5 * geom.num_reflex * f32),
        "guard_values": int(gx * gy * 2 * geom.num_regions * np.dtype(GUARD_CODE_DTYPE).itemsize),  # 16-bit codes
        "guard_other": int(guard_other),
        "field_nodes": int(t.field_node_inside.sum()),
    }
    tol = kernel_tolerance(spec.tol.scale, x64=False)
    inside = np.asarray(t.field_node_inside).ravel()
    field_t, first, rate, spent, done = _field_rate(fields.with_field, t, tol, args.field_budget)
    nodes = int(inside.sum())
    row["field"] = {"first_chunk_s": first, "nodes_per_s": rate, "measured_s": spent, "done_nodes": done,
                    "complete": field_t is not None,
                    "build_s" if field_t is not None else "build_s_estimated": spent if field_t is not None else first + nodes / rate}
    if field_t is None:  # timing only: copies of computed nodes (the kernel's work does not depend on values)
        field_t = _placeholder_field(t, fields, tol)
    peaks["field"] = _peak_rss_mb()
    guard, first, rate, spent, done = _field_rate(fields.guard_field, field_t, tol, args.field_budget)
    row["guard_field"] = {"first_chunk_s": first, "nodes_per_s": rate, "measured_s": spent, "done_nodes": done,
                          "complete": guard is not None,
                          "build_s" if guard is not None else "build_s_estimated": spent if guard is not None else first + nodes / rate}
    if guard is None:
        guard = _placeholder_guard(field_t)
    peaks["guard_field"] = _peak_rss_mb()
    row["field_placeholder"] = not (row["field"]["complete"] and row["guard_field"]["complete"])
    tensors = field_t._replace(guard_values=guard)
    rng = np.random.default_rng(0)
    E0, P0 = random_starts(geom, args.n, rng)
    keys = jax.random.split(jax.random.key(0), args.n)
    row["kernel"] = {}
    for evader in ("random_walk", "adversary"):
        for g in ("none", "eq31"):
            timed = {}
            for steps in (1, args.steps):  # the start's accounting (the exact guard at t = 0) apart
                run_spec = RunSpec(vp=args.ratio, ve=1.0, steps=steps, n=args.n, evader=evader, guard=g)
                # the slowest (the guarded adversary on the large floors): one repeat
                timed[steps] = time_batch(geom, tensors, run_spec, E0, P0, keys, 3, one_if_first_over=30)[:3]
            (one_s, _, _), (run_s, first_s, t_run) = timed[1], timed[args.steps]
            # one step of the whole batch; nan where the difference is within the noise (a short batch)
            step_s = (run_s - one_s) / (args.steps - 1) if run_s > 1.2 * one_s else float("nan")
            a_step = run_s / args.steps if np.isnan(step_s) else step_s  # (the mean, start included, if nan)
            row["kernel"][f"{evader}/{'guarded' if g == 'eq31' else 'thesis'}"] = {
                "updates_per_s": args.n / step_s, "updates_per_s_with_start": args.n * args.steps / run_s,
                "start_ms_per_trajectory": 1e3 * max(one_s - a_step, 0.0) / args.n,
                "compile_s": max(first_s - run_s, 0.0),
                "devices": len(t_run.edges.sharding.device_set)}  # sharded over these (pe_jax.simulate)
            peaks[f"{evader}/{'guarded' if g == 'eq31' else 'thesis'}"] = _peak_rss_mb()
    row["peak_rss_mb"] = _peak_rss_mb()
    row["peak_rss_mb_after"] = peaks
    return row


def _placeholder_field(t, fields, tol):
    """The distance field with every node's values copied from 2048 computed nodes (timing only)."""
    gx, gy = t.field_node_inside.shape
    R = t.num_reflex
    inside = np.flatnonzero(np.asarray(t.field_node_inside).ravel())
    mask = np.zeros(gx * gy, dtype=bool)
    mask[inside[:: max(1, len(inside) // 2048)][:2048]] = True
    part = fields.with_field(t._replace(field_node_inside=mask.reshape(gx, gy)), tol)
    vals = np.asarray(part.field_values).reshape(gx * gy, 5 * R)
    adm = np.asarray(part.field_admissible).reshape(gx * gy, R)
    src = np.flatnonzero(mask)
    pick = src[np.arange(gx * gy) % len(src)]
    vals, adm = vals[pick], adm[pick]
    return t._replace(field_values=vals.reshape(gx, gy, 5 * R), field_admissible=adm.reshape(gx, gy, R))


def _placeholder_guard(t):
    """Random guard-field values (timing only)."""
    gx, gy = t.field_node_inside.shape
    N = t.num_regions
    rng = np.random.default_rng(0)
    values = rng.random((gx, gy, 2 * N), dtype=np.float32)  # float32 throughout: one copy of the field
    values *= 10
    return values


# ----------------------------------------------------------------------------------------------
# the parent: one child per map, then the table, the fits and the plot

STAGES = ("MVG", "partition", "bitangents", "threats", "total")


def fit(xs, ys) -> float:
    """The exponent b of y ≈ a·x^b (least squares in log–log)."""
    xs, ys = np.asarray(xs, float), np.asarray(ys, float)
    ok = (xs > 0) & (ys > 0)
    return float(np.polyfit(np.log(xs[ok]), np.log(ys[ok]), 1)[0]) if ok.sum() >= 2 else float("nan")


def series(rows) -> dict:
    """name → per-map values of the quantities the plot and the fits use."""
    def field_s(r, k):
        f = r[k]
        return f.get("build_s", f.get("build_s_estimated"))

    return {
        "geometry s": [r["geometry_s"]["total"] for r in rows],
        "MVG s": [r["geometry_s"]["MVG"] for r in rows],
        "Ω fixed point s": [r["omega_s"] for r in rows],
        "tensor build s": [r["tensors_s"] for r in rows],
        "distance field s": [field_s(r, "field") for r in rows],
        "guard field s": [field_s(r, "guard_field") for r in rows],
        "tensors MB (no fields)": [r["bytes"]["tensors_without_fields"] / 1e6 for r in rows],
        "distance field MB": [r["bytes"]["field_values_f32"] / 1e6 for r in rows],
        "guard MB": [(r["bytes"]["guard_values"] + r["bytes"]["guard_other"]) / 1e6 for r in rows],
        "µs/update random_walk": [1e6 / r["kernel"]["random_walk/thesis"]["updates_per_s"] for r in rows],
        "µs/update random_walk guarded": [1e6 / r["kernel"]["random_walk/guarded"]["updates_per_s"] for r in rows],
        "µs/update adversary": [1e6 / r["kernel"]["adversary/thesis"]["updates_per_s"] for r in rows],
        "µs/update adversary guarded": [1e6 / r["kernel"]["adversary/guarded"]["updates_per_s"] for r in rows],
        "µs start per trajectory, guarded": [1e3 * r["kernel"]["random_walk/guarded"]["start_ms_per_trajectory"]
                                            for r in rows],
        "peak RSS MB": [r["peak_rss_mb"] for r in rows],
    }


def table(rows) -> str:
    k = lambda r, a, b: f"{r['kernel'][f'{a}/{b}']['updates_per_s']:,.0f}"  # noqa: E731
    est = lambda f: (f"{f['build_s']:.0f}" if "build_s" in f else f"~{f['build_s_estimated']:.0f}*")  # noqa: E731
    lines = ["| map | R | regions | MVG edges | geometry s (MVG) | Ω s | tensors s | field s | guard field s | "
             "tensors / field / guard MB | upd/s random_walk (guarded) | upd/s adversary (guarded) | "
             "guarded start ms/trajectory | compile s | peak RSS MB |",
             "|" + "---|" * 15]
    for r in rows:
        b = r["bytes"]
        lines.append(
            f"| {r['map']}{'' if r['generated'] else ' (bundled)'} | {r['reflex']} | {r['regions']} | {r['mvg_edges']:,} | "
            f"{r['geometry_s']['total']:.1f} ({r['geometry_s']['MVG']:.1f}) | {r['omega_s']:.1f} | {r['tensors_s']:.1f} | "
            f"{est(r['field'])} | {est(r['guard_field'])} | "
            f"{b['tensors_without_fields'] / 1e6:.0f} / {b['field_values_f32'] / 1e6:.0f} / "
            f"{(b['guard_values'] + b['guard_other']) / 1e6:.0f} | "
            f"{k(r, 'random_walk', 'thesis')} ({k(r, 'random_walk', 'guarded')}) | "
            f"{k(r, 'adversary', 'thesis')} ({k(r, 'adversary', 'guarded')}) | "
            f"{r['kernel']['random_walk/guarded'].get('start_ms_per_trajectory', float('nan')):.2f} | "
            f"{r['kernel']['random_walk/thesis']['compile_s']:.1f} | {r['peak_rss_mb']:.0f} |")
    return "\n".join(lines)


def plot(rows, path: Path) -> dict:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    gen = [r for r in rows if r["generated"]]
    x = [r["regions"] for r in gen]
    s = series(gen)
    panels = {"precompute (s)": ["geometry s", "MVG s", "Ω fixed point s", "tensor build s", "distance field s", "guard field s"],
              "memory (MB)": ["tensors MB (no fields)", "distance field MB", "guard MB", "peak RSS MB"],
              "kernel (µs per trajectory-step; the start per trajectory)": ["µs/update random_walk", "µs/update random_walk guarded",
                                                  "µs/update adversary", "µs/update adversary guarded",
                                                  "µs start per trajectory, guarded"]}
    exps = {name: fit(x, ys) for name, ys in s.items()}
    fig, axes = plt.subplots(1, 3, figsize=(18, 5.5))
    for ax, (title, names) in zip(axes, panels.items()):
        for name in names:
            ax.loglog(x, s[name], "o-", label=f"{name}  (∝ N^{exps[name]:.2f})")
        ax.set_title(title)
        ax.set_xlabel("regions N of the convex partition (log)")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=8)
    est = [r["map"] for r in gen if r["field_placeholder"]]
    fig.suptitle("pe-jax scaling on generated office floors (R = " + ", ".join(str(r["reflex"]) for r in gen)
                 + " reflex vertices)" + (f"; fields of {', '.join(est)} estimated from their build rate" if est else ""))
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return exps


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--reflex", type=int, nargs="*", default=[16, 32, 58, 128, 256])
    ap.add_argument("--bundled", nargs="*", default=["office58"], help="bundled maps measured beside the series")
    ap.add_argument("--n", type=int, default=1024, help="trajectories per kernel measurement")
    ap.add_argument("--steps", type=int, default=50)
    ap.add_argument("--ratio", type=float, default=1.5, help="Vp/Ve (Ve = 1)")
    ap.add_argument("--field-budget", type=float, default=60.0, metavar="S",
                    help="seconds per field build before its time is estimated from its rate")
    ap.add_argument("--out", type=Path, default=Path("out/scaling"))
    ap.add_argument("--one", nargs=2, metavar=("NAME", "R"), help=argparse.SUPPRESS)  # the child's job
    args = ap.parse_args()
    if args.steps < 2:
        ap.error("--steps must be at least 2 (the step rate is the difference from a 1-step run)")
    if args.one:
        name, r = args.one
        print(json.dumps(measure_one(name, None if r == "-" else int(r), args)))
        return
    args.out.mkdir(parents=True, exist_ok=True)
    from sims.maps import LARGE_MAPS

    # the bundled generated floors where they exist (the generator's own output), else generated here
    jobs = [(f"office{r}", None) if f"office{r}" in LARGE_MAPS else (f"gen-office{r}", r) for r in args.reflex]
    jobs += [(b, None) for b in args.bundled]
    rows = []
    for name, r in jobs:
        t0 = time.perf_counter()
        cmd = [sys.executable, __file__, "--one", name, "-" if r is None else str(r), "--n", str(args.n),
               "--steps", str(args.steps), "--ratio", str(args.ratio), "--field-budget", str(args.field_budget)]
        out = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT, env={**os.environ, "MPLBACKEND": "Agg"})
        if out.returncode:
            sys.exit(f"{name}: failed\n{out.stderr[-3000:]}")
        row = json.loads(out.stdout.strip().splitlines()[-1])
        rows.append(row)
        print(f"{name}: R {row['reflex']}, {row['regions']} regions, geometry {row['geometry_s']['total']:.1f} s, "
              f"field {row['field'].get('build_s', row['field'].get('build_s_estimated')):.0f} s, "
              f"random walk {row['kernel']['random_walk/thesis']['updates_per_s']:,.0f} upd/s "
              f"({time.perf_counter() - t0:.0f} s)", file=sys.stderr, flush=True)
        write_report(sorted(rows, key=lambda r: (not r["generated"], r["reflex"])), args)  # after every map
    print((args.out / "scaling.md").read_text())


def write_report(rows, args) -> None:
    """OUT/scaling.json, scaling.md and scaling.png from the rows measured so far."""
    import jax

    import pe_jax

    exps = plot(rows, args.out / "scaling.png")
    report = {"machine": platform.machine(), "cpus": os.cpu_count(), "python": platform.python_version(),
              "jax": jax.__version__, "pe_jax_version": pe_jax.__version__, "xla_flags": os.environ.get("XLA_FLAGS", ""),
              "n": args.n, "steps": args.steps, "ratio": args.ratio, "field_budget_s": args.field_budget,
              "exponents_vs_regions": exps, "maps": rows}
    (args.out / "scaling.json").write_text(json.dumps(report, indent=1))
    md = table(rows) + "\n\nFitted exponents against the region count N (generated maps): " + ", ".join(
        f"{k} ∝ N^{v:.2f}" for k, v in exps.items()) + "\n\n`*`: estimated from the build rate (see benchmarks/scaling.py).\n"
    (args.out / "scaling.md").write_text(md)


if __name__ == "__main__":
    main()
