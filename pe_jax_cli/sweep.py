"""``pe-jax sweep``: a Monte Carlo sweep over Vp/Ve for policy pairs (:func:`sims.sweep.run_sweep`),
and its table of results.

Nothing here imports JAX, Dask or matplotlib: the sweep does when it runs (:mod:`sims.sweep`).
"""

from __future__ import annotations

import json
import time
from pathlib import Path

from rich.console import Console
from rich.table import Table

from pe_jax.spec import default
from pe_jax_cli.options import (add_map_argument, add_run_options, add_start_options, parse_waypoints, positive_float,
                                positive_int)
from precompute.errors import PeJaxError
from sims.sweep import parse_ratios, ratio_key, run_sweep


def add_parser(sub):
    """Register ``pe-jax sweep`` on an argparse subparsers object (``func=cmd_sweep``)."""
    p = sub.add_parser(
        "sweep", help="Monte Carlo sweep over Vp/Ve for policy pairs: summary.csv, per-trajectory tables, "
                      "plots; resumable",
        description="For each ratio r (vp = r·ve) and each evader × pursuer pair, simulate N trajectories with "
                    "the same seed. DIR gets summary.csv, runs/ratio=<r>/<evader>-vs-<pursuer>.parquet, "
                    "manifest.json, escape_probability.png, escape_time.png (the time to escape of the escaped "
                    "trajectories) and survival.png; every table records the map's SHA-256, the pe-jax version, "
                    "the starts and the geodesic mode. Rerunning into the same DIR skips "
                    "finished points; adding ratios or pairs keeps them; other changes need --force.")
    add_map_argument(p)
    p.add_argument("--ratios", required=True, metavar="START:STOP:STEP|R1,R2,...",
                   help="Vp/Ve values: a range with STOP included (e.g. 1.0:2.0:0.05) or a comma list")
    p.add_argument("--ve", type=positive_float, default=None, help="evader speed (default: the scenario's, else 1); "
                   "vp = ratio·ve")
    add_run_options(p, repeatable_policies=True)
    add_start_options(p, fixed_start=False)
    p.add_argument("-o", "--output", required=True, metavar="DIR")
    p.add_argument("--force", action="store_true",
                   help="if DIR holds a sweep with other parameters, delete its outputs and start over")
    ex = p.add_argument_group("where it runs (the numbers are the same on every executor, docs/cluster.md)")
    ex.add_argument("--executor", choices=["local", "dask"], default="local",
                    help="local: in this process (default); dask: tasks of (ratio, pair, trajectory chunk) on a "
                         "Dask cluster")
    where = ex.add_mutually_exclusive_group()
    where.add_argument("--scheduler", default=None, metavar="ADDRESS",
                       help="with --executor dask: the scheduler of a running cluster, e.g. tcp://host:8786")
    where.add_argument("--workers", type=positive_int, default=None, metavar="N",
                       help="with --executor dask and no --scheduler: start a local cluster of N worker processes "
                            "(default: one per CPU core)")
    ex.add_argument("--chunk", type=positive_int, default=None, metavar="C",
                    help="trajectories per task and kernel batch (default 4096)")
    p.set_defaults(func=cmd_sweep)
    return p


def cmd_sweep(args) -> int:
    ratios = parse_ratios(args.ratios)  # before anything slow: a typo fails at once
    if args.scenario is not None and args.starts != default("starts"):
        raise PeJaxError(f"--starts {args.starts} draws starts; --scenario starts every trajectory at the "
                         "scenario's positions (give one of them)")
    evaders = list(dict.fromkeys(args.evader or [default("evader")]))
    pursuers = list(dict.fromkeys(args.pursuer or [default("pursuer")]))
    pairs = [(e, p) for e in evaders for p in pursuers]
    t0 = time.perf_counter()
    rows = run_sweep(args.map, ratios, pairs, args.n, args.steps, args.output, dt=args.dt, ve=args.ve,
                     seed=args.seed, scenario=args.scenario, starts=args.starts, geodesic=args.geodesic, guard=args.guard,
                     n_headings=args.n_headings, evader_headings=args.evader_headings, turn_sigma=args.turn_sigma,
                     waypoints=parse_waypoints(args.waypoints), force=args.force, progress=True,
                     executor=args.executor, scheduler=args.scheduler, workers=args.workers, chunk=args.chunk)
    wall = time.perf_counter() - t0
    out = Path(args.output)
    manifest = json.loads((out / "manifest.json").read_text())
    last = manifest["invocations"][-1]
    console = Console(highlight=False)
    tab = Table("Vp/Ve", "evader", "pursuer", "P(escape)", "95 % CI", "median t", "S-empty", box=None)
    for r in rows:
        med = "" if r["median_escape_time"] is None else f"{r['median_escape_time']:.3g}"
        tab.add_row(ratio_key(r["ratio"]), r["evader"], r["pursuer"], f"{r['escape_prob']:.3f}",
                    f"[{r['ci_low']:.3f}, {r['ci_high']:.3f}]", med, f"{r['s_empty_rate']:.3g}")
    console.print(tab)
    cr = manifest["critical_ratio"]["ratio"]
    on = last["executor"]
    where = "" if on["kind"] == "local" else f" on {on['workers']} Dask workers"
    console.print(f"{rows[0]['map']}: {len(rows)} points ({last['computed']} computed{where}, "
                  f"{last['skipped']} reused) "
                  f"in {wall:.1f} s; critical Vp/Ve (environment only) {cr if cr is not None else 'none'}; "
                  f"wrote {out / 'summary.csv'}, {out / 'runs'}/, {out / 'manifest.json'}, "
                  f"{out / 'escape_probability.png'}, {out / 'escape_time.png'}, {out / 'survival.png'}")
    return 0
