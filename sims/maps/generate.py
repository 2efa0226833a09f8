"""Seeded map generators with a target number of reflex vertices (issue 14): office floors and galleries.

Both build free space W as a union of axis-parallel rectangles (shapely) and count their reflex
vertices by construction, so a target R is met exactly (``tests/test_generate.py`` checks the count
against :func:`precompute.geometry.reflex_vertices` and the geometry's invariants on the result):

- **office** — a floor in metres: an atrium on the west side (x ∈ [0, 6]), and
  wings running east from it, each a 2 m corridor with offices on its north side behind a 0.3 m wall
  (single-loaded, like office58), every office reached through one 0.9 m door; some offices have a square pillar. A door adds 4 reflex vertices (its jambs on the
  corridor side and on the office side), a wing's junction with the atrium 2, a pillar 4 (a hole),
  an L-shaped office (a store cut out of the corner away from its door) 1. Wings keep visibility
  local: a door jamb in one wing sees no reflex vertex of another wing. Single-loaded because a
  double-loaded corridor has a bitangent through every pair of facing doors, and their extensions
  fan every office into slivers: measured, a double-loaded floor with 32 reflex vertices had 1354
  regions (office58: 301).
- **gallery** — one open hall with rectangular exhibit walls as holes (4 reflex vertices each) on a
  jittered grid, and up to 3 notched corners of the hall (1 each). Everything sees far in a gallery,
  so its partition grows much faster with R than an office's: keep R small (≤ 32).

Coordinates are rounded to centimetres, so a generated file reads back exactly. The same
(kind, reflex, seed) gives the same file, byte for byte.
"""

from __future__ import annotations

import json
from dataclasses import dataclass

import numpy as np
import shapely
from shapely.geometry import Polygon, box
from shapely.geometry.polygon import orient

from precompute.errors import MapError

KINDS = ("office", "gallery")

CORRIDOR = 2.0  # corridor width (m)
WALL = 0.3  # wall thickness
DOOR = 0.9  # door width
ATRIUM = 6.0  # atrium width, x ∈ [0, ATRIUM]
PILLAR = 0.6  # pillar side
LOBBY = 3.0  # the atrium reaches this far south of the first corridor
#: reflex vertices per wing when the count is planned (about 14 offices, like office58's corridor); more
#: wings rather than longer ones keep the bitangents along each corridor, and so the regions, moderate
REFLEX_PER_WING = 58


@dataclass(frozen=True)
class GeneratedMap:
    """A generated map: its polygon, a surveilled default scenario and what was planned."""

    polygon: Polygon
    name: str
    description: str
    scenario: dict
    plan: dict

    def geojson(self) -> str:
        """The map as a GeoJSON FeatureCollection (the format ``pe-jax`` reads), on one line."""
        rings = [self.polygon.exterior, *self.polygon.interiors]
        coords = [[[round(x, 2), round(y, 2)] for x, y in r.coords] for r in rings]
        props = {"name": self.name, "description": self.description, "generator": self.plan,
                 "scenarios": [self.scenario]}
        feature = {"type": "Feature", "properties": props, "geometry": {"type": "Polygon", "coordinates": coords}}
        return json.dumps({"type": "FeatureCollection", "features": [feature]}, indent=None) + "\n"


def generate(kind: str, reflex: int, seed: int = 0, name: str | None = None) -> GeneratedMap:
    """A map of ``kind`` (``office`` or ``gallery``) with exactly ``reflex`` reflex vertices."""
    if kind not in KINDS:
        raise MapError(f"unknown map kind '{kind}' (known: {', '.join(KINDS)})")
    if kind == "office":
        return office_floor(reflex, seed, name)
    return gallery(reflex, seed, name)


def _r2(x: float) -> float:
    return round(float(x), 2)


def _plan_office(reflex: int) -> tuple[int, int, int, int]:
    """(wings, pillars, doors, notches) with 2·wings + 4·pillars + 4·doors + notches = reflex."""
    if reflex < 6:
        raise MapError(f"an office floor needs at least 6 reflex vertices (one wing, one door), not {reflex}")
    wings = max(1, round(reflex / REFLEX_PER_WING))
    rest = reflex - 2 * wings
    pillars = rest // 40  # in some offices, about one per 10
    doors = (rest - 4 * pillars) // 4
    notches = rest - 4 * pillars - 4 * doors
    if notches > doors:  # too few offices for the L-shapes: fewer pillars
        pillars, doors = 0, rest // 4
        notches = rest - 4 * doors
    return wings, pillars, doors, notches


def office_floor(reflex: int, seed: int = 0, name: str | None = None) -> GeneratedMap:
    """An office floor with exactly ``reflex`` reflex vertices (module docstring: the layout)."""
    rng = np.random.default_rng(seed)
    wings, pillars, doors, notches = _plan_office(reflex)
    # doors split over the wings as evenly as possible
    per_wing = np.full(wings, doors // wings)
    per_wing[rng.permutation(wings)[: doors % wings]] += 1
    depth = [_r2(rng.uniform(5.0, 7.0)) for _ in range(wings)]  # office depth per wing
    pieces = []
    offices = []  # (x0, y0, x1, y1) of each office
    y = 0.0
    for k in range(wings):
        corridor0, corridor1 = y, y + CORRIDOR
        office0, office1 = corridor1 + WALL, _r2(corridor1 + WALL + depth[k])
        x = ATRIUM + WALL
        for _ in range(per_wing[k]):
            w = _r2(rng.uniform(3.0, 4.5))
            offices.append((x, office0, _r2(x + w), office1))
            lo = _r2(x + WALL + rng.uniform(0, w - DOOR - 2 * WALL))
            pieces.append(box(lo, corridor1, lo + DOOR, office0))  # the door through the corridor wall
            x = _r2(x + w + WALL)
        length = max(x - WALL, ATRIUM + 2 * WALL + 3.0)
        pieces.append(box(ATRIUM, corridor0, _r2(length), corridor1))  # the corridor, open to the atrium
        y = _r2(office1 + WALL)
    top = y - WALL
    pieces.append(box(0.0, -LOBBY, ATRIUM, top))  # the atrium along every wing, a lobby south of the first
    # L-shaped offices: a store cut out of the corner away from the door (the side walls stay straight)
    order = rng.permutation(len(offices))[:notches]
    stores = set(order.tolist())
    for i, (x0, y0, x1, y1) in enumerate(offices):
        rect = box(x0, y0, x1, y1)
        if i in stores:  # the north-east corner, away from the door in the south wall
            sw, sd = _r2(min(1.2, (x1 - x0) / 3)), _r2(min(1.5, (y1 - y0) / 3))
            rect = rect.difference(box(x1 - sw, y1 - sd, x1, y1))
        pieces.append(rect)
    free = shapely.union_all(pieces)
    # pillars in offices, at the centre of the office's back half (an open atrium with pillars would see
    # every corridor: measured, one atrium pillar took a 58-vertex floor from 279 regions to 718)
    for i in sorted(rng.permutation(len(offices))[:pillars].tolist()):
        x0, y0, x1, y1 = offices[i]
        cx, cy = _r2((x0 + x1) / 2), _r2(y0 + 0.6 * (y1 - y0))
        free = free.difference(box(cx - PILLAR / 2, cy - PILLAR / 2, cx + PILLAR / 2, cy + PILLAR / 2))
    free = _clean(free)
    mid = CORRIDOR / 2  # both players on the first corridor's axis, the pursuer in the atrium
    scenario = {"name": "default", "pursuer": [1.0, mid], "evader": [ATRIUM + 3.0, mid], "ve": 1.0, "vp": 1.5}
    plan = {"kind": "office", "reflex": reflex, "seed": seed, "wings": wings, "offices": doors,
            "pillars": pillars, "l_shaped_offices": notches}
    name = name or f"office{reflex}"
    desc = (f"Generated office floor (pe-jax generate office --reflex {reflex} --seed {seed}): an atrium "
            f"x in [0,{ATRIUM:g}], {wings} wings of {CORRIDOR:g} m single-loaded corridors "
            f"with {doors} offices ({notches} L-shaped, {pillars} with a pillar), each through a {DOOR:g} m door in a {WALL:g} m wall. "
            f"{reflex} reflex vertices.")
    return GeneratedMap(free, name, desc, scenario, plan)


def gallery(reflex: int, seed: int = 0, name: str | None = None) -> GeneratedMap:
    """A hall with rectangular exhibit walls (holes): exactly ``reflex`` reflex vertices."""
    if reflex < 1:
        raise MapError(f"a gallery needs at least 1 reflex vertex, not {reflex}")
    rng = np.random.default_rng(seed)
    holes, notches = divmod(reflex, 4)
    cols = max(1, int(np.ceil(np.sqrt(holes))))
    rows = max(1, int(np.ceil(holes / cols)))
    cell = 6.0
    width, height = cols * cell + 2.0, rows * cell + 2.0
    hall = box(0, 0, width, height)
    cut = 1.0  # notched corners of the hall: a 1 m square off each, 1 reflex vertex each
    for cx, cy in [(width, height), (0, height), (width, 0)][:notches]:
        hall = hall.difference(box(cx - cut, cy - cut, cx + cut, cy + cut))
    slots = rng.permutation(rows * cols)[:holes]
    for s in sorted(slots.tolist()):
        r, c = divmod(s, cols)
        ox, oy = 1.0 + c * cell + cell / 2, 1.0 + r * cell + cell / 2
        long, thick = _r2(rng.uniform(1.5, 3.5)), _r2(rng.uniform(0.3, 0.8))
        w, h = (long, thick) if rng.uniform() < 0.5 else (thick, long)
        dx, dy = _r2(rng.uniform(-0.8, 0.8)), _r2(rng.uniform(-0.8, 0.8))
        hall = hall.difference(box(_r2(ox + dx - w / 2), _r2(oy + dy - h / 2), _r2(ox + dx + w / 2), _r2(oy + dy + h / 2)))
    hall = _clean(hall)
    scenario = {"name": "default", "pursuer": [0.5, 0.5], "evader": [0.5, 1.0], "ve": 1.0, "vp": 1.5}
    plan = {"kind": "gallery", "reflex": reflex, "seed": seed, "exhibit_walls": holes, "notched_corners": notches}
    name = name or f"gallery{reflex}"
    desc = (f"Generated gallery (pe-jax generate gallery --reflex {reflex} --seed {seed}): a {width:g} x "
            f"{height:g} m hall with {holes} exhibit walls (holes) and {notches} notched corners. "
            f"{reflex} reflex vertices.")
    return GeneratedMap(hall, name, desc, scenario, plan)


def _clean(free) -> Polygon:
    """One ccw polygon (holes cw), without the collinear vertices a union leaves."""
    if free.geom_type != "Polygon":
        raise MapError(f"the generated free space is a {free.geom_type}, not one polygon (a generator bug)")
    return orient(shapely.simplify(free, 0.0), sign=1.0)
