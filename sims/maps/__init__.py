"""The map fixtures bundled with pe-jax, loadable by name from anywhere (``pe-jax info spike``)."""

from __future__ import annotations

from importlib import resources
from pathlib import Path

from precompute.errors import MapError
from precompute.mapio import MapSpec, load_map


def bundled_maps() -> list[str]:
    """Names of the bundled maps."""
    root = resources.files(__name__)
    return sorted(p.name[: -len(".geojson")] for p in root.iterdir() if p.name.endswith(".geojson"))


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
