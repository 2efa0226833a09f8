"""The commands on a map's geometry: ``info``, ``geodesic``, ``draw``, ``omega``, ``critical-ratio``
and ``precompute``. Only ``precompute`` needs JAX (for the distance field) and only ``draw`` needs
matplotlib; both are imported inside those commands so that the others start without them."""

from __future__ import annotations

import json
import sys
from pathlib import Path

from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TimeElapsedColumn, TimeRemainingColumn
from rich.table import Table

from pe_jax_cli.common import build, console, load, point, refuse_overwrite, speeds, status
from pe_jax_cli.options import add_map_argument, add_tensor_options, positive_float, positive_int, seed
from precompute.errors import PeJaxError
from precompute.omega import DIR_NAMES, compare_borders, compute_omega, critical_ratio, leg_distances
from precompute.maptensors import save_tensors


def coordinates(xy, scale: float) -> str:
    """(x, y) with as many decimals as resolve 1e-4 of the map's scale, whatever the offset: a map
    near (1000, -500) stays readable where 4 significant digits would print (1000, -500) for all."""
    import math

    decimals = max(0, math.ceil(-math.log10(1e-4 * scale))) if scale > 0 else 4
    return f"({float(xy[0]):.{decimals}f}, {float(xy[1]):.{decimals}f})"

def cmd_info(args) -> int:
    spec = load(args.map, quiet=args.json)
    geom = build(spec, quiet=args.json)
    if args.json:
        json.dump(geom.to_json(), sys.stdout)
        sys.stdout.write("\n")
        return 0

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
            sc.add_row(c.name, coordinates(c.evader, spec.tol.scale), coordinates(c.pursuer, spec.tol.scale),
                       f"{c.ve:.4g}", f"{c.vp:.4g}", f"{c.ratio:.4g}")
        out.print(sc)
    tt = Table("stage", "seconds", box=None)
    for k, v in geom.timings.items():
        tt.add_row(k, f"{v:.3f}")
    out.print(tt)
    if geom.cached_from:
        out.print(f"(geometry read from the cache, {geom.cached_from}: the times are those of its build; "
                  "`pe-jax cache clear` empties the cache)")
    return 0


def cmd_geodesic(args) -> int:
    spec = load(args.map, quiet=args.json)
    p = point(args.x1, args.y1, "the first point")
    q = point(args.x2, args.y2, "the second point")
    spec.require_inside(p, "the first point")
    spec.require_inside(q, "the second point")
    geom = build(spec, quiet=True)
    d, path = geom.geodesic.path(p, q)
    if args.json:
        json.dump({"distance": d, "path": path.tolist()}, sys.stdout)
        sys.stdout.write("\n")
    else:
        print(f"distance {d:.9g}")
        print("path " + " → ".join(f"({x:.6g}, {y:.6g})" for x, y in path))
    return 0


def cmd_draw(args) -> int:
    from sims.draw import draw_map, draw_omega, draw_steps, parse_path, parse_path_vertices, picture_format

    picture_format(args.output)  # a wrong extension is refused before anything is built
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
        ratio = speeds(args)
    spec = load(args.map)
    out = Path(args.output)
    refuse_overwrite(out, args.force)
    geom = build(spec)
    if overlay is None:
        if args.mvg_of is not None and not (0 <= args.mvg_of < geom.num_regions):
            raise PeJaxError(f"--mvg-of {args.mvg_of}: the map has regions 0..{geom.num_regions - 1}")
        draw_map(geom, out, mvg_of=args.mvg_of, rvg=args.rvg, labels=args.labels)
    elif args.omega:
        res = compute_omega(geom, ratio, args.method or "fixedpoint", args.paths or "tree", spacing=args.spacing)
        draw_omega(res, out, rvg=args.rvg, labels=args.labels)
        k = len(res.empty_states())
        print(f"{spec.name}: Vp/Ve = {ratio:.6g}, method {res.method}: {k} of {len(res.masks)} Ω-borders empty",
              file=sys.stderr)
    else:
        path = parse_path(geom, args.steps)
        draw_steps(geom, path, leg_distances(geom, args.spacing), ratio, out, rvg=args.rvg, labels=args.labels)
        print(f"{spec.name}: escape path {path} at Vp/Ve = {ratio:.6g}", file=sys.stderr)
    print(f"wrote {out}", file=sys.stderr)
    return 0


def _omega(args, geom, ratio):
    err = console()
    with Progress("[bold]Ω per path", BarColumn(), MofNCompleteColumn(), TimeRemainingColumn(),
                  console=err, transient=True, disable=args.json or not err.is_terminal) as progress:
        task = progress.add_task("paths", total=None)

        def on_progress(done: int, total: int) -> None:
            progress.update(task, completed=done, total=total)

        return compute_omega(geom, ratio, args.method, args.paths, spacing=args.spacing, on_progress=on_progress)


def cmd_omega(args) -> int:
    ratio = speeds(args)
    spec = load(args.map, quiet=args.json)
    geom = build(spec, quiet=args.json)
    res = _omega(args, geom, ratio)
    res.timings = {**{f"geometry: {k}": v for k, v in geom.timings.items()}, **res.timings}
    comparison = None
    if args.compare:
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

    out = Console(highlight=False)
    out.print(f"[bold]{spec.name}[/bold]  Vp/Ve = {ratio:.6g}  method {res.method}  spacing {res.legs.spacing:.4g}")
    t = Table("vertex", "(x, y)", "dir", "prevention ray", "Ω-border", box=None)
    scale = spec.tol.scale
    for (v, d) in sorted(res.masks):
        ray = geom.prevention_ray(v, d)
        segs = res.segments((v, d))
        border = "[red]empty[/red]" if not segs else "; ".join(
            f"{coordinates(a, scale)}–{coordinates(b, scale)}" for a, b in segs)
        t.add_row(str(v), coordinates(geom.reflex[v].xy, scale), DIR_NAMES[d], f"→ {coordinates(ray.end, scale)}",
                  border)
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
            where = " at " + "–".join(coordinates(w, scale) for w in r["where"]) if r["where"] else ""
            out.print(f"  {r['vertex']}({r['direction']}): thesis keeps {r['only_in_outer']} more samples "
                      f"({r['length_difference']:.4g} map units){where}"
                      + (f", fixed point keeps {r['only_in_inner']} the thesis drops" if r["only_in_inner"] else ""))
    return 0


def cmd_critical_ratio(args) -> int:
    spec = load(args.map, quiet=args.json)
    geom = build(spec, quiet=args.json)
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
        names = ", ".join(f"{x['vertex']}({x['direction']}) at {coordinates(x['vertex_xy'], spec.tol.scale)}"
                          for x in collapsing)
        print(f"below it ({c.below:.6g}) these Ω-borders are empty: {names}")
    return 0


def cmd_precompute(args) -> int:
    import jax

    from pe_jax.simulate import map_tensors, with_field

    speeds(args)
    out = Path(args.output)
    refuse_overwrite(out, args.force)
    spec = load(args.map)
    geom = build(spec)
    with status("Ω-borders and tensors"):
        tensors, meta = map_tensors(geom, args.vp, args.ve, args.method, args.paths, args.spacing)
    jax.config.update("jax_enable_x64", True)  # the field's node values in float64, like the rest of the file
    err = console()
    with Progress("[bold]distance field", BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(), console=err,
                  transient=True, disable=not err.is_terminal) as progress:
        task = progress.add_task("nodes", total=None)
        tensors = with_field(geom, tensors, lambda done, total: progress.update(task, completed=done, total=total))
    meta["field_h"] = float(tensors.field_frame[2])
    save_tensors(out, tensors, meta)
    print(f"wrote {out} ({spec.name}, Vp/Ve = {args.vp / args.ve:.6g}, {tensors.num_regions} regions, "
          f"{tensors.num_reflex} reflex vertices)", file=sys.stderr)
    return 0


def cmd_generate(args) -> int:
    from precompute.mapio import parse_map
    from sims.maps.generate import generate

    out = Path(args.output)
    refuse_overwrite(out, args.force)
    m = generate(args.kind, args.reflex, args.seed, name=args.name or out.stem)
    text = m.geojson()
    spec = parse_map(text, fmt="geojson", name=m.name)  # what a later command reads, validated now
    out.write_text(text)
    plan = ", ".join(f"{k} {v}" for k, v in m.plan.items() if k not in ("kind", "seed"))
    print(f"wrote {out}: {args.kind}, {plan}; scale {spec.tol.scale:g} m", file=sys.stderr)
    return 0


def add_parsers(sub) -> None:
    """Register the geometry commands on an argparse subparsers object."""
    p = sub.add_parser("info", help="summary of a map's geometry: reflex vertices, regions, graphs, timings")
    add_map_argument(p)
    p.add_argument("--json", action="store_true", help="print one JSON object instead of tables")
    p.set_defaults(func=cmd_info)

    p = sub.add_parser("generate", help="write a seeded office floor or gallery with a given number of reflex vertices")
    p.add_argument("kind", choices=("office", "gallery"),
                   help="office: an atrium and single-loaded wings of offices behind doors; gallery: a hall "
                        "with exhibit walls (holes)")
    p.add_argument("--reflex", type=positive_int, required=True, metavar="R", help="the number of reflex vertices")
    p.add_argument("--seed", type=seed, default=0, help="the layout's seed (default 0)")
    p.add_argument("--name", default=None, help="the map's name (default: the file's stem)")
    p.add_argument("-o", "--output", required=True, metavar="FILE.geojson")
    p.add_argument("--force", action="store_true", help="overwrite FILE.geojson if it exists")
    p.set_defaults(func=cmd_generate)

    p = sub.add_parser("geodesic", help="shortest path inside the map between two points")
    add_map_argument(p)
    for name in ("x1", "y1", "x2", "y2"):
        p.add_argument(name, metavar=name.upper())
    p.add_argument("--json", action="store_true", help='print {"distance": d, "path": [[x, y], ...]}')
    p.set_defaults(func=cmd_geodesic)

    p = sub.add_parser("draw", help="draw the map with its regions, reflex vertices, rays and RVG; its "
                                   "Ω-borders (--omega) or one path's refinement (--steps)")
    add_map_argument(p)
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
    p.add_argument("--vp", type=positive_float, default=None, help="pursuer speed (with --omega or --steps)")
    p.add_argument("--ve", type=positive_float, default=None, help="evader speed (with --omega or --steps)")
    p.add_argument("--method", choices=["thesis", "fixedpoint"], default=None,
                   help="with --omega: thesis (per-path refinement, Algorithms 1-3) or fixedpoint (default)")
    p.add_argument("--paths", default=None, metavar="tree|simple:H",
                   help="with --omega --method thesis: escape paths, tree (default) or simple:H")
    p.add_argument("--spacing", type=positive_float, default=None, metavar="S",
                   help="with --omega or --steps: sample spacing along the rays in map units "
                        "(default: 1/200 of the longer side of the map's minimum-area rectangle)")
    p.set_defaults(func=cmd_draw)

    def omega_options(p, speeds: bool):
        add_map_argument(p)
        if speeds:
            p.add_argument("--vp", type=positive_float, required=True, help="pursuer speed")
            p.add_argument("--ve", type=positive_float, required=True, help="evader speed")
        p.add_argument("--method", choices=["thesis", "fixedpoint"], default="fixedpoint",
                       help="thesis: per-path refinement (Algorithms 1-3); fixedpoint: greatest fixed point "
                            "over (vertex, direction) states, any RVG (default)")
        p.add_argument("--paths", default="tree", metavar="tree|simple:H",
                       help="escape paths for --method thesis: tree (the thesis' enumeration, tree RVG) or "
                            "simple:H (all taut simple paths of at most H vertices, cycles included)")
        p.add_argument("--spacing", type=positive_float, default=None, metavar="S",
                       help="sample spacing along the rays in map units (default: 1/200 of the longer side of the map's minimum-area rectangle)")
        p.add_argument("--json", action="store_true", help="print one JSON object")

    p = sub.add_parser("omega", help="Ω-borders at a speed pair: per (vertex, direction) the part of its prevention ray")
    omega_options(p, speeds=True)
    p.add_argument("--compare", action="store_true",
                   help="also run the other method and report per (v, δ) where the fixed point and the thesis differ")
    p.set_defaults(func=cmd_omega)

    p = sub.add_parser("critical-ratio", help="least Vp/Ve at which no Ω-border is empty (bisection)")
    omega_options(p, speeds=False)
    p.add_argument("--resolution", type=positive_float, default=1e-3, help="bisection resolution on Vp/Ve (default 1e-3)")
    p.set_defaults(func=cmd_critical_ratio)

    p = sub.add_parser("precompute", help="build the map tensors for a speed pair and save them (.npz)")
    add_map_argument(p)
    p.add_argument("--vp", type=positive_float, required=True, help="pursuer speed")
    p.add_argument("--ve", type=positive_float, required=True, help="evader speed")
    p.add_argument("-o", "--output", required=True, metavar="FILE.npz")
    p.add_argument("--force", action="store_true", help="overwrite FILE.npz if it exists")
    add_tensor_options(p)
    p.set_defaults(func=cmd_precompute)
