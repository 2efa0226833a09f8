"""One call from a validated map to the whole geometry of the thesis, stage by stage, timed."""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import pickle
import time
from collections.abc import Callable
from contextlib import contextmanager
from dataclasses import dataclass, field
from functools import cache, cached_property
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path

import networkx as nx
import numpy as np
import shapely
from shapely.geometry import Polygon

from precompute import geometry as geo
from precompute import graphs, threats
from precompute.geodesic import Geodesic
from precompute.mapio import MapSpec

STAGES = (
    "reflex vertices",
    "inflection rays",
    "bitangents",
    "partition",
    "AG",
    "MVG",
    "RVG",
    "geodesic",
    "threats",
)


@dataclass
class MapGeometry:
    """Everything precompute/ derives from a map (definitions §2–§3, §5's threat table)."""

    spec: MapSpec
    edges: np.ndarray  # (E, 2, 2) boundary edges, W on the left
    reflex: list[geo.ReflexVertex]
    rays: list[geo.InflectionRay]  # 2 per reflex vertex: ρ_a then ρ_b
    bitangents: list[geo.Bitangent]
    regions: list[Polygon]  # convex, ccw, closed
    ag: nx.Graph
    mvg: nx.Graph  # with self-loops
    rvg_full: nx.Graph  # every bitangent
    rvg: nx.Graph  # after the map's forbidden_rvg_edges are deleted
    legs: dict[tuple[int, int], tuple[str, str]]  # (u, w) → (leave dir at u, arrive dir at w), RVG edges
    geodesic: Geodesic
    mvg_mat: np.ndarray  # (num_regions, num_regions) bool
    incidence: list[list[tuple[int, int]]]  # per reflex vertex: (region, sector) touching it
    threats: np.ndarray  # (num_regions, num_reflex, 2) bool, [..., 0] ccw, [..., 1] cw
    timings: dict[str, float] = field(default_factory=dict)
    #: the geometry cache file this geometry was read from (None: built in this process)
    cached_from: str | None = None

    @property
    def num_regions(self) -> int:
        return len(self.regions)

    @property
    def num_reflex(self) -> int:
        return len(self.reflex)

    def ray(self, vertex: int, which: str) -> geo.InflectionRay:
        """ρ_a (``which="a"``) or ρ_b of a reflex vertex."""
        return self.rays[2 * vertex + (0 if which == "a" else 1)]

    def prevention_ray(self, vertex: int, direction: int) -> geo.InflectionRay:
        """The inflection ray guarding an escape rounding ``vertex`` in ``direction`` (0 ccw, 1 cw)."""
        return self.rays[2 * vertex + threats.PREVENTION_RAY[direction]]

    @cached_property
    def _region_tree(self) -> shapely.STRtree:
        return shapely.STRtree(np.array(self.regions, dtype=object))

    def regions_containing(self, pts) -> list[np.ndarray]:
        """For each point (P, 2), the indices of the (closed) regions containing it."""
        pts = np.atleast_2d(np.asarray(pts, dtype=np.float64))
        pi, ri = self._region_tree.query(shapely.points(pts), predicate="dwithin",
                                         distance=self.spec.tol.inside_growth)
        out = [[] for _ in range(len(pts))]
        for p, r in zip(pi, ri):
            out[int(p)].append(int(r))
        return [np.array(sorted(o), dtype=int) for o in out]

    def surveillance_holds_many(self, E, P) -> np.ndarray:
        """Ground truth for pairs (E[k], P[k]): some region containing P is MVG-adjacent to some
        region containing E (definitions §2). (K, 2), (K, 2) → (K,) bool."""
        E, P = np.atleast_2d(E), np.atleast_2d(P)
        regs = self.regions_containing(np.vstack([E, P]))
        re, rp = regs[: len(E)], regs[len(E):]
        return np.array([bool(len(a) and len(b) and self.mvg_mat[np.ix_(b, a)].any()) for a, b in zip(re, rp)])

    def surveillance_holds(self, e_xy, p_xy) -> bool:
        """Ground truth (definitions §2): some region containing P is MVG-adjacent to some region containing E."""
        return bool(self.surveillance_holds_many(np.asarray(e_xy)[None], np.asarray(p_xy)[None])[0])

    def summary(self) -> dict:
        return {
            "name": self.spec.name,
            "area": self.spec.polygon.area,
            "holes": len(self.spec.holes),
            "reflex_vertices": self.num_reflex,
            "inflection_rays": len(self.rays),
            "bitangents": len(self.bitangents),
            "bitangents_polygon_edges": sum(b.is_polygon_edge for b in self.bitangents),
            "regions": self.num_regions,
            "ag_edges": self.ag.number_of_edges(),
            "mvg_edges": self.mvg.number_of_edges() - self.num_regions,
            "rvg_edges": self.rvg.number_of_edges(),
            "rvg_edges_before_forbidden": self.rvg_full.number_of_edges(),
            "rvg_is_tree": bool(self.rvg.number_of_nodes() > 0 and nx.is_tree(self.rvg)),
        }

    def to_json(self) -> dict:
        """The ``pe-jax info --json`` object."""
        def pairs(g: nx.Graph) -> list[list[int]]:
            return sorted([min(i, j), max(i, j)] for i, j in g.edges() if i != j)

        return {
            "name": self.spec.name,
            "sha256": self.spec.sha256,
            "summary": self.summary(),
            "reflex_vertices": [v.xy.tolist() for v in self.reflex],
            "frames": [
                {"e_a": v.e_a.tolist(), "e_b": v.e_b.tolist(), "sweep": v.sweep} for v in self.reflex
            ],
            "inflection_rays": [[r.start.tolist(), r.end.tolist()] for r in self.rays],
            "bitangents": sorted([b.i, b.j] for b in self.bitangents),
            "regions": [np.asarray(r.exterior.coords)[:-1].tolist() for r in self.regions],
            "ag_edges": pairs(self.ag),
            "mvg_edges": pairs(self.mvg),
            "rvg_edges": pairs(self.rvg),
            "rvg_legs": [
                {"from": u, "to": w, "leaves": d, "arrives": a} for (u, w), (d, a) in sorted(self.legs.items())
            ],
            "threats": [
                [[int(v), ("ccw", "cw")[d]] for v, d in zip(*np.nonzero(self.threats[j]))]
                for j in range(self.num_regions)
            ],
            "area": self.spec.polygon.area,
            "warnings": list(self.spec.warnings),
            "timings": self.timings,
        }


def build_geometry(spec: MapSpec, on_stage: Callable[[str], None] | None = None) -> MapGeometry:
    """Run every geometry stage on ``spec``; ``on_stage(name)`` is called as each stage starts."""
    timings: dict[str, float] = {}

    @contextmanager
    def stage(name: str):
        if on_stage is not None:
            on_stage(name)
        t0 = time.perf_counter()
        yield
        timings[name] = time.perf_counter() - t0

    grown = geo.grown_polygon(spec)
    with stage("reflex vertices"):
        edges = geo.boundary_edges(spec)
        reflex = geo.reflex_vertices(spec)
    with stage("inflection rays"):
        rays = geo.inflection_rays(spec, reflex, edges)
    with stage("bitangents"):
        bitans = geo.bitangents(spec, reflex, edges, grown)
    with stage("partition"):
        regions = geo.convex_partition(spec, rays, bitans, reflex)
    with stage("AG"):
        ag = graphs.adjacency_graph(regions, spec)
    with stage("MVG"):
        mvg = graphs.mutual_visibility_graph(regions, spec, edges)
    with stage("RVG"):
        rvg_full = graphs.reduced_visibility_graph(reflex, bitans)
        rvg = graphs.remove_forbidden_edges(rvg_full, reflex, spec)
        legs = graphs.taut_leg_table(rvg_full, reflex)
    with stage("geodesic"):
        geod = Geodesic(spec, reflex, grown)
    with stage("threats"):
        mvg_mat = threats.mvg_matrix(mvg, len(regions))
        incidence = threats.reflex_incidence(regions, reflex, spec.tol.length)
        table = threats.threat_table(mvg_mat, incidence)
    timings["total"] = sum(timings.values())
    return MapGeometry(
        spec=spec,
        edges=edges,
        reflex=reflex,
        rays=rays,
        bitangents=bitans,
        regions=regions,
        ag=ag,
        mvg=mvg,
        rvg_full=rvg_full,
        rvg=rvg,
        legs=legs,
        geodesic=geod,
        mvg_mat=mvg_mat,
        incidence=incidence,
        threats=table,
        timings=timings,
    )


# ----------------------------------------------------------------------------------------------
# the geometry cache: every command needs the geometry, and building it takes seconds on a big map
# (3 s on 437 regions) while reading it back takes a tenth of a second


def cache_dir() -> Path:
    """Where built geometry and map tensors are kept: $PE_JAX_CACHE, else ~/.cache/pe-jax."""
    return Path(os.environ.get("PE_JAX_CACHE") or Path.home() / ".cache" / "pe-jax")


#: file names of the geometry cache (``pe-jax cache`` lists and clears them)
GEOMETRY_CACHE_GLOB = "geometry-*.pkl"


@cache
def _source_digest() -> str:
    """SHA-256 of precompute's own sources: an edited checkout with the same version string must not
    read a geometry that older code built."""
    h = hashlib.sha256()
    for f in sorted(Path(__file__).resolve().parent.glob("*.py")):
        h.update(f.name.encode() + b"\0" + f.read_bytes() + b"\0")
    return h.hexdigest()


def _package_version() -> str:
    try:
        return version("pe-jax")
    except PackageNotFoundError:
        return "0.0.0+unknown"


def geometry_cache_path(spec: MapSpec, directory: str | Path | None = None) -> Path:
    """The file :func:`cached_geometry` keeps ``spec``'s geometry in: the map's name and a hash of its
    SHA-256, the pe-jax version and precompute's sources."""
    key = json.dumps([spec.sha256, _package_version(), _source_digest()])
    digest = hashlib.sha256(key.encode()).hexdigest()[:20]
    return Path(directory or cache_dir()) / f"geometry-{spec.name}-{digest}.pkl"


def cached_geometry(spec: MapSpec, on_stage: Callable[[str], None] | None = None,
                    directory: str | Path | None = None) -> MapGeometry:
    """:func:`build_geometry` through an on-disk cache (a pickle per map, keyed by
    :func:`geometry_cache_path`). A corrupt, unreadable or foreign cache file is rebuilt and
    overwritten (it is the cache's, not the user's); a cache folder that cannot be written is skipped.
    The geometry's ``spec`` is always the one given (its source path and warnings); ``timings`` are
    those of the build that filled the cache, and ``cached_from`` names the file."""
    path = geometry_cache_path(spec, directory)
    try:
        with path.open("rb") as f:
            geom = pickle.load(f)
        if isinstance(geom, MapGeometry) and geom.spec.sha256 == spec.sha256:
            return dataclasses.replace(geom, spec=spec, cached_from=str(path))
    except FileNotFoundError:
        pass
    except Exception:  # noqa: BLE001 - any unreadable cache file (truncated, foreign pickle) is rebuilt
        pass
    geom = build_geometry(spec, on_stage=on_stage)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(f".{os.getpid()}.tmp")
        with tmp.open("wb") as f:
            pickle.dump(geom, f, protocol=pickle.HIGHEST_PROTOCOL)
        os.replace(tmp, path)  # atomic: a concurrent reader never sees half a file
    except OSError:
        pass  # a read-only cache only costs the rebuild
    return geom
