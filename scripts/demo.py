"""``make demo``: the main job on a bundled map, plus the geometry of every bundled map.

1. Two Monte Carlo sweeps over Vp/Ve on the spike map (the thesis' §4 example): 8 ratios × 2 policy
   pairs (the adversary and a random walk against the S-set pursuer) × 1024 trajectories from guarded
   starts (P_0 in the guarded S set of its start), once against the thesis' S-set pursuer
   (``OUT/sweep/``) and once against the guarded one (``--guard eq31``, ``OUT/sweep_guarded/``); each
   directory has ``summary.csv``, per-trajectory Parquet tables, a manifest,
   ``escape_probability.png`` and ``survival.png``; ``OUT/pursuers.png`` and ``OUT/pursuers.csv`` put
   both pursuers side by side. Rerunning resumes: finished points are reused.
2. ``pe-jax reproduce table-4.1`` into ``OUT/table-4.1/`` (Table 4.1 and Fig. 4.3, thesis beside ours).
3. Every bundled map's geometry drawn to ``OUT/maps/NAME.png`` and summarised in
   ``OUT/maps_summary.csv`` (counts, build time, map sha256, pe-jax version).
Creates OUT; deletes nothing it did not write.
"""

from __future__ import annotations

import argparse
import csv
import json
import sys
import time
from pathlib import Path

from rich import box
from rich.console import Console
from rich.table import Table

import pe_jax
from pe_jax.spec import default
from precompute.build import build_geometry
from sims import reproduce
from sims.draw import draw_map
from sims.maps import bundled_maps, resolve_map
from sims.sweep import run_sweep
from sims.sweep.plots import plot_escape_probability
from sims.sweep.tables import write_summary_csv

LABEL_MAX_REGIONS = 60  # label regions and reflex vertices only where the numbers stay legible


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path("out/demo"), help="output directory (created)")
    ap.add_argument("-n", type=int, default=1024, help="trajectories per ratio and pair")
    ap.add_argument("--steps", type=int, default=200)
    args = ap.parse_args(argv)
    console = Console(highlight=False)
    t0 = time.perf_counter()

    sweeps = {"thesis": ("none", args.out / "sweep"), "guarded": ("eq31", args.out / "sweep_guarded")}
    points = []
    for label, (guard, out) in sweeps.items():
        # force: the demo's own sweep folders start over where their manifest's parameters (the code's
        # fingerprint among them) differ, and are reused where they match
        rows = run_sweep("spike", "1.0:2.4:0.2", [("adversary", "s_set"), ("random_walk", "s_set")], args.n,
                         args.steps, out, starts="guarded", guard=guard, seed=0, force=True)
        points += [{**r, "pursuer": "s_set + eq. 3.1 guard" if guard == "eq31" else "s_set (thesis)"} for r in rows]
    write_summary_csv(args.out / "pursuers.csv", points)
    plot_escape_probability(points, args.out / "pursuers.png",
                            critical=json.loads((args.out / "sweep" / "manifest.json").read_text())["critical_ratio"])
    table = Table(title=f"spike: escape probability by t = {args.steps * default('dt'):g} (N = {args.n} per point, "
                        "guarded starts)", box=box.SIMPLE_HEAD)
    for col in ("Vp/Ve", "evader", "pursuer", "P(escape)", "95 % interval", "type 1", "type 2",
                "median escape time"):
        table.add_column(col, justify="right")
    for r in sorted(points, key=lambda r: (r["evader"], r["ratio"])):
        med = r["median_escape_time"]
        table.add_row(f"{r['ratio']:g}", r["evader"], r["pursuer"], f"{r['escape_prob']:.3f}",
                      f"[{r['ci_low']:.3f}, {r['ci_high']:.3f}]", str(r["escaped_type1"]), str(r["escaped_type2"]),
                      "" if med is None or med != med else f"{med:.2f}")
    console.print(table)
    console.print(f"wrote {args.out / 'pursuers.png'} and {args.out / 'pursuers.csv'}")
    rep = reproduce.run("table-4.1", args.out / "table-4.1")
    console.print(f"table-4.1: largest |error| at t = 0, 0.5, 1.0: "
                  f"{max(max(r['abs_err_t_e'], r['abs_err_t_pe']) for r in rep['rows'][:3]):.1e}; "
                  f"wrote {args.out / 'table-4.1' / 'report.md'}")

    maps_dir = args.out / "maps"
    maps_dir.mkdir(parents=True, exist_ok=True)

    rows = []
    for name in bundled_maps(large=False):
        spec = resolve_map(name)
        with console.status(f"{name}: geometry"):
            geom = build_geometry(spec)
        png = draw_map(geom, maps_dir / f"{name}.png", rvg=True, labels=geom.num_regions <= LABEL_MAX_REGIONS)
        rows.append({
            **geom.summary(),
            "total_seconds": geom.timings["total"],
            "sha256": spec.sha256,
            "pe_jax_version": pe_jax.__version__,
        })
        console.print(f"[dim]wrote {png}[/dim]")

    csv_path = args.out / "maps_summary.csv"
    with csv_path.open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)

    shown = {  # summary key → short column header (the CSV has every key)
        "name": "map", "reflex_vertices": "reflex", "bitangents": "bitang.",
        "regions": "regions", "ag_edges": "AG", "mvg_edges": "MVG", "rvg_edges": "RVG",
        "rvg_is_tree": "tree", "total_seconds": "s",
    }
    def cell(v) -> str:
        return f"{v:.2f}" if isinstance(v, float) else ("yes" if v else "no") if isinstance(v, bool) else str(v)

    cells = [[cell(r[k]) for k in shown] for r in rows]
    table = Table(title=f"bundled maps (pe-jax {pe_jax.__version__})", box=box.SIMPLE_HEAD,
                  collapse_padding=True, pad_edge=False)
    for i, (k, header) in enumerate(shown.items()):
        width = max(len(header), *(len(c[i]) for c in cells))
        table.add_column(header, justify="left" if k == "name" else "right", no_wrap=True, min_width=width)
    for c in cells:
        table.add_row(*c)
    console.print(table)
    console.print(f"wrote {csv_path} and {len(rows)} pictures in {maps_dir}")
    console.print(f"demo done in {time.perf_counter() - t0:.0f} s; results in {args.out}/")
    return 0


if __name__ == "__main__":
    sys.exit(main())
