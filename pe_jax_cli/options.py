"""The options every simulating command shares (``simulate``, ``sweep``, ``bench``), added by one
function, with their defaults read from :class:`pe_jax.spec.RunSpec`.

Policy names come from the kernel's registries (:data:`pe_jax.kernel.EVADER_POLICIES`,
:data:`pe_jax.kernel.PURSUER_POLICIES`). They are read when argparse first checks a value or prints
the choices, so building the parser does not import JAX (commands that do not simulate never load it).
"""

from __future__ import annotations

import argparse
import math

from pe_jax.spec import GEODESIC_MODES, GUARDS, START_MODES, RunSpec, default
from precompute.errors import PeJaxError

def _number(kind, test, what: str):
    """An argparse ``type``: ``kind`` (int or float) with ``test``; argparse reports a failure on one
    line naming the option (``what`` says what is allowed)."""

    def convert(text: str):
        try:
            v = kind(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"'{text}' is not {'a whole number' if kind is int else 'a number'}") from None
        if not (math.isfinite(v) and test(v)):
            raise argparse.ArgumentTypeError(f"'{text}' is not {what}")
        return v

    convert.__name__ = what  # argparse names the type in its messages
    return convert


positive_int = _number(int, lambda v: v >= 1, "a whole number ≥ 1")
count = _number(int, lambda v: v >= 0, "a whole number ≥ 0")
positive_float = _number(float, lambda v: v > 0, "a positive number")
nonnegative_float = _number(float, lambda v: v >= 0, "a number ≥ 0")
#: seeds are NumPy SeedSequence and JAX key seeds: 0 ≤ seed < 2⁶³
seed = _number(int, lambda v: 0 <= v < 2**63, "a seed in [0, 2⁶³)")

MAP_HELP = "a .geojson/.wkt file, or the name of a bundled map (l_shape, spike, zigzag4, pillar5, office58, ...)"


class PolicyNames:
    """argparse ``choices`` read from a kernel registry on first use (``which``: "evader" or "pursuer")."""

    def __init__(self, which: str):
        self.which = which

    def names(self) -> tuple[str, ...]:
        from pe_jax import kernel  # JAX: only once a policy name is checked or listed

        return tuple(kernel.EVADER_POLICIES if self.which == "evader" else kernel.PURSUER_POLICIES)

    def __contains__(self, name) -> bool:
        return name in self.names()

    def __iter__(self):
        return iter(self.names())


def add_map_argument(p: argparse.ArgumentParser) -> None:
    p.add_argument("map", metavar="MAP", help=MAP_HELP)


def add_run_options(p: argparse.ArgumentParser, *, repeatable_policies: bool = False, **defaults) -> None:
    """The run settings of RunSpec as options: policies, -n/--n, --steps, --dt, --seed, headings,
    noise, the geodesic mode and the waypoints. ``repeatable_policies``: --evader and --pursuer may be
    given several times (a sweep's pairs). ``defaults`` override RunSpec's for one command (bench
    runs 50 steps of the adversary), by field name."""
    d = lambda name: defaults.get(name, default(name))  # noqa: E731
    for side in ("evader", "pursuer"):
        # a metavar, so that argparse lists the names (and so imports the kernel) only for --help
        p.add_argument(f"--{side}", action="append" if repeatable_policies else "store", choices=PolicyNames(side),
                       default=None if repeatable_policies else d(side), metavar=side.upper(),
                       help=f"{side} policy: %(choices)s (default {d(side)})"
                            + ("; repeatable, every evader meets every pursuer" if repeatable_policies else ""))
    p.add_argument("-n", "--n", dest="n", type=positive_int, default=d("n"), help=f"trajectories (default {d('n')})")
    p.add_argument("--steps", type=positive_int, default=d("steps"),
                   help=f"time steps T per trajectory (default {d('steps')})")
    p.add_argument("--dt", type=positive_float, default=d("dt"), help=f"time step (default {d('dt')})")
    p.add_argument("--seed", type=seed, default=d("seed"), help=f"seed (default {d('seed')})")
    p.add_argument("--headings", dest="n_headings", type=positive_int, default=d("n_headings"), metavar="K",
                   help=f"pursuer candidate headings K (default {d('n_headings')})")
    p.add_argument("--evader-headings", type=positive_int, default=d("evader_headings"), metavar="H",
                   help=f"adversary headings H (default {d('evader_headings')})")
    p.add_argument("--turn-sigma", type=nonnegative_float, default=d("turn_sigma"), metavar="SIGMA",
                   help=f"random-walk heading noise per step, rad (default {d('turn_sigma')})")
    p.add_argument("--geodesic", choices=GEODESIC_MODES, default=d("geodesic"),
                   help="field: S-set geodesics from the distance field (error ≤ √2·h, fast; default); "
                        "exact: visibility against every edge (docs/step.md to the letter, slow)")
    p.add_argument("--guard", choices=GUARDS, default=d("guard"),
                   help="none: the thesis' S set of eq. 5.1 (default); eq31: the guarded S set, also eq. 3.1 for every "
                        "escapable region (type-1 escapes; docs/step.md 'The eq. 3.1 guard')")
    p.add_argument("--waypoints", default=None, metavar="'X,Y X,Y ...'", help="the waypoints evader's route")


def add_start_options(p: argparse.ArgumentParser, fixed_start: bool = True) -> None:
    """Where trajectories start: a scenario, one fixed start (``fixed_start``) or drawn starts."""
    p.add_argument("--scenario", default=None, metavar="NAME",
                   help="start every trajectory at this scenario's positions (its speeds are the defaults)")
    if fixed_start:
        p.add_argument("--start", default=None, metavar="EX,EY,PX,PY",
                       help="start every trajectory at these evader and pursuer positions")
    p.add_argument("--starts", choices=START_MODES, default=default("starts"),
                   help="without --scenario: random starts with surveillance holding; eq31: also with eq. 3.1's "
                        "condition that the evader cannot escape at once; s_set: with the pursuer in the S set of "
                        "its start, P0 ∈ S(E0, P0); guarded: in the guarded S set of its start (eq. 5.1 and eq. 3.1)")


def add_tensor_options(p: argparse.ArgumentParser) -> None:
    """How the map tensors' Ω-borders are built."""
    p.add_argument("--method", choices=["thesis", "fixedpoint"], default="fixedpoint", help="how Ω is built")
    p.add_argument("--paths", default="tree", metavar="tree|simple:H", help="escape paths for --method thesis")
    p.add_argument("--spacing", type=positive_float, default=None, metavar="S", help="ray sample spacing (map units)")


def run_spec_from(args, vp: float, ve: float, **overrides) -> RunSpec:
    """The RunSpec an argparse namespace of :func:`add_run_options` (and :func:`add_start_options`)
    describes, at speeds vp, ve; ``overrides`` set other fields (a sweep's pair)."""
    fields = {
        "vp": vp, "ve": ve, "dt": args.dt, "steps": args.steps, "n": args.n, "seed": args.seed,
        "evader": args.evader, "pursuer": args.pursuer, "n_headings": args.n_headings,
        "turn_sigma": args.turn_sigma, "geodesic": args.geodesic, "evader_headings": args.evader_headings,
        "guard": args.guard,
        "waypoints": parse_waypoints(args.waypoints),
        "scenario": getattr(args, "scenario", None), "starts": getattr(args, "starts", default("starts")),
        "trace_stride": getattr(args, "trace_stride", default("trace_stride")),
        "start": parse_start(getattr(args, "start", None)),
    }
    fields.update(overrides)
    return RunSpec(**fields)


def parse_waypoints(text: str | None) -> tuple:
    """The command line's 'x,y x,y ...' (or ';'-separated) → ((x, y), ...)."""
    if not text:
        return ()
    out = []
    for item in text.replace(";", " ").split():
        parts = item.split(",")
        try:
            if len(parts) != 2:
                raise ValueError
            x, y = float(parts[0]), float(parts[1])
        except ValueError:
            raise PeJaxError(f"--waypoints: '{item}' is not a point x,y") from None
        if not (math.isfinite(x) and math.isfinite(y)):
            raise PeJaxError(f"--waypoints: '{item}' is not a finite point")
        out.append((x, y))
    return tuple(out)


def parse_start(text: str | None):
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
