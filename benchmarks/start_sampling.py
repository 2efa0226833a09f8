"""Time to draw start states: uniform pairs with surveillance holding (``--starts random``) and pairs
that also satisfy eq. 3.1 (``--starts eq31``, :func:`precompute.starts.eq31_starts`); medians over
repeats, after one warm-up draw (which builds the per-map region tables).

    python benchmarks/start_sampling.py [--maps zigzag4 office58] [--n 1024 4096] [--repeats 3] [--json F]

Prints a Markdown table. These machines are shared and noisy: compare medians of one run.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time

import numpy as np

from precompute.starts import random_starts
from precompute.build import build_geometry
from precompute.starts import eq31_starts
from sims.maps import resolve_map


def median_seconds(fn, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--maps", nargs="+", default=["zigzag4", "office58"])
    ap.add_argument("--n", nargs="+", type=int, default=[1024, 4096])
    ap.add_argument("--vp", type=float, default=1.5, help="pursuer speed (eq. 3.1 depends on Vp/Ve)")
    ap.add_argument("--ve", type=float, default=1.0)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--json", help="also write the rows to this JSON file")
    args = ap.parse_args()

    rows = []
    for name in args.maps:
        geom = build_geometry(resolve_map(name))
        samplers = {
            "random": lambda n, rng: random_starts(geom, n, rng),
            "eq31": lambda n, rng: eq31_starts(geom, n, args.vp, args.ve, rng),
        }
        for kind, draw in samplers.items():
            draw(64, np.random.default_rng(0))  # warm-up: per-map tables
            for n in args.n:
                s = median_seconds(lambda: draw(n, np.random.default_rng(1)), args.repeats)
                rows.append({"map": name, "starts": kind, "n": n, "seconds": s, "pairs_per_s": n / s})
                print(f"{name:10s} {kind:6s} n={n:6d}  {s:7.2f} s  {n / s:9.0f} pairs/s", flush=True)

    print("\n| map | starts | n | seconds | pairs/s |\n|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['map']} | {r['starts']} | {r['n']} | {r['seconds']:.2f} | {r['pairs_per_s']:,.0f} |")
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"vp": args.vp, "ve": args.ve, "repeats": args.repeats, "rows": rows}, f, indent=2)


if __name__ == "__main__":
    main()
