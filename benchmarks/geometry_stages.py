"""Time per stage of the geometry (issue 2) and of the Ω-borders (issue 3); medians over repeats.

    python benchmarks/geometry_stages.py [--repeats 3] [--json out.json]

Prints a Markdown table for the README. These machines are shared and noisy: compare medians of
one run, not numbers across runs.
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import time

from precompute.build import build_geometry
from precompute.omega import compute_omega, enumerate_paths, leg_distances, path_counts
from sims.maps import resolve_map

GEOMETRY_MAPS = ["zigzag4", "office58", "comb"]
OMEGA_CASES = [  # (map, method, paths)
    ("zigzag4", "thesis", "tree"),
    ("zigzag4", "fixedpoint", None),
    ("office58_tree", "thesis", "tree"),
    ("office58_tree", "fixedpoint", None),
    ("office58", "fixedpoint", None),
    ("comb", "fixedpoint", None),
]


def median_of(fn, repeats):
    times, out = [], None
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times), out


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--ratio", type=float, default=1.1, help="Vp/Ve for the Ω cases")
    ap.add_argument("--json", default=None)
    args = ap.parse_args()
    report = {"python": platform.python_version(), "machine": platform.machine(), "geometry": {}, "omega": []}

    print("| map | " + " | ".join(["stage"]) + " | median s |")
    print("|---|---|---|")
    for name in GEOMETRY_MAPS:
        spec = resolve_map(name)
        runs = [build_geometry(spec).timings for _ in range(args.repeats)]
        med = {k: statistics.median(r[k] for r in runs) for k in runs[0]}
        report["geometry"][name] = med
        for k, v in med.items():
            print(f"| {name} | {k} | {v:.3f} |")

    print()
    print("| map | method | paths | count | leg distances s | enumeration + refinement s | Ω total s |")
    print("|---|---|---|---|---|---|---|")
    for name, method, paths in OMEGA_CASES:
        geom = build_geometry(resolve_map(name))
        t_legs, legs = median_of(lambda: leg_distances(geom), args.repeats)
        def run():
            ps = enumerate_paths(geom, paths) if method == "thesis" else None
            return ps, compute_omega(geom, args.ratio, method, paths or "tree", legs=legs, paths=ps)
        t_rest, (ps, res) = median_of(run, args.repeats)
        count = path_counts(ps)["total"] if ps is not None else f"{res.paths['taut_legs']} legs"
        row = {"map": name, "method": method, "paths": paths, "count": count, "leg_distances_s": t_legs,
               "refinement_s": t_rest, "total_s": t_legs + t_rest, "iterations": res.iterations}
        report["omega"].append(row)
        print(f"| {name} | {method} | {paths or '-'} | {count} | {t_legs:.3f} | {t_rest:.3f} | {t_legs + t_rest:.3f} |")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(report, f, indent=1)


if __name__ == "__main__":
    main()
