"""Shared test helpers: load bundled maps and their independent expected results."""

from __future__ import annotations

import json
from functools import lru_cache
from pathlib import Path

from precompute.build import MapGeometry, build_geometry
from sims.maps import resolve_map

DATA = Path(__file__).parent / "data"
FIXTURES = ["l_shape", "spike", "zigzag4", "pillar5", "pillar5_with_corners", "office58", "office58_tree", "comb"]


@lru_cache(maxsize=None)
def geometry(name: str) -> MapGeometry:
    return build_geometry(resolve_map(name))


@lru_cache(maxsize=None)
def expected(name: str) -> dict:
    return json.loads((DATA / "expected" / f"{name}.expected.json").read_text())
