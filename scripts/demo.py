"""``make demo``: the geometry of every bundled map, drawn and summarised.

For each bundled map: build its geometry (reflex vertices, inflection rays, bitangents, convex
partition, AG, MVG, RVG), draw it to ``OUT/maps/NAME.png`` (region and reflex-vertex numbers on the
small maps, the RVG drawn), and collect ``MapGeometry.summary()`` into ``OUT/maps_summary.csv``
with the build time, the map's sha256 and the pe-jax version. Creates OUT; deletes nothing.
Simulation results join this once the kernel exists.
"""

from __future__ import annotations

import argparse
import csv
import sys
from pathlib import Path

from rich import box
from rich.console import Console
from rich.table import Table

import pe_jax
from precompute.build import build_geometry
from sims.draw import draw_map
from sims.maps import bundled_maps, resolve_map

LABEL_MAX_REGIONS = 60  # label regions and reflex vertices only where the numbers stay legible


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path("out/demo"), help="output directory (created)")
    args = ap.parse_args(argv)
    console = Console(highlight=False)
    maps_dir = args.out / "maps"
    maps_dir.mkdir(parents=True, exist_ok=True)

    rows = []
    for name in bundled_maps():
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
    return 0


if __name__ == "__main__":
    sys.exit(main())
