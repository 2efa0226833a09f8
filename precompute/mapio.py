"""Map input: GeoJSON (a Feature or a FeatureCollection holding one Polygon) and WKT.

Every malformed input raises :class:`~precompute.errors.MapError` with a one-line reason; fixable
defects (duplicate consecutive vertices, collinear vertices) are repaired and reported in
``MapSpec.warnings``. Rings come out normalised: exterior counter-clockwise, holes clockwise, no
closing point, so free space W is always on the left of every ring.
"""

from __future__ import annotations

import hashlib
import json
import math
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path

import numpy as np
import shapely
from shapely.geometry import LinearRing, Point, Polygon

from precompute.errors import MapError
from precompute.tolerances import Tolerances, kernel_tolerance

XY = tuple[float, float]
#: Coordinates beyond this magnitude would overflow squared lengths and areas in float64.
MAX_COORDINATE = 1e100


@dataclass(frozen=True)
class Scenario:
    """A named start configuration: evader and pursuer positions and speeds."""

    name: str
    evader: XY
    pursuer: XY
    ve: float
    vp: float

    @property
    def ratio(self) -> float:
        """The velocity ratio Vp/Ve."""
        return self.vp / self.ve


@dataclass(frozen=True)
class MapSpec:
    """A validated polygonal map W.

    ``exterior`` is (N, 2) counter-clockwise, each hole (M, 2) clockwise; no ring repeats its first
    point. ``sha256`` hashes the source text, so results can name the exact map they came from.
    """

    name: str
    exterior: np.ndarray  # (N, 2) float64, ccw
    holes: tuple[np.ndarray, ...]  # each (M, 2) float64, cw
    scenarios: tuple[Scenario, ...] = ()
    forbidden_rvg_edges: tuple[tuple[XY, XY], ...] = ()
    description: str = ""
    sha256: str = ""
    source: str = "<string>"
    warnings: tuple[str, ...] = field(default=())

    @property
    def rings(self) -> list[np.ndarray]:
        """Exterior first, then the holes; W lies on the left of each."""
        return [self.exterior, *self.holes]

    @cached_property
    def polygon(self) -> Polygon:
        return Polygon(self.exterior, [h for h in self.holes])

    @cached_property
    def tol(self) -> Tolerances:
        return Tolerances(scale=_scale(self.exterior), magnitude=float(np.abs(self.exterior).max()))

    def scenario(self, name: str | None = None) -> Scenario:
        """The scenario called ``name`` (the first one when ``name`` is None)."""
        if not self.scenarios:
            raise MapError(f"map '{self.name}' defines no scenarios")
        if name is None:
            return self.scenarios[0]
        for s in self.scenarios:
            if s.name == name:
                return s
        known = ", ".join(s.name for s in self.scenarios)
        raise MapError(f"unknown scenario '{name}' in map '{self.name}' (known: {known})")

    def contains(self, xy) -> bool:
        """Whether the point lies in the closed map W (boundary included, within tolerance)."""
        x, y = float(xy[0]), float(xy[1])
        if not (math.isfinite(x) and math.isfinite(y)):
            return False
        return self.polygon.distance(Point(x, y)) <= self.tol.inside_growth

    def require_inside(self, xy, what: str) -> None:
        """Raise MapError naming the problem (outside the exterior ring, or inside which hole) unless
        the point lies in W."""
        if self.contains(xy):
            return
        x, y = float(xy[0]), float(xy[1])
        if math.isfinite(x) and math.isfinite(y):
            for k, hole in enumerate(self.holes, start=1):
                if Polygon(hole).contains(Point(x, y)):
                    raise MapError(f"{what} ({_fmt(xy)}) lies inside hole {k} of the map '{self.name}' "
                                   "(an obstacle), not in free space")
        raise MapError(f"{what} ({_fmt(xy)}) lies outside the map '{self.name}'")


def load_map(path: str | Path) -> MapSpec:
    """Read a map from a ``.geojson``/``.json`` or ``.wkt`` file."""
    p = Path(path)
    try:
        data = p.read_bytes()
    except FileNotFoundError:
        raise MapError(f"map file not found: {p}") from None
    except IsADirectoryError:
        raise MapError(f"{p} is a directory, not a map file (give a .geojson or .wkt file)") from None
    except OSError as e:
        raise MapError(f"cannot read map file {p}: {e.strerror}") from None
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError:
        raise MapError(f"map file {p} is not UTF-8 text") from None
    suffix = p.suffix.lower()
    fmt = "wkt" if suffix == ".wkt" else "geojson" if suffix in (".geojson", ".json") else None
    return parse_map(text, fmt=fmt, name=p.stem, source=str(p))


def parse_map(text: str, fmt: str | None = None, name: str = "map", source: str = "<string>") -> MapSpec:
    """Parse map text; ``fmt`` is ``"geojson"``, ``"wkt"`` or None to detect it."""
    sha = hashlib.sha256(text.encode("utf-8")).hexdigest()
    text = text.removeprefix("\ufeff")  # a UTF-8 byte-order mark is harmless
    stripped = text.lstrip()
    if not stripped:
        raise MapError("the map file is empty")
    if fmt is None:
        fmt = "geojson" if stripped.startswith("{") else "wkt"
    if fmt == "geojson":
        rings, props = _geojson_rings(text)
    elif fmt == "wkt":
        rings, props = _wkt_rings(stripped), {}
    else:
        raise MapError(f"unknown map format '{fmt}' (use geojson or wkt)")
    name = str(props.get("name") or name)
    warnings: list[str] = []
    tol = Tolerances(scale=_scale(_as_ring_array(rings[0], "exterior ring")))
    cleaned = []
    for k, ring in enumerate(rings):
        label = "exterior ring" if k == 0 else f"hole {k}"
        arr = _as_ring_array(ring, label)
        if fmt == "geojson" and len(arr) > 1 and np.linalg.norm(arr[0] - arr[-1]) > tol.length:
            # RFC 7946 rings repeat their first vertex at the end; a ring that does not is repaired
            warnings.append(f"{label}: not closed (a GeoJSON ring ends with its first vertex); closed it")
        cleaned.append(_clean_ring(arr, label, tol, warnings))
    exterior, holes = _validate_topology(cleaned, tol)
    far = _far_from_origin(exterior, tol.scale)
    if far:
        warnings.append(far)
    spec = MapSpec(
        name=name,
        exterior=exterior,
        holes=tuple(holes),
        description=str(props.get("description", "")),
        sha256=sha,
        source=source,
        warnings=tuple(warnings),
    )
    scenarios = tuple(_parse_scenario(s, i, spec) for i, s in enumerate(_list_property(props, "scenarios")))
    forbidden = tuple(_parse_forbidden(e, i) for i, e in enumerate(_list_property(props, "forbidden_rvg_edges")))
    names = [s.name for s in scenarios]
    if len(set(names)) != len(names):
        raise MapError(f"map '{name}': scenario names are not unique: {names}")
    return MapSpec(
        name=spec.name,
        exterior=exterior,
        holes=spec.holes,
        scenarios=scenarios,
        forbidden_rvg_edges=forbidden,
        description=spec.description,
        sha256=sha,
        source=source,
        warnings=spec.warnings,
    )


# ----------------------------------------------------------------------------------------------
# parsing


def _geojson_rings(text: str) -> tuple[list, dict]:
    try:
        obj = json.loads(text)
    except json.JSONDecodeError as e:
        raise MapError(f"not valid JSON: {e.msg} at line {e.lineno} column {e.colno}") from None
    if not isinstance(obj, dict):
        raise MapError("GeoJSON must be an object (a Feature or a FeatureCollection)")
    kind = obj.get("type")
    if kind == "FeatureCollection":
        feats = obj.get("features") or []
        if not isinstance(feats, list):
            raise MapError("the FeatureCollection's 'features' must be a list")
        if len(feats) != 1:
            raise MapError(f"the FeatureCollection must hold exactly one Feature, it holds {len(feats)}")
        obj = feats[0]
        kind = obj.get("type") if isinstance(obj, dict) else None
    if kind == "Feature":
        geom = obj.get("geometry") or {}
        props = obj.get("properties") or {}
    elif kind == "Polygon":
        geom, props = obj, {}
    else:
        raise MapError(f"GeoJSON type must be Feature or FeatureCollection, got {kind!r}")
    if not isinstance(props, dict):
        raise MapError("GeoJSON 'properties' must be an object")
    gtype = geom.get("type") if isinstance(geom, dict) else None
    if gtype != "Polygon":
        raise MapError(f"the map's geometry must be a Polygon, got {gtype!r}")
    coords = geom.get("coordinates")
    if not isinstance(coords, list) or not coords:
        raise MapError("the Polygon has no coordinates")
    return coords, props


def _list_property(props: dict, key: str) -> list:
    value = props.get(key) or []
    if not isinstance(value, list):
        raise MapError(f"the property '{key}' must be a list, got {type(value).__name__}")
    return value


def _wkt_rings(text: str) -> list:
    try:
        geom = shapely.from_wkt(text)
    except shapely.errors.GEOSException as e:
        raise MapError(f"not valid WKT: {str(e).splitlines()[0]}") from None
    if geom is None or geom.geom_type != "Polygon":
        got = None if geom is None else geom.geom_type
        raise MapError(f"the WKT must be a POLYGON, got {got}")
    if geom.is_empty:
        raise MapError("the WKT polygon is empty")
    return [np.asarray(geom.exterior.coords)] + [np.asarray(r.coords) for r in geom.interiors]


def _as_ring_array(ring, label: str) -> np.ndarray:
    if isinstance(ring, list) and any(
        isinstance(c, (str, bool)) for p in ring if isinstance(p, (list, tuple)) for c in p
    ):
        raise MapError(f"{label}: coordinates must be [x, y] number pairs")
    try:
        arr = np.asarray(ring, dtype=np.float64)
    except (TypeError, ValueError):
        raise MapError(f"{label}: coordinates must be [x, y] number pairs") from None
    if arr.ndim != 2 or arr.shape[1] < 2 or arr.shape[0] == 0:
        raise MapError(f"{label}: coordinates must be a list of [x, y] pairs")
    arr = arr[:, :2]
    bad = ~np.isfinite(arr).all(axis=1)
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise MapError(f"{label}: vertex {i} has a non-finite coordinate ({arr[i, 0]}, {arr[i, 1]})")
    huge = (np.abs(arr) > MAX_COORDINATE).any(axis=1)
    if huge.any():
        i = int(np.flatnonzero(huge)[0])
        raise MapError(f"{label}: vertex {i} has a coordinate beyond ±{MAX_COORDINATE:g} "
                       f"({arr[i, 0]:g}, {arr[i, 1]:g}); rescale the map")
    return arr


def _parse_point(value, what: str) -> XY:
    if not isinstance(value, (list, tuple)) or len(value) != 2 or any(isinstance(v, (str, bool)) for v in value):
        raise MapError(f"{what} must be an [x, y] pair of numbers, got {value!r}")
    try:
        x, y = (float(v) for v in value)
    except (TypeError, ValueError):
        raise MapError(f"{what} must be an [x, y] pair of numbers, got {value!r}") from None
    if not (math.isfinite(x) and math.isfinite(y)):
        raise MapError(f"{what} has a non-finite coordinate ({x}, {y})")
    return (x, y)


def _parse_speed(value, what: str) -> float:
    if isinstance(value, (str, bool)):
        raise MapError(f"{what} must be a number, got {value!r}")
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise MapError(f"{what} must be a number, got {value!r}") from None
    if not math.isfinite(v) or v <= 0:
        raise MapError(f"{what} must be a positive speed, got {value!r}")
    return v


def _parse_scenario(s, i: int, spec: MapSpec) -> Scenario:
    if not isinstance(s, dict):
        raise MapError(f"scenario {i} must be an object with name, evader, pursuer, ve, vp")
    name = str(s.get("name", f"scenario{i}"))
    what = f"scenario '{name}'"
    for key in ("evader", "pursuer", "ve", "vp"):
        if key not in s:
            raise MapError(f"{what} has no '{key}'")
    sc = Scenario(
        name=name,
        evader=_parse_point(s["evader"], f"{what}: evader"),
        pursuer=_parse_point(s["pursuer"], f"{what}: pursuer"),
        ve=_parse_speed(s["ve"], f"{what}: ve"),
        vp=_parse_speed(s["vp"], f"{what}: vp"),
    )
    spec.require_inside(sc.evader, f"{what}: evader")
    spec.require_inside(sc.pursuer, f"{what}: pursuer")
    return sc


def _parse_forbidden(e, i: int) -> tuple[XY, XY]:
    what = f"forbidden_rvg_edges[{i}]"
    if not isinstance(e, (list, tuple)) or len(e) != 2:
        raise MapError(f"{what} must be a pair of points [[x1, y1], [x2, y2]]")
    return (_parse_point(e[0], what), _parse_point(e[1], what))


# ----------------------------------------------------------------------------------------------
# cleaning and validation


def _scale(ring: np.ndarray) -> float:
    ext = np.ptp(ring, axis=0)
    s = float(ext.max()) if ext.size else 0.0
    return s if s > 0 else 1.0


#: float32's spacing relative to a number's magnitude (2^-24): what the kernel resolves of a coordinate
FLOAT32_RESOLUTION = 2.0**-24


def _far_from_origin(exterior: np.ndarray, scale: float) -> str | None:
    """A warning when the map lies so far from the origin that float32 (the kernel's default width)
    resolves its coordinates to more than a tenth of the float32 kernel's tolerance: then positions
    round by amounts the visibility tests notice. None otherwise (a 55-unit map at (1000, −500):
    6e-5 against a tolerance of 1.1e-3, no warning)."""
    far = float(np.abs(exterior).max())
    resolution = FLOAT32_RESOLUTION * far
    limit = 0.1 * kernel_tolerance(scale, x64=False)
    if resolution <= limit:
        return None
    return (f"the map lies far from the origin (coordinates up to {far:.6g}, {far / scale:.3g} times its size): "
            f"float32 resolves {resolution:.2g} there, more than a tenth of the kernel's float32 tolerance "
            f"({10 * limit:.2g}); move the map near (0, 0) or run the kernel in float64 (JAX_ENABLE_X64=1)")


def _fmt(xy) -> str:
    return f"{float(xy[0]):.9g}, {float(xy[1]):.9g}"


def _clean_ring(ring: np.ndarray, label: str, tol: Tolerances, warnings: list[str]) -> np.ndarray:
    if len(ring) > 1 and np.linalg.norm(ring[0] - ring[-1]) <= tol.length:
        ring = ring[:-1]
    # duplicate consecutive vertices (cyclically)
    keep = []
    for i, p in enumerate(ring):
        if keep and np.linalg.norm(p - keep[-1]) <= tol.length:
            warnings.append(f"{label}: removed duplicate consecutive vertex {i} at ({_fmt(p)})")
            continue
        keep.append(p)
    while len(keep) > 1 and np.linalg.norm(keep[0] - keep[-1]) <= tol.length:
        warnings.append(f"{label}: removed duplicate closing vertex at ({_fmt(keep[-1])})")
        keep.pop()
    if len(keep) < 3:
        raise MapError(f"{label} has fewer than 3 distinct vertices ({len(keep)})")
    arr = np.asarray(keep)
    if _line_dist(arr[0], arr[np.argmax(np.linalg.norm(arr - arr[0], axis=1))], arr.T).max() <= tol.length:
        raise MapError(f"{label} has zero area: all its vertices lie on one line")
    if not LinearRing(arr).is_simple:
        where = shapely.get_coordinates(_self_nodes(LinearRing(arr)))
        at = f" at ({_fmt(where[0])})" if len(where) else ""
        raise MapError(f"{label} self-intersects or touches itself{at}")
    pts = list(keep)
    # collinear vertices: merge those lying on the segment between their neighbours
    changed = True
    while changed and len(pts) >= 3:
        changed = False
        for i in range(len(pts)):
            a, b, c = pts[i - 1], pts[i], pts[(i + 1) % len(pts)]
            ab, bc = b - a, c - b
            lab, lbc = np.linalg.norm(ab), np.linalg.norm(bc)
            if abs(ab[0] * bc[1] - ab[1] * bc[0]) > tol.angle * lab * lbc and _line_dist(a, c, b) > tol.length:
                continue
            if float(ab @ bc) < 0:
                raise MapError(f"{label} doubles back on itself at vertex ({_fmt(b)}): the ring touches itself")
            warnings.append(f"{label}: merged collinear vertex ({_fmt(b)})")
            del pts[i]
            changed = True
            break
    if len(pts) < 3:
        raise MapError(f"{label} has fewer than 3 non-collinear vertices")
    out = np.asarray(pts)
    if abs(_signed_area(out)) <= tol.length * tol.scale:
        raise MapError(f"{label} has zero area")
    return out


def _line_dist(a, c, b):
    """Distance of point(s) b — (2,) or (2, n) — from the line through a and c."""
    ac = c - a
    n = np.linalg.norm(ac)
    bx, by = b[0] - a[0], b[1] - a[1]
    if n == 0:
        return np.hypot(bx, by)
    return np.abs(ac[0] * by - ac[1] * bx) / n


def _signed_area(ring: np.ndarray) -> float:
    x, y = ring[:, 0], ring[:, 1]
    return 0.5 * float(np.dot(x, np.roll(y, -1)) - np.dot(np.roll(x, -1), y))


def _validate_topology(rings: list[np.ndarray], tol: Tolerances) -> tuple[np.ndarray, list[np.ndarray]]:
    for k, ring in enumerate(rings):
        label = "exterior ring" if k == 0 else f"hole {k}"
        lr = LinearRing(ring)
        if not lr.is_simple:
            where = shapely.get_coordinates(_self_nodes(lr))
            at = f" at ({_fmt(where[0])})" if len(where) else ""
            raise MapError(f"{label} self-intersects or touches itself{at}")
    ext = rings[0] if _signed_area(rings[0]) > 0 else rings[0][::-1]
    holes = [h if _signed_area(h) < 0 else h[::-1] for h in rings[1:]]
    shell = Polygon(ext)
    ext_ring = LinearRing(ext)
    for k, h in enumerate(holes, start=1):
        hp = Polygon(h)
        if not shell.contains(hp):
            raise MapError(f"hole {k} lies outside the exterior ring or crosses it")
        d = ext_ring.distance(LinearRing(h))
        if d <= tol.length:
            raise MapError(f"hole {k} touches the exterior ring")
    for j in range(len(holes)):
        for k in range(j + 1, len(holes)):
            a, b = Polygon(holes[j]), Polygon(holes[k])
            if a.distance(b) <= tol.length:
                rel = "overlap" if a.intersects(b) and a.intersection(b).area > 0 else "touch"
                raise MapError(f"holes {j + 1} and {k + 1} {rel}")
    poly = Polygon(ext, holes)
    if not poly.is_valid:
        raise MapError(f"invalid polygon: {shapely.is_valid_reason(poly)}")
    return np.ascontiguousarray(ext), [np.ascontiguousarray(h) for h in holes]


def _self_nodes(lr: LinearRing):
    """Points where a non-simple ring meets itself (for the error message)."""
    noded = shapely.node(lr)
    coords = shapely.get_coordinates(noded)
    orig = {tuple(np.round(c, 12)) for c in np.asarray(lr.coords)}
    extra = [c for c in coords if tuple(np.round(c, 12)) not in orig]
    if extra:
        return shapely.multipoints(np.asarray(extra))
    # no new node: the ring touches itself at one of its own vertices; report the vertex nearest to
    # an edge not incident to it
    pts = np.asarray(lr.coords)[:-1]
    n = len(pts)
    if n < 4:
        return shapely.multipoints(np.empty((0, 2)))
    edges = shapely.linestrings(np.stack([pts, np.roll(pts, -1, axis=0)], axis=1))
    gaps = [shapely.distance(shapely.points(p), edges[[k for k in range(n) if k not in (i, (i - 1) % n)]]).min()
            for i, p in enumerate(pts)]
    return shapely.multipoints(pts[[int(np.argmin(gaps))]])
