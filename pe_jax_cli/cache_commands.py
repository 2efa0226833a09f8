"""``pe-jax cache``: what the on-disk cache holds (geometry, map tensors, guard fields), and clearing it.

Every file there can be rebuilt from the map: clearing costs only the time to build it again.
"""

from __future__ import annotations

import json
import sys

from rich.table import Table

from pe_jax_cli.common import console
from precompute.build import GEOMETRY_CACHE_GLOB, cache_dir

#: what the cache holds, by file name (map tensors: MAP-DIGEST.npz; the guard's field: guard-*.npy)
KINDS = {"geometry": GEOMETRY_CACHE_GLOB, "map tensors": "*.npz", "guard field": "guard-*.npy"}


def cache_files(map_name: str | None = None) -> dict[str, list]:
    """The cache's files by kind, optionally only those of one map (by the map's name)."""
    root = cache_dir()
    out = {}
    for kind, glob in KINDS.items():
        files = sorted(root.glob(glob)) if root.is_dir() else []
        if map_name is not None:
            stem = {"geometry": f"geometry-{map_name}-", "guard field": f"guard-{map_name}-"}.get(kind, f"{map_name}-")
            files = [f for f in files if f.name.startswith(stem)]
        out[kind] = files
    return out


def cmd_cache(args) -> int:
    files = cache_files(args.map)
    rows = {k: {"files": len(v), "bytes": sum(f.stat().st_size for f in v)} for k, v in files.items()}
    if args.action == "clear":
        for v in files.values():
            for f in v:
                f.unlink(missing_ok=True)
        n = sum(r["files"] for r in rows.values())
        mb = sum(r["bytes"] for r in rows.values()) / 1e6
        print(f"removed {n} file{'' if n == 1 else 's'} ({mb:.1f} MB) from {cache_dir()}", file=sys.stderr)
        return 0
    if args.json:
        json.dump({"folder": str(cache_dir()), "kinds": rows}, sys.stdout, indent=1)
        print()
        return 0
    t = Table("kind", "files", "MB", box=None, title=f"cache {cache_dir()}" + (f" (map {args.map})" if args.map else ""))
    for k, r in rows.items():
        t.add_row(k, str(r["files"]), f"{r['bytes'] / 1e6:.1f}")
    console().print(t)
    return 0


def add_parser(sub):
    p = sub.add_parser("cache", help="what the cache ($PE_JAX_CACHE or ~/.cache/pe-jax) holds, or clear it")
    p.add_argument("action", nargs="?", choices=("info", "clear"), default="info",
                   help="info (default): files and sizes by kind; clear: delete them (all are rebuilt on demand)")
    p.add_argument("--map", default=None, metavar="NAME", help="only the files of the map with this name")
    p.add_argument("--json", action="store_true", help="print info as JSON")
    p.set_defaults(func=cmd_cache)
    return p
