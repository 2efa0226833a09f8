"""The map fixtures bundled with pe-jax, loadable by name from anywhere (``pe-jax info spike``)."""

from __future__ import annotations

from importlib import resources
from pathlib import Path

from precompute.errors import MapError
from precompute.mapio import MapSpec, load_map


#: generated floors for scaling studies (``pe-jax generate office --reflex R --seed 0``): their geometry
#: alone takes 10–50 s and their distance fields much longer, so the loops over every bundled map
#: (the demo's pictures, ``reproduce verify``, the critical-ratio test) leave them out
LARGE_MAPS = ("office128", "office256")


def bundled_maps(large: bool = True) -> list[str]:
    """Names of the bundled maps; ``large=False`` leaves out :data:`LARGE_MAPS`."""
    root = resources.files(__name__)
    names = sorted(p.name[: -len(".geojson")] for p in root.iterdir() if p.name.endswith(".geojson"))
    return names if large else [n for n in names if n not in LARGE_MAPS]


def bundled_map_path(name: str) -> Path:
    with resources.as_file(resources.files(__name__) / f"{name}.geojson") as p:
        return Path(p)


def resolve_map(map_arg: str) -> MapSpec:
    """Load MAP given as a file path or as the name of a bundled map."""
    p = Path(map_arg)
    if p.is_file():
        return load_map(p)
    if p.is_dir():
        raise MapError(f"{map_arg} is a directory, not a map file (give a .geojson or .wkt file)")
    if map_arg in bundled_maps():
        return load_map(bundled_map_path(map_arg))
    if p.suffix or "/" in map_arg:
        raise MapError(f"map file not found: {map_arg}")
    raise MapError(f"unknown map '{map_arg}': not a file and not a bundled map ({', '.join(bundled_maps())})")
