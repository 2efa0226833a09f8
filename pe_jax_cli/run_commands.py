"""The commands that simulate: ``simulate``, ``bench``, ``figures`` and ``reproduce``.

JAX (pe_jax.simulate and the kernel), matplotlib (sims.figures) and pyarrow are imported inside
the commands that use them, so that building the parser, ``--help`` and the geometry commands start
without them.
"""

from __future__ import annotations

import csv
import json
import os
import resource
import sys
import time
from pathlib import Path

import numpy as np
from rich.progress import (BarColumn, Progress, TaskProgressColumn, TextColumn, TimeElapsedColumn,
                           TimeRemainingColumn)

import pe_jax
from pe_jax.spec import RunSpec, default
from pe_jax_cli.common import StepReport, build, console, load, refuse_overwrite, status
from pe_jax_cli.options import (add_map_argument, add_run_options, add_start_options, add_tensor_options,
                                count, positive_float, positive_int, run_spec_from)
from precompute.errors import PeJaxError
from precompute.maptensors import load_tensors
from precompute.omega import compute_omega
from precompute.starts import random_starts
from sims import reproduce as R
from sims.reference import Reference
from sims.stats import run_record, summarise, table_metadata

DEFAULT_REPRODUCE_DIR = "out/reproduce"
#: What `simulate` writes in its directory (one table and traces, as Parquet or CSV, and the summary)
RUN_OUTPUTS = ("trajectories.parquet", "trajectories.csv", "traces.parquet", "traces.csv", "summary.json")


def _run_spec(args, spec) -> RunSpec:
    """The run the options describe; speeds default to the scenario's (``--scenario``, or the map's
    first when no speed is given)."""
    vp, ve = args.vp, args.ve
    if args.scenario is not None or (vp is None and ve is None and spec.scenarios):
        sc = spec.scenario(args.scenario)
        vp = sc.vp if vp is None else vp
        ve = sc.ve if ve is None else ve
    if vp is None or ve is None:
        raise PeJaxError("give --vp and --ve (or a --scenario that has speeds)")
    return run_spec_from(args, vp, ve)


def _tensors_for(args, geom, run: RunSpec):
    from pe_jax.simulate import cached_tensors

    if getattr(args, "tensors", None):
        return load_tensors(args.tensors, {"map_sha256": geom.spec.sha256, "vp": run.vp, "ve": run.ve})
    with status("map tensors (cached after the first run)") as st:
        return cached_tensors(geom, run.vp, run.ve, args.method, args.paths, args.spacing,
                              field=run.geodesic == "field",
                              on_stage=(lambda s: st.update(f"{s} (cached after the first run)")) if st else None)


def cmd_simulate(args) -> int:
    import jax

    from pe_jax.simulate import CHUNK, check_fixed_start, run, with_field

    spec = load(args.map)
    run_spec = _run_spec(args, spec)
    run_spec.validate()
    out = Path(args.output)
    table = out / ("trajectories.csv" if args.csv else "trajectories.parquet")
    for name in RUN_OUTPUTS:  # any output of an earlier run: its traces would be read with this summary
        refuse_overwrite(out / name, args.force)
    geom = build(spec)
    if run_spec.waypoints and run_spec.evader != "waypoints":
        print(f"pe-jax: warning: --waypoints is ignored by the {run_spec.evader} evader (only the waypoints evader "
              "follows them)", file=sys.stderr)
    check_fixed_start(geom, run_spec)  # before the tensors are built
    tensors, meta = _tensors_for(args, geom, run_spec)
    err = console()
    traces: dict = {}
    # the bar moves after every segment of the time scan; its ETA averages over the whole run
    # (rich's default, the last 30 s, has no two updates to go on when segments take longer)
    with Progress("[bold]{task.description}", BarColumn(), TaskProgressColumn(), TextColumn("{task.fields[at]}"),
                  TimeElapsedColumn(), TextColumn("eta"), TimeRemainingColumn(), console=err, transient=True,
                  disable=not err.is_terminal, speed_estimate_period=1e9) as progress:
        if run_spec.geodesic == "field" and not tensors.has_field:
            ftask = progress.add_task("distance field", total=None, at="nodes")
            tensors = with_field(geom, tensors, lambda done, total: progress.update(ftask, completed=done, total=total))
        task = progress.add_task("simulate", total=run_spec.n * run_spec.steps, at="")
        report = StepReport(run_spec.n, run_spec.steps, CHUNK, progress, task, lines=not err.is_terminal)
        # the time scan in segments for the bar, and for a log's lines when the run is one chunk (else
        # a line per chunk: the kernel's whole scan)
        segments = None if err.is_terminal or run_spec.n <= CHUNK else 1
        results = run(geom, tensors, run_spec, CHUNK, traces=traces, on_steps=report, segments=segments)
    out.mkdir(parents=True, exist_ok=True)
    for name in RUN_OUTPUTS:  # --force: the earlier run's files go, so none is read with this run's
        (out / name).unlink(missing_ok=True)
    # every table carries the run's provenance (map hash, version, starts, geodesic mode, parameters)
    tag = table_metadata(run_spec, spec.name, spec.sha256, jax_version=jax.__version__)
    _write_table(table, results, tag)
    if traces:
        _write_table(out / ("traces.csv" if args.csv else "traces.parquet"), _trace_rows(traces, run_spec), tag)
    summary = {**run_record(run_spec, spec, meta), **summarise(results, run_spec)}
    (out / "summary.json").write_text(json.dumps(summary, indent=1) + "\n")
    s = summary
    print(f"{spec.name}: {s['escaped']}/{s['n']} escaped, P(escape) = {s['escape_prob']:.4f} "
          f"[{s['ci_low']:.4f}, {s['ci_high']:.4f}], S-empty rate {s['s_empty_rate']:.4f}; wrote {table} and "
          f"{out / 'summary.json'}")
    if s["escaped"]:
        kinds = ", ".join(f"{v['escaped']} {k}" for k, v in s["by_kind"].items())
        causes = ", ".join(f"{v} {c}" for c, v in s["first_s_empty_cause"].items() if v)
        print(f"  escapes: {kinds}; {s['escaped_in_s_before']} right after a step in the "
              f"{'guarded ' if run_spec.guard == 'eq31' else ''}S set, {s['counterexamples']} of them with every "
              f"slack ≥ 0; first S-empty causes: {causes or 'none'}")
    return 0


def _trace_rows(traces: dict, run_spec) -> dict:
    """(n, m) trace arrays as ``pe_jax.simulate.run`` fills them (their "step": 0, the start, then
    every stride) → long columns: one row per trajectory and recorded step."""
    n, m = traces["E_x"].shape
    rows = {"trajectory": np.repeat(np.arange(n), m), "step": np.asarray(traces["step"]).reshape(-1)}
    rows["time"] = rows["step"] * run_spec.dt
    rows.update({c: v.reshape(-1) for c, v in traces.items() if c != "step"})
    return rows


def _write_table(path: Path, results: dict, metadata: dict | None = None) -> None:
    """A table as CSV (a ``trajectory`` index first unless it has one) or Parquet, the Parquet one
    with ``metadata`` (str → str, ``sims.stats.table_metadata``) in its schema; a CSV has no place
    for it: summary.json next to it holds the same."""
    if path.suffix == ".csv":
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

    cols = results if "trajectory" in results else {"trajectory": np.arange(len(results["escaped"])), **results}
    pq.write_table(pa.table(cols, metadata=metadata), path)


def cmd_bench(args) -> int:
    import jax

    from pe_jax.simulate import cached_tensors, time_batch

    spec = load(args.map, quiet=args.json)
    geom = build(spec, quiet=args.json)
    vp, ve = (args.vp, args.ve) if args.vp and args.ve else (spec.scenario().vp, spec.scenario().ve) if spec.scenarios else (1.0, 1.0)
    t0 = time.perf_counter()
    tensors, _ = cached_tensors(geom, vp, ve, field=args.geodesic == "field")
    tensors_s = time.perf_counter() - t0
    rng = np.random.default_rng(args.seed)
    E0, P0 = random_starts(geom, args.n, rng)
    run_spec = run_spec_from(args, vp, ve)
    keys = jax.random.split(jax.random.key(args.seed), args.n)

    def measure(spec_):
        """(median run seconds, first call's seconds, kernel tensors, dtype, median start seconds) of
        the batch under ``spec_``."""
        return time_batch(geom, tensors, spec_, E0, P0, keys, args.repeats)

    run_s, first, t, dtype, start_s = measure(run_spec)
    updates = args.n * args.steps / run_s
    guard = {}
    if run_spec.guard == "eq31":
        # the guard's cost, measured in the same process against the thesis' S set on the same starts
        base_s, _, _, _, base_start_s = measure(run_spec.replace(guard="none"))
        guard = {"unguarded_updates_per_s": args.n * args.steps / base_s, "guard_cost": run_s / base_s,
                 "guard_step_cost": (run_s - start_s) / max(base_s - base_start_s, 1e-9),
                 "guard_tensor_mb": (np.asarray(t.guard_values).nbytes + np.asarray(t.region_edges).nbytes
                                     + np.asarray(t.reflex_region_dist).nbytes) / 2**20}
    # the reference on a few trajectories, same starts and speeds
    omega = compute_omega(geom, vp / ve)
    ref = Reference(geom, omega, run_spec.replace(steps=args.ref_steps))
    t0 = time.perf_counter()
    for i in range(args.ref_trajectories):
        ref.run(E0[i], P0[i], 0.0, rng.standard_normal(args.ref_steps))
    ref_updates = args.ref_trajectories * args.ref_steps / (time.perf_counter() - t0)
    out = {
        "map": spec.name, "n": args.n, "steps": args.steps, "evader": args.evader, "pursuer": args.pursuer,
        "geodesic": args.geodesic, "headings": args.n_headings, "evader_headings": args.evader_headings,
        "tensors_s": tensors_s, "pe_jax_version": pe_jax.__version__,
        "dtype": str(dtype), "device": jax.devices()[0].device_kind,
        "devices": len(t.edges.sharding.device_set),  # the batch was sharded over these (pe_jax.simulate)
        "updates_per_s": updates, "run_s": run_s, "compile_s": max(first - run_s, 0.0),
        # the start's accounting apart (with the guard, the exact eq. 3.1 guard at t = 0: README,
        # "The guarded figure times the start as well") and the rate of the steps alone
        "start_s": start_s, "start_ms_per_trajectory": 1e3 * start_s / args.n,
        "step_updates_per_s": args.n * args.steps / max(run_s - start_s, 1e-9),
        "reference_updates_per_s": ref_updates, "ratio": updates / ref_updates,
        "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
        "xla_flags": os.environ.get("XLA_FLAGS", ""), "guard": run_spec.guard, **guard,
    }
    if args.json:
        json.dump(out, sys.stdout)
        sys.stdout.write("\n")
    else:
        print(f"{spec.name}: {updates:,.0f} S-set updates/s ({args.evader} vs {args.pursuer}, {args.geodesic} geodesics, "
              f"N={args.n}, T={args.steps}, {out['dtype']}, "
              f"{out['device']}), reference {ref_updates:,.1f}/s, ratio {out['ratio']:,.0f}; the steps alone "
              f"{out['step_updates_per_s']:,.0f}/s, the start {out['start_ms_per_trajectory']:.3f} ms a trajectory; compile "
              f"{out['compile_s']:.1f} s; peak RSS {out['peak_rss_mb']:.0f} MB; XLA_FLAGS={out['xla_flags']!r}")
        if guard:
            print(f"  guard eq31: {guard['guard_cost']:.2f}× the run of the thesis' S set, {guard['guard_step_cost']:.2f}× "
                  f"its steps ({guard['unguarded_updates_per_s']:,.0f} updates/s unguarded, same starts); "
                  f"guard tensors {guard['guard_tensor_mb']:.0f} MB")
    return 0


# ----------------------------------------------------------------------------------------------


def cmd_figures(args) -> int:
    """Pictures of a `pe-jax simulate` run directory: Fig. 4.3-style threat times, S-set snapshots, a GIF,
    trajectories on the map and their GeoJSON and per-step export. File names carry the trajectory
    numbers they show (sims.figures.figure_name)."""
    from pe_jax.simulate import cached_tensors
    from sims import figures as FG
    from sims import trajectories as TJ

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
    many = args.trajectories is not None or args.indices is not None or args.geojson
    # the threat-time curves unless only the map of trajectories or the export was asked for
    threat = not many or args.trajectory is not None or bool(args.snapshots) or args.gif
    if table is None:
        raise PeJaxError(f"{run_dir} has no trajectories table: is it an output directory of pe-jax simulate?")
    if traces_file is None and threat:
        raise PeJaxError(f"{run_dir} has no traces: rerun pe-jax simulate with --trace-stride K")
    # every check before the first picture is written: a refused run writes nothing
    k = args.trajectory or 0
    steps = _snapshot_steps(args.snapshots) if args.snapshots else []
    cols = FG._read_table(table)
    order = np.argsort(np.asarray(cols["trajectory"]), kind="stable")
    results = {c: np.asarray(v)[order] for c, v in cols.items() if c != "trajectory"}
    n = len(results["escape_step"])
    if not 0 <= k < n:
        raise PeJaxError(f"--trajectory {k}: the run has trajectories 0..{n - 1}")
    picked = None
    if many:
        option = "--indices" if args.indices is not None else "--trajectories"
        try:
            picked = (np.asarray(TJ.parse_indices(args.indices)) if args.indices is not None
                      else TJ.pick_trajectories(results, args.trajectories or TJ.MAX_TRAJECTORIES))
        except PeJaxError as e:
            raise PeJaxError(f"{option}: {e}") from None
        if (picked >= n).any():
            raise PeJaxError(f"--indices {args.indices}: the run has trajectories 0..{n - 1}")
    picture = args.trajectories is not None or (args.indices is not None and not args.geojson)
    outs = [run_dir / FG.figure_name("threat_times", args.trajectory)] if threat else []
    if args.snapshots:
        outs.append(run_dir / FG.figure_name("snapshots", k))
    if args.gif:
        outs.append(run_dir / FG.figure_name("animation", k, ".gif"))
    if picture:
        outs.append(run_dir / FG.figure_name("trajectories", picked))
    if args.geojson:
        outs += [run_dir / FG.figure_name("trajectories", picked, ".geojson"),
                 run_dir / FG.figure_name("steps", picked, table.suffix)]
    for o in outs:
        refuse_overwrite(o, args.force)
    if (args.snapshots or args.gif) and spec_run.trace_stride != 1:
        raise PeJaxError("snapshots and GIFs need every step: rerun pe-jax simulate with --trace-stride 1")
    geom = tensors = None
    if args.snapshots or args.gif or many:
        # the map by its file where the run recorded one (a map of one's own), else by its name
        source = summary.get("map_source")
        geom = build(load(source if source and Path(source).is_file() else summary["map"]))
        if geom.spec.sha256 != summary["map_sha256"]:
            raise PeJaxError(f"the map '{summary['map']}' has changed since this run (its SHA-256 differs)")
    if args.snapshots or args.gif or (many and traces_file is None):  # the kernel's tensors, as the run built them
        tm = summary.get("tensors") or {}
        tensors, _ = cached_tensors(geom, spec_run.vp, spec_run.ve, tm.get("method") or "fixedpoint",
                                    tm.get("paths") or "tree", tm.get("spacing_arg", tm.get("spacing")),
                                    field=spec_run.geodesic == "field")
    traces = FG.load_traces(traces_file) if traces_file is not None else None
    if threat:
        FG.plot_threat_times(traces, spec_run.dt, outs[0], trajectory=args.trajectory,
                             escape_step=results["escape_step"], stride=spec_run.trace_stride)
    if args.snapshots or args.gif:
        E0 = np.stack([results["E0_x"], results["E0_y"]], axis=-1)
        P0 = np.stack([results["P0_x"], results["P0_y"]], axis=-1)
        E_path, P_path = FG.paths_from_traces(traces, E0, P0)
        if args.snapshots:
            FG.draw_snapshots(geom, tensors, spec_run, E_path[k], P_path[k], steps, outs[int(threat)],
                              results=results, which=k)
        if args.gif:
            FG.animate(geom, tensors, spec_run, E_path[k], P_path[k], outs[int(threat) + bool(args.snapshots)],
                       results=results, which=k)
    if many:
        with status("trajectories on the map" + ("" if traces is not None else " (rerun with traces)")):
            paths = TJ.trajectory_paths(geom, results, picked, traces=traces, spec=spec_run, tensors=tensors)
        if picture:
            TJ.draw_trajectories(geom, results, outs[-3 if args.geojson else -1], spec=spec_run, paths=paths)
        if args.geojson:
            from sims.stats import PROVENANCE_KEYS, table_metadata

            # the run's own record (simulate's summary.json), not a re-derivation
            meta = {key: summary[key] for key in (*PROVENANCE_KEYS, "map_source", "jax_version", "parameters", "seed",
                                                  "tensors") if key in summary}
            TJ.write_geojson(paths, outs[-2], meta)
            _write_table(outs[-1], TJ.step_table(paths),
                         table_metadata(spec_run, summary["map"], summary["map_sha256"],
                                        trajectories=[int(i) for i in paths.indices], paths_from=paths.source))
    print("wrote " + ", ".join(str(o) for o in outs))
    return 0


def _snapshot_steps(text: str) -> list[int]:
    """--snapshots '0,50,100' → [0, 50, 100]."""
    try:
        steps = [int(x) for x in text.split(",")]
    except ValueError:
        raise PeJaxError(f"--snapshots: '{text}' is not comma-separated whole steps, e.g. 0,50,100") from None
    if any(x < 0 for x in steps):
        raise PeJaxError(f"--snapshots: steps must be ≥ 0, got {text}")
    return steps


def cmd_reproduce(args) -> int:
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
        with status(f"reproducing {name}", enabled=not args.json):
            data = R.run(name, out, quick=args.quick)
        if args.json:
            json.dump(data, sys.stdout, default=R._json_default)
            sys.stdout.write("\n")
        else:
            print(f"{name}: wrote {out / 'report.md'} ({data['wall_s']:.1f} s)")
    return 0


def add_parsers(sub) -> None:
    """Register the simulating commands on an argparse subparsers object."""

    def speed_options(p):
        p.add_argument("--vp", type=positive_float, default=None, help="pursuer speed (default: the scenario's)")
        p.add_argument("--ve", type=positive_float, default=None, help="evader speed (default: the scenario's)")

    p = sub.add_parser("simulate", help="simulate N trajectories; write a per-trajectory table and a summary")
    add_map_argument(p)
    speed_options(p)
    add_run_options(p)
    add_start_options(p)
    add_tensor_options(p)
    p.add_argument("--tensors", default=None, metavar="FILE.npz", help="use tensors saved by `pe-jax precompute`")
    p.add_argument("-o", "--output", required=True, metavar="DIR")
    p.add_argument("--csv", action="store_true", help="write trajectories.csv instead of Parquet")
    p.add_argument("--trace-stride", type=count, default=default("trace_stride"), metavar="K",
                   help="also write traces.parquet: E, P and the most urgent threat's t_e, t_pe every K steps")
    p.add_argument("--force", action="store_true", help="overwrite results in DIR")
    p.set_defaults(func=cmd_simulate)

    p = sub.add_parser("bench", help="S-set pursuer updates per second: the JAX kernel against the plain reference")
    add_map_argument(p)
    speed_options(p)
    add_run_options(p, evader="adversary", steps=50)
    p.add_argument("--repeats", type=positive_int, default=3, help="timed runs after compilation (median reported)")
    p.add_argument("--ref-trajectories", type=positive_int, default=2)
    p.add_argument("--ref-steps", type=positive_int, default=20)
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=cmd_bench)

    p = sub.add_parser("figures", help="pictures of a simulate run with traces: t_e/t_pe of the most urgent "
                                       "threat (Fig. 4.3), S-set snapshots (Fig. 6.1), an animated GIF, "
                                       "trajectories on the map and their GeoJSON export")
    p.add_argument("run_dir", metavar="DIR", help="an output directory of pe-jax simulate --trace-stride K")
    p.add_argument("--trajectory", type=count, default=None,
                   help="one trajectory (default: the median and 10-90 %% band over all)")
    p.add_argument("--snapshots", default=None, metavar="STEPS", help="comma-separated steps, e.g. 0,50,100 "
                   "(needs --trace-stride 1)")
    p.add_argument("--gif", action="store_true", help="also an animated GIF of the trajectory")
    p.add_argument("--trajectories", type=positive_int, default=None, metavar="K",
                   help="K trajectories on the map (trajectories-tI-J-….png), a mix of escaped type 2, type 1 "
                        "and not escaped; without traces in DIR they are rerun")
    p.add_argument("--indices", default=None, metavar="I,J,...",
                   help="which trajectories --trajectories and --geojson show (default: the mix)")
    p.add_argument("--geojson", action="store_true",
                   help="export those trajectories: trajectories-t….geojson (a LineString per player, results as "
                        "properties) and steps-t….parquet/.csv (one row per trajectory and traced step)")
    p.add_argument("--force", action="store_true", help="overwrite existing pictures")
    p.set_defaults(func=cmd_figures)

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
