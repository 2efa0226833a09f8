"""Offline geometry of the thesis (shapely, networkx, numpy; float64).

Never imports JAX. Entry point: :func:`precompute.build.build_geometry`.
"""

from precompute.errors import MapError, PeJaxError
from precompute.mapio import MapSpec, Scenario, load_map, parse_map

__all__ = ["MapError", "PeJaxError", "MapSpec", "Scenario", "load_map", "parse_map"]
