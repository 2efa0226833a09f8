"""``pe-jax verify MAP``: the thesis' guarantee checked at scale against the guarded S-set pursuer
(:func:`sims.verify.verify_map`), with a progress display and a short table at the end.

JAX and matplotlib are imported by the verification when it runs, not by building the parser.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn
from rich.table import Table

from pe_jax.spec import default
from pe_jax_cli.common import console, load
from pe_jax_cli.options import MAP_HELP, PolicyNames, count, positive_float, positive_int, seed
from precompute.errors import PeJaxError
from sims import verify as V
from sims.sweep import parse_ratios

DEFAULT_DIR = "out/verify"


def _ints(text: str, what: str) -> tuple[int, ...]:
    try:
        vals = tuple(int(x) for x in text.split(",") if x.strip())
    except ValueError:
        raise PeJaxError(f"{what}: '{text}' is not a comma list of whole numbers, e.g. 16,32,64") from None
    if not vals or any(v < 1 for v in vals):
        raise PeJaxError(f"{what}: give whole numbers ≥ 1, got '{text}'")
    return vals


def add_parser(sub):
    """Register ``pe-jax verify`` on an argparse subparsers object (``func=cmd_verify``)."""
    p = sub.add_parser(
        "verify", help="check the guarantee: escapes of the guarded S-set pursuer by kind and cause, every "
                       "counterexample drawn, refinement in Δt and K",
        description="Per ratio (Ve = 1, Vp = ratio; default: the critical ratio + 0.1, 1.5, 2, 3) and evader, "
                    "N trajectories against the guarded S-set pursuer (s_set, guard eq31) from guarded starts. "
                    "A counterexample is an escape right after a step in the guarded S set with slack ≥ 0. "
                    "Counterexamples and a sample of other escapes are rerun at Δt/2, Δt/4 and with other K; "
                    "the first --refine-n trajectories of every point are rerun at Δt/2 and Δt/4. DIR gets "
                    "report.md, verify.json, escapes.csv and counterexample-*.png.")
    p.add_argument("map", metavar="MAP", help=MAP_HELP)
    p.add_argument("--ratios", default=None, metavar="R1,R2,...|START:STOP:STEP",
                   help="Vp/Ve values (default: the map's critical ratio + 0.1, then 1.5, 2, 3)")
    p.add_argument("--evader", action="append", choices=PolicyNames("evader"), default=None, metavar="EVADER",
                   help=f"evader policy, repeatable: %(choices)s (default {', '.join(V.DEFAULT_EVADERS)})")
    p.add_argument("-n", "--n", dest="n", type=positive_int, default=10000, help="trajectories per ratio and evader (default 10000)")
    p.add_argument("--steps", type=positive_int, default=default("steps"), help=f"time steps T (default {default('steps')})")
    p.add_argument("--dt", type=positive_float, default=default("dt"), help=f"time step (default {default('dt')})")
    p.add_argument("--seed", type=seed, default=default("seed"), help=f"seed (default {default('seed')})")
    p.add_argument("--headings", dest="n_headings", type=positive_int, default=default("n_headings"), metavar="K",
                   help=f"pursuer candidate headings K (default {default('n_headings')})")
    g = p.add_argument_group("refinement")
    g.add_argument("--refine-n", type=count, default=1000, metavar="N",
                   help="trajectories per point rerun as a whole at Δt/2 and Δt/4 (default 1000; 0: none)")
    g.add_argument("--refine-sample", type=count, default=50, metavar="M",
                   help="besides the counterexamples, up to M other escapes per point rerun alone (default 50)")
    g.add_argument("--refine-factors", default=",".join(map(str, V.REFINE_FACTORS)), metavar="F1,F2",
                   help="Δt divided by these, steps multiplied (default 2,4)")
    g.add_argument("--refine-headings", default=",".join(map(str, V.REFINE_HEADINGS)), metavar="K1,K2,...",
                   help="pursuer heading counts of the single-trajectory reruns (default 16,32,64)")
    g.add_argument("--no-exact", action="store_true", help="do not rerun the counterexamples with exact geodesics")
    p.add_argument("--draw", type=count, default=12, metavar="D", help="draw at most D counterexamples (default 12)")
    p.add_argument("-o", "--output", default=None, metavar="DIR", help=f"output directory (default {DEFAULT_DIR}/MAP)")
    p.add_argument("--force", action="store_true", help="overwrite verify's outputs in DIR")
    p.add_argument("--resume", action="store_true",
                   help="go on with an interrupted run in DIR (same parameters): its finished points are reused")
    p.set_defaults(func=cmd_verify)
    return p


class RichReporter(V.Reporter):
    """Two bars on stderr: the (ratio, evader) points, and the trajectories of the kernel run at hand;
    without a terminal (a log), one line per point and run instead."""

    def __init__(self, progress: Progress, log=None):
        self.progress = progress
        self.log = log
        self.t0 = time.perf_counter()
        self.points = progress.add_task("points", total=None)
        self.task = progress.add_task("", total=None)

    def _line(self, text):
        if self.log is not None:
            self.log.print(f"[{time.perf_counter() - self.t0:7.0f} s] {text}")

    def point(self, text, i, total):
        self._line(f"point {i + 1}/{total}: {text}")
        self.progress.update(self.points, description=f"[bold]{text}", completed=i, total=total)

    def run(self, text, total):
        self._line(f"  {text} ({total} trajectories)")
        self.progress.reset(self.task, description=text, total=total, completed=0)

    def advance(self, done):
        self.progress.update(self.task, completed=done)

    def note(self, text):
        self._line(f"  {text}")
        self.progress.reset(self.task, description=text, total=None, completed=0)


def cmd_verify(args) -> int:
    spec = load(args.map)
    plan = V.VerifyPlan(
        ratios=tuple(parse_ratios(args.ratios)) if args.ratios else (),
        evaders=tuple(dict.fromkeys(args.evader)) if args.evader else V.DEFAULT_EVADERS,
        n=args.n, steps=args.steps, dt=args.dt, seed=args.seed, n_headings=args.n_headings,
        refine_n=args.refine_n, sample=args.refine_sample, factors=_ints(args.refine_factors, "--refine-factors"),
        headings=_ints(args.refine_headings, "--refine-headings"), exact=not args.no_exact, draw=args.draw)
    plan.validate()
    out = Path(args.output) if args.output else Path(DEFAULT_DIR) / spec.name
    present = V.existing_outputs(out)
    if present and not (args.force or args.resume):  # before anything slow
        raise PeJaxError(f"{present[0]} exists; pass --force to overwrite it (or --resume to go on)")
    err = console()
    t0 = time.perf_counter()
    with Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(),
                  console=err, transient=True, disable=not err.is_terminal) as progress:
        log = None if err.is_terminal else Console(stderr=True, highlight=False, width=200)  # a log: lines
        data = V.verify_map(args.map, out, plan, force=args.force, resume=args.resume,
                            reporter=RichReporter(progress, log))
    tab = Table("Vp/Ve", "evader", "n", "escaped", "type 1", "type 2", "region", "threat", "guard", "CE",
                "CE outside W", "CE real", box=None, title=f"{data['map']}: escapes by kind and first S-empty cause")
    for p in data["points"]:
        t = p["tally"]
        tab.add_row(f"{p['ratio']:g}", p["evader"], str(t["n"]), str(t["escaped"]["count"]),
                    str(t["by_kind"]["type1"]["count"]), str(t["by_kind"]["type2"]["count"]),
                    *(str(t["by_cause"][c]["count"]) for c in ("region", "threat", "guard")),
                    str(t["counterexamples"]["count"]), str(t.get("counterexamples_evader_outside_w", 0)),
                    str(t["counterexamples_real"]))
    c = Console(highlight=False, width=None if sys.stdout.isatty() else 160)  # stdout: the results
    c.print(tab)
    c.print(f"verdict: {data['verdict']['kind']}: {data['verdict']['text']}")
    c.print(f"wrote {out / 'report.md'}, {out / 'verify.json'}, {out / 'escapes.csv'} "
            f"({sum(1 for _ in out.glob(V.PICTURE_GLOB))} pictures) in {time.perf_counter() - t0:.0f} s")
    return 0
