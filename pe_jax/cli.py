"""The ``pe-jax`` command line: wires precompute/, the kernel and sims/ together.

Errors a user can act on (:class:`~precompute.errors.PeJaxError`) are printed on one line and exit
with status 2; nothing below this module imports it. JAX is imported only by commands that simulate.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

from precompute.errors import PeJaxError

EXIT_USER_ERROR = 2


def _console():
    from rich.console import Console

    return Console(stderr=True, highlight=False)


def _load(map_arg: str, quiet: bool = False):
    from sims.maps import resolve_map

    spec = resolve_map(map_arg)
    if not quiet:
        for w in spec.warnings:
            print(f"pe-jax: warning: {w}", file=sys.stderr)
    return spec


def _build(spec, quiet: bool = False):
    """build_geometry with a per-stage progress display on stderr."""
    from rich.progress import Progress, SpinnerColumn, TextColumn, TimeElapsedColumn

    from precompute.build import STAGES, build_geometry

    console = _console()
    if quiet or not console.is_terminal:  # no progress noise in pipes, logs and CI
        return build_geometry(spec)
    with Progress(
        SpinnerColumn(),
        TextColumn("[bold]{task.description}"),
        TextColumn("{task.completed}/{task.total} stages"),
        TimeElapsedColumn(),
        console=console,
        transient=True,
    ) as progress:
        task = progress.add_task(f"{spec.name}: geometry", total=len(STAGES))
        seen: list[str] = []

        def on_stage(name: str) -> None:
            if seen:
                progress.advance(task)
            seen.append(name)
            progress.update(task, description=f"{spec.name}: {name}")

        geom = build_geometry(spec, on_stage=on_stage)
        progress.update(task, completed=len(STAGES))
    return geom


def _point(x: str, y: str, what: str) -> tuple[float, float]:
    try:
        p = (float(x), float(y))
    except ValueError:
        raise PeJaxError(f"{what} must be two numbers, got {x!r} {y!r}") from None
    return p


# ----------------------------------------------------------------------------------------------
# commands


def cmd_info(args) -> int:
    spec = _load(args.map, quiet=args.json)
    geom = _build(spec, quiet=args.json)
    if args.json:
        json.dump(geom.to_json(), sys.stdout)
        sys.stdout.write("\n")
        return 0
    from rich.console import Console
    from rich.table import Table

    out = Console(highlight=False)
    s = geom.summary()
    out.print(f"[bold]{spec.name}[/bold]  {spec.description}")
    out.print(f"source {spec.source}  sha256 {spec.sha256[:16]}…")
    t = Table("quantity", "value", box=None)
    for k, v in s.items():
        if k != "name":
            t.add_row(k.replace("_", " "), f"{v:.9g}" if isinstance(v, float) else str(v))
    out.print(t)
    if spec.scenarios:
        sc = Table("scenario", "evader", "pursuer", "ve", "vp", "Vp/Ve", box=None)
        for c in spec.scenarios:
            sc.add_row(c.name, f"({c.evader[0]:.4g}, {c.evader[1]:.4g})", f"({c.pursuer[0]:.4g}, {c.pursuer[1]:.4g})",
                       f"{c.ve:.4g}", f"{c.vp:.4g}", f"{c.ratio:.4g}")
        out.print(sc)
    tt = Table("stage", "seconds", box=None)
    for k, v in geom.timings.items():
        tt.add_row(k, f"{v:.3f}")
    out.print(tt)
    return 0


def cmd_geodesic(args) -> int:
    spec = _load(args.map, quiet=args.json)
    p = _point(args.x1, args.y1, "the first point")
    q = _point(args.x2, args.y2, "the second point")
    spec.require_inside(p, "the first point")
    spec.require_inside(q, "the second point")
    geom = _build(spec, quiet=True)
    d, path = geom.geodesic.path(p, q)
    if args.json:
        json.dump({"distance": d, "path": path.tolist()}, sys.stdout)
        sys.stdout.write("\n")
    else:
        print(f"distance {d:.9g}")
        print("path " + " → ".join(f"({x:.6g}, {y:.6g})" for x, y in path))
    return 0


def cmd_draw(args) -> int:
    from sims.draw import draw_map, draw_omega, draw_steps, parse_path, parse_path_vertices

    overlay = "--omega" if args.omega else "--steps" if args.steps is not None else None
    if overlay is None:
        extra = [f"--{n}" for n in ("vp", "ve", "method", "paths", "spacing") if getattr(args, n) is not None]
        if extra:
            raise PeJaxError(f"{', '.join(extra)} only apply with --omega or --steps PATH")
    else:
        missing = [f"--{n}" for n in ("vp", "ve") if getattr(args, n) is None]
        if missing:
            raise PeJaxError(f"{overlay} needs the speeds: add {' and '.join(missing)} (e.g. --vp 1.5 --ve 1)")
        if args.mvg_of is not None:
            raise PeJaxError(f"--mvg-of cannot be combined with {overlay} (both shade in green); "
                             "draw them separately")
        if args.steps is not None:
            if args.method is not None or args.paths is not None:
                raise PeJaxError("--method and --paths apply to --omega; --steps refines the one path it is "
                                 "given (thesis Algorithms 1-3)")
            parse_path_vertices(args.steps)  # syntax errors before the geometry is built
        ratio = _speeds(args)
    spec = _load(args.map)
    out = Path(args.output)
    if out.exists() and not args.force:
        raise PeJaxError(f"{out} exists; pass --force to overwrite it")
    geom = _build(spec)
    if overlay is None:
        if args.mvg_of is not None and not (0 <= args.mvg_of < geom.num_regions):
            raise PeJaxError(f"--mvg-of {args.mvg_of}: the map has regions 0..{geom.num_regions - 1}")
        draw_map(geom, out, mvg_of=args.mvg_of, rvg=args.rvg, labels=args.labels)
    elif args.omega:
        from precompute.omega import compute_omega

        res = compute_omega(geom, ratio, args.method or "fixedpoint", args.paths or "tree", spacing=args.spacing)
        draw_omega(res, out, rvg=args.rvg, labels=args.labels)
        k = len(res.empty_states())
        print(f"{spec.name}: Vp/Ve = {ratio:.6g}, method {res.method}: {k} of {len(res.masks)} Ω-borders empty",
              file=sys.stderr)
    else:
        from precompute.omega import leg_distances

        path = parse_path(geom, args.steps)
        draw_steps(geom, path, leg_distances(geom, args.spacing), ratio, out, rvg=args.rvg, labels=args.labels)
        print(f"{spec.name}: escape path {path} at Vp/Ve = {ratio:.6g}", file=sys.stderr)
    print(f"wrote {out}", file=sys.stderr)
    return 0


def _speeds(args) -> float:
    for name in ("vp", "ve"):
        v = getattr(args, name)
        if not (v > 0 and v < float("inf")):
            raise PeJaxError(f"--{name} must be a positive speed, got {v}")
    return args.vp / args.ve


def _omega(args, geom, ratio):
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TimeRemainingColumn

    from precompute.omega import compute_omega

    console = _console()
    with Progress("[bold]Ω per path", BarColumn(), MofNCompleteColumn(), TimeRemainingColumn(),
                  console=console, transient=True, disable=args.json or not console.is_terminal) as progress:
        task = progress.add_task("paths", total=None)

        def on_progress(done: int, total: int) -> None:
            progress.update(task, completed=done, total=total)

        return compute_omega(geom, ratio, args.method, args.paths, spacing=args.spacing, on_progress=on_progress)


def cmd_omega(args) -> int:
    from precompute.omega import DIR_NAMES

    ratio = _speeds(args)
    spec = _load(args.map, quiet=args.json)
    geom = _build(spec, quiet=args.json)
    res = _omega(args, geom, ratio)
    res.timings = {**{f"geometry: {k}": v for k, v in geom.timings.items()}, **res.timings}
    comparison = None
    if args.compare:
        from precompute.omega import compare_borders, compute_omega

        other = "thesis" if res.method == "fixedpoint" else "fixedpoint"
        alt = compute_omega(geom, ratio, other, args.paths, legs=res.legs)
        fp, th = (res, alt) if res.method == "fixedpoint" else (alt, res)
        comparison = compare_borders(fp, th)
    if args.json:
        out = res.to_json()
        if comparison is not None:
            out["comparison"] = {"inner": "fixedpoint", "outer": "thesis", "paths": args.paths, "states": comparison}
        json.dump(out, sys.stdout)
        sys.stdout.write("\n")
        return 0
    from rich.console import Console
    from rich.table import Table

    out = Console(highlight=False)
    out.print(f"[bold]{spec.name}[/bold]  Vp/Ve = {ratio:.6g}  method {res.method}  spacing {res.legs.spacing:.4g}")
    t = Table("vertex", "(x, y)", "dir", "prevention ray", "Ω-border", box=None)
    for (v, d) in sorted(res.masks):
        ray = geom.prevention_ray(v, d)
        segs = res.segments((v, d))
        border = "[red]empty[/red]" if not segs else "; ".join(
            f"({a[0]:.4g}, {a[1]:.4g})–({b[0]:.4g}, {b[1]:.4g})" for a, b in segs)
        t.add_row(str(v), f"({geom.reflex[v].xy[0]:.4g}, {geom.reflex[v].xy[1]:.4g})", DIR_NAMES[d],
                  f"→ ({ray.end[0]:.4g}, {ray.end[1]:.4g})", border)
    out.print(t)
    out.print("paths: " + ", ".join(f"{k} {v}" for k, v in res.paths.items()))
    out.print(f"iterations: {res.iterations}" + ("  [red](cap hit)[/red]" if res.cap_hit else ""))
    empty = res.empty_states()
    if empty:
        out.print(f"[red]{len(empty)} empty Ω-border(s): the evader escapes from any start (thesis §5.3)[/red]")
    out.print("time: " + ", ".join(f"{k} {v:.3f} s" for k, v in res.timings.items()))
    if comparison is not None:
        differ = [r for r in comparison if r["only_in_outer"] or r["only_in_inner"]]
        out.print(f"fixed point vs thesis ({args.paths}): {len(differ)} of {len(comparison)} borders differ")
        for r in differ:
            where = " at " + "–".join(f"({x:.4g}, {y:.4g})" for x, y in r["where"]) if r["where"] else ""
            out.print(f"  {r['vertex']}({r['direction']}): thesis keeps {r['only_in_outer']} more samples "
                      f"({r['length_difference']:.4g} map units){where}"
                      + (f", fixed point keeps {r['only_in_inner']} the thesis drops" if r["only_in_inner"] else ""))
    return 0


def cmd_critical_ratio(args) -> int:
    from precompute.omega import DIR_NAMES, critical_ratio

    spec = _load(args.map, quiet=args.json)
    geom = _build(spec, quiet=args.json)
    c = critical_ratio(geom, args.method, args.paths, spacing=args.spacing, resolution=args.resolution)
    collapsing = [{"vertex": v, "vertex_xy": geom.reflex[v].xy.tolist(), "direction": DIR_NAMES[d]}
                  for v, d in c.collapsing]
    if args.json:
        json.dump({"map": spec.name, "sha256": spec.sha256, "method": args.method,
                   "paths": args.paths if args.method == "thesis" else None,
                   "critical_ratio": c.ratio, "below": c.below, "resolution": c.resolution,
                   "collapsing_below": collapsing, "evaluations": c.evaluations}, sys.stdout)
        sys.stdout.write("\n")
        return 0
    if c.ratio is None:
        print(f"some Ω-border is empty even at Vp/Ve = {c.below:g}")
    elif c.ratio == 0.0:
        print("no Ω-border empties at any Vp/Ve: the environment alone never decides the game")
    else:
        print(f"critical Vp/Ve = {c.ratio:.6g} (±{c.resolution:g}, {c.evaluations} evaluations, method {args.method})")
        names = ", ".join(f"{x['vertex']}({x['direction']}) at ({x['vertex_xy'][0]:.4g}, {x['vertex_xy'][1]:.4g})"
                          for x in collapsing)
        print(f"below it ({c.below:.6g}) these Ω-borders are empty: {names}")
    return 0


def _refuse_overwrite(path: Path, force: bool) -> None:
    if path.exists() and not force:
        raise PeJaxError(f"{path} exists; pass --force to overwrite it")


def cmd_precompute(args) -> int:
    from pe_jax.simulate import map_tensors
    from precompute.tensors import save_tensors

    _speeds(args)
    out = Path(args.output)
    _refuse_overwrite(out, args.force)
    spec = _load(args.map)
    geom = _build(spec)
    console = _console()
    with console.status("Ω-borders and tensors", spinner="dots") if console.is_terminal else _nullcontext():
        tensors, meta = map_tensors(geom, args.vp, args.ve, args.method, args.paths, args.spacing)
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TimeElapsedColumn

    import jax

    jax.config.update("jax_enable_x64", True)  # the field's node values in float64, like the rest of the file
    from pe_jax.simulate import with_field

    with Progress("[bold]distance field", BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(), console=console,
                  transient=True, disable=not console.is_terminal) as progress:
        task = progress.add_task("nodes", total=None)
        tensors = with_field(geom, tensors, lambda done, total: progress.update(task, completed=done, total=total))
    meta["field_h"] = float(tensors.field_frame[2])
    save_tensors(out, tensors, meta)
    print(f"wrote {out} ({spec.name}, Vp/Ve = {args.vp / args.ve:.6g}, {tensors.num_regions} regions, "
          f"{tensors.num_reflex} reflex vertices)", file=sys.stderr)
    return 0


def _nullcontext():
    from contextlib import nullcontext

    return nullcontext()


def _run_spec(args, spec):
    from pe_jax.simulate import RunSpec, parse_waypoints

    vp, ve = args.vp, args.ve
    if args.scenario is not None or (vp is None and ve is None and spec.scenarios):
        sc = spec.scenario(args.scenario)
        vp = sc.vp if vp is None else vp
        ve = sc.ve if ve is None else ve
    if vp is None or ve is None:
        raise PeJaxError("give --vp and --ve (or a --scenario that has speeds)")
    return RunSpec(vp=vp, ve=ve, dt=args.dt, steps=args.steps, n=args.n, seed=args.seed, evader=args.evader,
                   pursuer=args.pursuer, n_headings=args.headings, turn_sigma=args.turn_sigma,
                   scenario=args.scenario, starts=args.starts, geodesic=args.geodesic,
                   evader_headings=args.evader_headings, waypoints=parse_waypoints(args.waypoints),
                   trace_stride=getattr(args, "trace_stride", 0), start=_start(getattr(args, "start", None)))


def _start(text: str | None):
    """'EX,EY,PX,PY' → ((EX, EY), (PX, PY))."""
    if not text:
        return None
    try:
        v = [float(x) for x in text.split(",")]
        if len(v) != 4 or not all(math.isfinite(x) for x in v):
            raise ValueError
    except ValueError:
        raise PeJaxError(f"--start: '{text}' is not four finite numbers EX,EY,PX,PY") from None
    return ((v[0], v[1]), (v[2], v[3]))


def _tensors_for(args, geom, run):
    from pe_jax.simulate import cached_tensors
    from precompute.tensors import load_tensors

    if getattr(args, "tensors", None):
        t, meta = load_tensors(args.tensors, {"map_sha256": geom.spec.sha256, "vp": run.vp, "ve": run.ve})
        return t, meta
    console = _console()
    with console.status("map tensors (cached after the first run)", spinner="dots") if console.is_terminal \
            else _nullcontext() as status:
        return cached_tensors(geom, run.vp, run.ve, args.method, args.paths, args.spacing,
                              field=run.geodesic == "field",
                              on_stage=(lambda s: status.update(f"{s} (cached after the first run)")) if status else None)


def cmd_simulate(args) -> int:
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TimeElapsedColumn

    import pe_jax
    from pe_jax.simulate import run, summarise

    spec = _load(args.map)
    run_spec = _run_spec(args, spec)
    run_spec.validate()
    out = Path(args.output)
    table = out / ("trajectories.csv" if args.csv else "trajectories.parquet")
    _refuse_overwrite(table, args.force)
    _refuse_overwrite(out / "summary.json", args.force)
    geom = _build(spec)
    tensors, meta = _tensors_for(args, geom, run_spec)
    console = _console()
    traces: dict = {}
    with Progress("[bold]{task.description}", BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(),
                  console=console, transient=True, disable=not console.is_terminal) as progress:
        if run_spec.geodesic == "field" and not tensors.has_field:
            from pe_jax.simulate import with_field

            ftask = progress.add_task("distance field (nodes)", total=None)
            tensors = with_field(geom, tensors, lambda done, total: progress.update(ftask, completed=done, total=total))
        task = progress.add_task("simulate", total=run_spec.n)
        results = run(geom, tensors, run_spec, traces=traces,
                      on_progress=lambda done, total: progress.update(task, completed=done))
    out.mkdir(parents=True, exist_ok=True)
    _write_table(table, results)
    if traces:
        _write_table(out / ("traces.csv" if args.csv else "traces.parquet"), _trace_rows(traces, run_spec))
    summary = {
        "map": spec.name, "map_sha256": spec.sha256, "pe_jax_version": pe_jax.__version__,
        "parameters": {**run_spec.__dict__}, "tensors": meta, "seed": run_spec.seed,
        **summarise(results, run_spec),
    }
    (out / "summary.json").write_text(json.dumps(summary, indent=1) + "\n")
    s = summary
    print(f"{spec.name}: {s['escaped']}/{s['n']} escaped, P(escape) = {s['escape_prob']:.4f} "
          f"[{s['ci_low']:.4f}, {s['ci_high']:.4f}], S-empty rate {s['s_empty_rate']:.4f}; wrote {table} and "
          f"{out / 'summary.json'}")
    return 0


def _trace_rows(traces: dict, run_spec) -> dict:
    """(n, m) trace arrays → long columns: one row per trajectory and recorded step."""
    import numpy as np

    n, m = traces["E_x"].shape
    rows = {"trajectory": np.repeat(np.arange(n), m),
            "step": np.tile(run_spec.trace_stride * np.arange(1, m + 1), n)}
    rows["time"] = rows["step"] * run_spec.dt
    rows.update({c: v.reshape(-1) for c, v in traces.items()})
    return rows


def _write_table(path: Path, results: dict) -> None:
    if path.suffix == ".csv":
        import csv

        cols = list(results)
        with path.open("w", newline="") as f:
            w = csv.writer(f)
            index = "trajectory" not in results
            w.writerow((["trajectory"] if index else []) + cols)
            for i in range(len(results[cols[0]])):
                w.writerow(([i] if index else []) + [results[c][i].item() for c in cols])
        return
    import pyarrow as pa
    import pyarrow.parquet as pq

    import numpy as np

    cols = results if "trajectory" in results else {"trajectory": np.arange(len(results["escaped"])), **results}
    pq.write_table(pa.table(cols), path)


def cmd_bench(args) -> int:
    import os
    import resource
    import time

    import jax
    import numpy as np

    import pe_jax
    import pe_jax.kernel as K
    from pe_jax.simulate import RunSpec, cached_tensors, kernel_setup, random_starts
    from precompute.omega import compute_omega
    from sims.reference import Reference, ReferenceConfig

    spec = _load(args.map, quiet=args.json)
    geom = _build(spec, quiet=args.json)
    vp, ve = (args.vp, args.ve) if args.vp and args.ve else (spec.scenario().vp, spec.scenario().ve) if spec.scenarios else (1.0, 1.0)
    t0 = time.perf_counter()
    tensors, _ = cached_tensors(geom, vp, ve, field=args.geodesic == "field")
    tensors_s = time.perf_counter() - t0
    rng = np.random.default_rng(args.seed)
    E0, P0 = random_starts(geom, args.n, rng)
    run_spec = RunSpec(vp=vp, ve=ve, dt=args.dt, steps=args.steps, n=args.n, seed=args.seed, evader=args.evader,
                       n_headings=args.headings, geodesic=args.geodesic, evader_headings=args.evader_headings)
    t, cfg, prm, dtype = kernel_setup(geom, tensors, run_spec)
    s0 = K.initial_state(E0.astype(dtype), P0.astype(dtype), np.zeros(args.n, dtype))
    keys = jax.random.split(jax.random.key(args.seed), args.n)
    t0 = time.perf_counter()
    jax.block_until_ready(K.simulate_batch(cfg, prm, t, s0, keys))
    first = time.perf_counter() - t0
    runs = []
    for _ in range(args.repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(K.simulate_batch(cfg, prm, t, s0, keys))
        runs.append(time.perf_counter() - t0)
    run_s = float(np.median(runs))
    updates = args.n * args.steps / run_s
    # the reference on a few trajectories, same starts and speeds
    omega = compute_omega(geom, vp / ve)
    ref = Reference(geom, omega, ReferenceConfig(vp=vp, ve=ve, dt=args.dt, steps=args.ref_steps, pursuer="s_set",
                                                 evader=args.evader, n_headings=args.headings,
                                                 evader_headings=args.evader_headings))
    t0 = time.perf_counter()
    for i in range(args.ref_trajectories):
        ref.run(E0[i], P0[i], 0.0, rng.standard_normal(args.ref_steps))
    ref_updates = args.ref_trajectories * args.ref_steps / (time.perf_counter() - t0)
    out = {
        "map": spec.name, "n": args.n, "steps": args.steps, "evader": args.evader, "pursuer": "s_set",
        "geodesic": args.geodesic, "headings": args.headings, "evader_headings": args.evader_headings,
        "tensors_s": tensors_s, "pe_jax_version": pe_jax.__version__,
        "dtype": str(dtype), "device": jax.devices()[0].device_kind,
        "updates_per_s": updates, "run_s": run_s, "compile_s": max(first - run_s, 0.0),
        "reference_updates_per_s": ref_updates, "ratio": updates / ref_updates,
        "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
        "xla_flags": os.environ.get("XLA_FLAGS", ""),
    }
    if args.json:
        json.dump(out, sys.stdout)
        sys.stdout.write("\n")
    else:
        print(f"{spec.name}: {updates:,.0f} S-set updates/s ({args.evader} vs s_set, {args.geodesic} geodesics, "
              f"N={args.n}, T={args.steps}, {out['dtype']}, "
              f"{out['device']}), reference {ref_updates:,.1f}/s, ratio {out['ratio']:,.0f}; compile "
              f"{out['compile_s']:.1f} s; peak RSS {out['peak_rss_mb']:.0f} MB; XLA_FLAGS={out['xla_flags']!r}")
    return 0


# ----------------------------------------------------------------------------------------------


def cmd_figures(args) -> int:
    """Pictures of a `pe-jax simulate` run directory: Fig. 4.3-style threat times, S-set snapshots, a GIF."""
    import numpy as np

    from pe_jax.simulate import RunSpec, cached_tensors
    from sims import figures as FG

    run_dir = Path(args.run_dir)
    try:
        summary = json.loads((run_dir / "summary.json").read_text())
        params = dict(summary["parameters"])
    except (OSError, ValueError, KeyError):
        raise PeJaxError(f"{run_dir} has no readable summary.json: is it an output directory of pe-jax simulate?") from None
    for key in ("waypoints", "start"):
        if params.get(key) is not None:
            params[key] = tuple(tuple(x) for x in params[key])
    spec_run = RunSpec(**params)
    table = next((run_dir / f for f in ("trajectories.parquet", "trajectories.csv") if (run_dir / f).exists()), None)
    traces_file = next((run_dir / f for f in ("traces.parquet", "traces.csv") if (run_dir / f).exists()), None)
    if traces_file is None or table is None:
        raise PeJaxError(f"{run_dir} has no traces: rerun pe-jax simulate with --trace-stride K")
    traces = FG.load_traces(traces_file)
    escape = FG.load_escape_steps(table)
    outs = [run_dir / "threat_times.png"]
    if args.snapshots:
        outs.append(run_dir / f"snapshots_{args.trajectory or 0}.png")
    if args.gif:
        outs.append(run_dir / f"run_{args.trajectory or 0}.gif")
    for o in outs:
        _refuse_overwrite(o, args.force)
    FG.plot_threat_times(traces, spec_run.dt, outs[0], trajectory=args.trajectory, escape_step=escape,
                         stride=spec_run.trace_stride)
    if args.snapshots or args.gif:
        if spec_run.trace_stride != 1:
            raise PeJaxError("snapshots and GIFs need every step: rerun pe-jax simulate with --trace-stride 1")
        cols = FG._read_table(table)
        k = args.trajectory or 0
        if not 0 <= k < len(escape):
            raise PeJaxError(f"--trajectory {k}: the run has trajectories 0..{len(escape) - 1}")
        order = np.argsort(np.asarray(cols["trajectory"]), kind="stable")
        E0 = np.stack([np.asarray(cols["E0_x"])[order], np.asarray(cols["E0_y"])[order]], axis=-1)
        P0 = np.stack([np.asarray(cols["P0_x"])[order], np.asarray(cols["P0_y"])[order]], axis=-1)
        E_path, P_path = FG.paths_from_traces(traces, E0, P0)
        geom = _build(_load(summary["map"]))
        if geom.spec.sha256 != summary["map_sha256"]:
            raise PeJaxError(f"the map '{summary['map']}' has changed since this run (its SHA-256 differs)")
        tensors, _ = cached_tensors(geom, spec_run.vp, spec_run.ve)
        results = {c: np.asarray(cols[c])[order] for c in ("escaped", "escape_step", "s_empty_steps", "min_slack")}
        if args.snapshots:
            steps = [int(x) for x in args.snapshots.split(",")]
            FG.draw_snapshots(geom, tensors, spec_run, E_path[k], P_path[k], steps, outs[1], results=results, which=k)
        if args.gif:
            FG.animate(geom, tensors, spec_run, E_path[k], P_path[k], outs[-1], results=results, which=k)
    print("wrote " + ", ".join(str(o) for o in outs))
    return 0


def cmd_reproduce(args) -> int:
    from sims import reproduce as R

    if args.list or not args.name:
        for name, title in R.TITLES.items():
            print(f"{name:12s} {title}")
        return 0
    names = list(R.REPRODUCTIONS) if args.name == "all" else [args.name]
    if args.name != "all" and args.name not in R.REPRODUCTIONS:
        raise PeJaxError(f"unknown reproduction '{args.name}' (known: {', '.join(R.REPRODUCTIONS)}, all)")
    root = Path(args.output)
    for name in names:
        out = root / name if args.name == "all" or args.output == DEFAULT_REPRODUCE_DIR else root
        if (out / "report.md").exists() and not args.force:
            raise PeJaxError(f"{out / 'report.md'} exists; pass --force to overwrite it")
        console = _console()
        with console.status(f"reproducing {name}", spinner="dots") if console.is_terminal and not args.json \
                else _nullcontext():
            data = R.run(name, out, quick=args.quick)
        if args.json:
            json.dump(data, sys.stdout, default=R._json_default)
            sys.stdout.write("\n")
        else:
            print(f"{name}: wrote {out / 'report.md'} ({data['wall_s']:.1f} s)")
    return 0


DEFAULT_REPRODUCE_DIR = "out/reproduce"


def build_parser() -> argparse.ArgumentParser:
    from pe_jax import __version__

    ap = argparse.ArgumentParser(
        prog="pe-jax",
        description="Visibility-based pursuit-evasion in polygonal maps (convex partition, Ω-borders, S set).",
    )
    ap.add_argument("--version", action="version", version=f"pe-jax {__version__}")
    sub = ap.add_subparsers(dest="command", required=True, metavar="COMMAND")
    map_help = "a .geojson/.wkt file, or the name of a bundled map (l_shape, spike, zigzag4, pillar5, office58, ...)"

    p = sub.add_parser("info", help="summary of a map's geometry: reflex vertices, regions, graphs, timings")
    p.add_argument("map", metavar="MAP", help=map_help)
    p.add_argument("--json", action="store_true", help="print one JSON object instead of tables")
    p.set_defaults(func=cmd_info)

    p = sub.add_parser("geodesic", help="shortest path inside the map between two points")
    p.add_argument("map", metavar="MAP", help=map_help)
    for name in ("x1", "y1", "x2", "y2"):
        p.add_argument(name, metavar=name.upper())
    p.add_argument("--json", action="store_true", help='print {"distance": d, "path": [[x, y], ...]}')
    p.set_defaults(func=cmd_geodesic)

    p = sub.add_parser("draw", help="draw the map with its regions, reflex vertices, rays and RVG; its "
                                   "Ω-borders (--omega) or one path's refinement (--steps)")
    p.add_argument("map", metavar="MAP", help=map_help)
    p.add_argument("-o", "--output", required=True, metavar="FILE.png")
    p.add_argument("--mvg-of", type=int, metavar="REGION", help="shade the regions strongly visible from REGION")
    p.add_argument("--rvg", action="store_true", help="draw the reduced visibility graph")
    p.add_argument("--labels", action="store_true", help="number the regions and reflex vertices")
    p.add_argument("--force", action="store_true", help="overwrite FILE.png if it exists")
    overlay = p.add_mutually_exclusive_group()
    overlay.add_argument("--omega", action="store_true",
                         help="overlay the Ω-borders at --vp/--ve in green (thesis Fig. 5.4); empty ones as a red x")
    overlay.add_argument("--steps", metavar="PATH",
                         help="draw the forward/backward refinement of one escape path at --vp/--ve (thesis "
                              "Fig. 5.5): comma-separated reflex vertices, e.g. 1,0; repeat the first at the "
                              "end for a cycle, e.g. 0,1,2,3,4,0")
    p.add_argument("--vp", type=float, default=None, help="pursuer speed (with --omega or --steps)")
    p.add_argument("--ve", type=float, default=None, help="evader speed (with --omega or --steps)")
    p.add_argument("--method", choices=["thesis", "fixedpoint"], default=None,
                   help="with --omega: thesis (per-path refinement, Algorithms 1-3) or fixedpoint (default)")
    p.add_argument("--paths", default=None, metavar="tree|simple:H",
                   help="with --omega --method thesis: escape paths, tree (default) or simple:H")
    p.add_argument("--spacing", type=float, default=None, metavar="S",
                   help="with --omega or --steps: sample spacing along the rays in map units "
                        "(default: map scale / 200)")
    p.set_defaults(func=cmd_draw)

    def omega_options(p, speeds: bool):
        p.add_argument("map", metavar="MAP", help=map_help)
        if speeds:
            p.add_argument("--vp", type=float, required=True, help="pursuer speed")
            p.add_argument("--ve", type=float, required=True, help="evader speed")
        p.add_argument("--method", choices=["thesis", "fixedpoint"], default="fixedpoint",
                       help="thesis: per-path refinement (Algorithms 1-3); fixedpoint: greatest fixed point "
                            "over (vertex, direction) states, any RVG (default)")
        p.add_argument("--paths", default="tree", metavar="tree|simple:H",
                       help="escape paths for --method thesis: tree (the thesis' enumeration, tree RVG) or "
                            "simple:H (all taut simple paths of at most H vertices, cycles included)")
        p.add_argument("--spacing", type=float, default=None, metavar="S",
                       help="sample spacing along the rays in map units (default: map scale / 200)")
        p.add_argument("--json", action="store_true", help="print one JSON object")

    p = sub.add_parser("omega", help="Ω-borders at a speed pair: per (vertex, direction) the part of its prevention ray")
    omega_options(p, speeds=True)
    p.add_argument("--compare", action="store_true",
                   help="also run the other method and report per (v, δ) where the fixed point and the thesis differ")
    p.set_defaults(func=cmd_omega)

    p = sub.add_parser("critical-ratio", help="least Vp/Ve at which no Ω-border is empty (bisection)")
    omega_options(p, speeds=False)
    p.add_argument("--resolution", type=float, default=1e-3, help="bisection resolution on Vp/Ve (default 1e-3)")
    p.set_defaults(func=cmd_critical_ratio)

    def tensor_options(p):
        p.add_argument("--method", choices=["thesis", "fixedpoint"], default="fixedpoint", help="how Ω is built")
        p.add_argument("--paths", default="tree", metavar="tree|simple:H", help="escape paths for --method thesis")
        p.add_argument("--spacing", type=float, default=None, metavar="S", help="ray sample spacing (map units)")

    p = sub.add_parser("precompute", help="build the map tensors for a speed pair and save them (.npz)")
    p.add_argument("map", metavar="MAP", help=map_help)
    p.add_argument("--vp", type=float, required=True, help="pursuer speed")
    p.add_argument("--ve", type=float, required=True, help="evader speed")
    p.add_argument("-o", "--output", required=True, metavar="FILE.npz")
    p.add_argument("--force", action="store_true", help="overwrite FILE.npz if it exists")
    tensor_options(p)
    p.set_defaults(func=cmd_precompute)

    from pe_jax.kernel_names import EVADERS, GEODESIC_MODES, PURSUERS

    def sim_options(p):
        p.add_argument("map", metavar="MAP", help=map_help)
        p.add_argument("--scenario", default=None, help="start from this scenario of the map (default: random "
                       "starts in W with surveillance holding)")
        p.add_argument("--vp", type=float, default=None, help="pursuer speed (default: the scenario's)")
        p.add_argument("--ve", type=float, default=None, help="evader speed (default: the scenario's)")
        p.add_argument("--evader", choices=EVADERS, default="random_walk")
        p.add_argument("--pursuer", choices=PURSUERS, default="s_set")
        p.add_argument("--dt", type=float, default=0.05, help="time step")
        p.add_argument("--headings", type=int, default=32, help="pursuer candidate headings K")
        p.add_argument("--evader-headings", type=int, default=16, help="adversary headings H")
        p.add_argument("--geodesic", choices=GEODESIC_MODES, default="field",
                       help="field: S-set geodesics from the distance field (error ≤ √2·h, fast; default); "
                            "exact: visibility against every edge (docs/step.md to the letter, slow)")
        p.add_argument("--waypoints", default=None, metavar="'X,Y X,Y ...'", help="the waypoints evader's route")
        p.add_argument("--start", default=None, metavar="EX,EY,PX,PY",
                       help="start every trajectory at these evader and pursuer positions")
        p.add_argument("--starts", choices=["random", "eq31"], default="random",
                       help="without --scenario: random starts with surveillance holding, or also with eq. "
                            "3.1's condition that the evader cannot escape at once")
        p.add_argument("--turn-sigma", type=float, default=0.3, help="random-walk heading noise per step (rad)")
        p.add_argument("--seed", type=int, default=0)
        tensor_options(p)

    p = sub.add_parser("simulate", help="simulate N trajectories; write a per-trajectory table and a summary")
    sim_options(p)
    p.add_argument("-n", type=int, default=1024, help="trajectories")
    p.add_argument("--steps", type=int, default=500)
    p.add_argument("--tensors", default=None, metavar="FILE.npz", help="use tensors saved by `pe-jax precompute`")
    p.add_argument("-o", "--output", required=True, metavar="DIR")
    p.add_argument("--csv", action="store_true", help="write trajectories.csv instead of Parquet")
    p.add_argument("--trace-stride", type=int, default=0, metavar="K",
                   help="also write traces.parquet: E, P and the most urgent threat's t_e, t_pe every K steps")
    p.add_argument("--force", action="store_true", help="overwrite results in DIR")
    p.set_defaults(func=cmd_simulate)

    p = sub.add_parser("bench", help="S-set pursuer updates per second: the JAX kernel against the plain reference")
    p.add_argument("map", metavar="MAP", help=map_help)
    p.add_argument("--n", type=int, default=1024, help="trajectories in the batch")
    p.add_argument("--steps", type=int, default=50)
    p.add_argument("--vp", type=float, default=None)
    p.add_argument("--ve", type=float, default=None)
    p.add_argument("--dt", type=float, default=0.05)
    p.add_argument("--evader", choices=EVADERS, default="adversary")
    p.add_argument("--headings", type=int, default=32, help="pursuer candidate headings K")
    p.add_argument("--evader-headings", type=int, default=16, help="adversary headings H")
    p.add_argument("--geodesic", choices=GEODESIC_MODES, default="field")
    p.add_argument("--repeats", type=int, default=3, help="timed runs after compilation (median reported)")
    p.add_argument("--ref-trajectories", type=int, default=2)
    p.add_argument("--ref-steps", type=int, default=20)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=cmd_bench)

    p = sub.add_parser("figures", help="pictures of a simulate run with traces: t_e/t_pe of the most urgent "
                                       "threat (Fig. 4.3), S-set snapshots (Fig. 6.1), an animated GIF")
    p.add_argument("run_dir", metavar="DIR", help="an output directory of pe-jax simulate --trace-stride K")
    p.add_argument("--trajectory", type=int, default=None,
                   help="one trajectory (default: the median and 10-90 %% band over all)")
    p.add_argument("--snapshots", default=None, metavar="STEPS", help="comma-separated steps, e.g. 0,50,100 "
                   "(needs --trace-stride 1)")
    p.add_argument("--gif", action="store_true", help="also an animated GIF of the trajectory")
    p.add_argument("--force", action="store_true", help="overwrite existing pictures")
    p.set_defaults(func=cmd_figures)

    from sims.sweep import add_parser as add_sweep

    add_sweep(sub, map_help)

    p = sub.add_parser("reproduce", help="run a named reproduction of the thesis and write its report "
                                         "(Markdown + PNGs); --list shows them")
    p.add_argument("name", nargs="?", metavar="NAME", help="table-4.1, prop-4.2, fig-5.4, fig-6.1, table-6.1, fig-6.5 or all")
    p.add_argument("-o", "--output", default=DEFAULT_REPRODUCE_DIR, metavar="DIR",
                   help=f"where the report goes (default {DEFAULT_REPRODUCE_DIR}/NAME)")
    p.add_argument("--list", action="store_true", help="list the reproductions")
    p.add_argument("--quick", action="store_true", help="small sample sizes (a smoke test)")
    p.add_argument("--json", action="store_true", help="print the numbers as JSON")
    p.add_argument("--force", action="store_true", help="overwrite an existing report")
    p.set_defaults(func=cmd_reproduce)
    return ap


def main(argv: list[str] | None = None) -> int:
    ap = build_parser()
    args = ap.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except PeJaxError as e:
        print(f"pe-jax: error: {e}", file=sys.stderr)
        return EXIT_USER_ERROR
    except KeyboardInterrupt:
        print("pe-jax: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:  # e.g. `pe-jax info MAP --json | head`
        sys.stderr.close()
        return 0


if __name__ == "__main__":
    sys.exit(main())
