"""Named maps, scenarios and experiments. The bundled maps ship as package data in ``sims/maps``."""

from sims.maps import bundled_maps, resolve_map

__all__ = ["bundled_maps", "resolve_map"]
