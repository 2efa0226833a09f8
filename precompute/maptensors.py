"""MapTensors: the one pytree of padded, fixed-shape arrays that crosses from precompute/ to the kernel,
and its file format.

precompute/ fills it with NumPy arrays for one map and one speed pair (:mod:`precompute.tensors`);
pe_jax moves it to the device at its boundary (a NamedTuple is a pytree as it is). Saved as ``.npz``
with a JSON metadata record (map SHA-256, speeds, discretisation, package version, format version);
:func:`load_tensors` refuses a stale or corrupt file with a message saying which.

This module needs NumPy only, so the kernel can name the type without importing the geometry
(shapely, networkx).

Shapes use R reflex vertices, N regions, M max half-planes per region, E boundary edges,
S max Ω segments per state and K max samples per ray. Direction axis: 0 = ccw, 1 = cw.
"""

from __future__ import annotations

import json
import zipfile
import zlib
from pathlib import Path
from typing import NamedTuple

import numpy as np

from precompute.errors import PeJaxError

FORMAT_VERSION = 14  # 7: region_reflex (escape kinds); 8: region_edges, reflex_region_dist, guard_values; 9: mvg_words;
#                       10: mvg_block_* (the MVG's non-empty blocks); 11: guard_values as codes, guard_quantum;
#                       12: region_grid_threats; 13: the same arrays, fields rebuilt after the segment test's
#                       fix for points within tol of a wall (pe_jax.geometry._edge_blocks); 14: field_tile_*

#: The guard's field holds each distance as a 16-bit code (``guard_values``): d = code · guard_quantum,
#: with GUARD_CODE_INF for inf (nodes outside W). office256's guard field is 0.9 GB instead of 1.8 in
#: float32 (3.6 in float64); the codes round d(·, R) down and d(·, Prev(R)) up (README, "Scale").
GUARD_CODE_DTYPE = np.uint16
GUARD_CODE_INF = int(np.iinfo(GUARD_CODE_DTYPE).max)
GUARD_CODE_MAX = GUARD_CODE_INF - 1  # the largest code of a finite distance

#: The side, in field cells, of the tiles of ``field_tile_reflex`` and ``field_tile_walls``
#: (pe_jax.visibility.reflex_tiles). 2: nearly as few tests a sweep as 1 (office58: 3,182 against 3,010;
#: 4 gave 3,219), and its first build took 2.9–3.4 s against 9–12 s for 1 (scratch; README "Scale").
FIELD_TILE_SIDE = 2


def no_tiles() -> np.ndarray:
    """field_tile_reflex and field_tile_walls until they are filled in (or for a map without reflex vertices)."""
    return np.full((0, 0, 1), -1, np.int32)


class ArtifactError(PeJaxError):
    """A saved MapTensors file is corrupt, stale or for another map."""


class MapTensors(NamedTuple):
    """Everything the kernel needs about one map at one speed pair (all float64 / bool / int32).

    A NamedTuple, so that it is a JAX pytree by JAX's own rules wherever it is used, with no
    registration and so no import side effect (and precompute/ never imports JAX). Change a field
    with ``t._replace(name=value)``."""

    edges: np.ndarray  # (E, 2, 2) boundary edges, W on the left
    region_halfplanes: np.ndarray  # (N, M, 3) rows (nx, ny, c): x inside iff nx·x + ny·y ≤ c for all rows
    region_valid: np.ndarray  # (N, M) bool, real half-planes (padding rows are always satisfied)
    region_edges: np.ndarray  # (N, M, 2, 2) the ccw edge (a, b) of each half-plane row (padding: zeros)
    region_bbox: np.ndarray  # (N, 4) xmin, ymin, xmax, ymax
    mvg: np.ndarray  # (N, N) bool, true diagonal
    mvg_words: np.ndarray  # (N, ⌈N/32⌉) int32: mvg packed, bit b of word w ↔ region 32·w + b (see tensors.mvg_words)
    # the MVG as its non-empty b × b blocks, the regions in the Morton order of their boxes' centres
    # (tensors.mvg_blocks): padded position k ↔ region mvg_block_order[k]
    mvg_block_order: np.ndarray  # (N,) int32
    mvg_block_rows: np.ndarray  # (K,) int32 the row block (b positions from b·row) of each block
    mvg_block_cols: np.ndarray  # (K,) int32 its column block
    mvg_block_edges: np.ndarray  # (K, b, b) bool, the MVG within the block
    threats: np.ndarray  # (N, R, 2) bool, threats[j, v, δ] for a pursuer in region j
    reflex_xy: np.ndarray  # (R, 2)
    reflex_e_a: np.ndarray  # (R, 2)
    reflex_e_b: np.ndarray  # (R, 2)
    reflex_sweep: np.ndarray  # (R,) ccw angle e_a → e_b through the interior
    reflex_dist: np.ndarray  # (R, R) geodesic distances between reflex vertices
    prevention_ray: np.ndarray  # (R, 2, 2, 2) [v, δ] → (start, end) of ρ(v, δ)
    omega_samples: np.ndarray  # (R, 2, K, 2) samples of ρ(v, δ), padded with the last sample
    omega_mask: np.ndarray  # (R, 2, K) bool, Ω(v, δ) over the samples (padding False)
    omega_segments: np.ndarray  # (R, 2, S, 2, 2) maximal runs of kept samples as segments
    omega_segment_valid: np.ndarray  # (R, 2, S) bool
    omega_from_reflex: np.ndarray  # (R_u, R, 2) d(u, Ω(v, δ)) for every reflex vertex u (inf if empty)
    ray_from_reflex: np.ndarray  # (R_u, R, 2) d(u, ρ(v, δ)) to the whole prevention ray
    rvg_adjacent: np.ndarray  # (R, R) bool, the RVG (after forbidden edges) for the rvg_tour evader
    reflex_pred: np.ndarray  # (R, R) int32: the vertex before v on the shortest path u → v (v itself if u = v)
    edge_wedge: np.ndarray  # (E, 2, 2) at each edge's start vertex w: unit directions to the next and the
    #                         previous vertex; free space near w is the ccw sweep from the first to the second
    region_grid: np.ndarray  # (GX, GY, C) int32 regions overlapping each grid cell, −1 padded
    region_grid_frame: np.ndarray  # (4,) x0, y0, cell width, cell height
    region_grid_threats: np.ndarray  # (GX, GY, T) int16: each cell's threats 2v + δ, ascending, −1 padded (tensors.region_grid_threat_slots)
    region_reflex: np.ndarray  # (N, R) bool: reflex vertex v touches region j (its rays or edges bound j)
    reflex_region_dist: np.ndarray  # (R, N) geodesic d(v, R) from each reflex vertex to each closed region
    # the distance field (pe_jax/fields.py): a square grid of nodes with spacing h over W's bounding box
    field_frame: np.ndarray  # (4,) x0, y0, h, occluder margin (= h)
    field_node_inside: np.ndarray  # (GX, GY) bool, node in the closed W
    field_cell_edges: np.ndarray  # (GX−1, GY−1, O) int32 edges within the margin of each cell, −1 padded
    field_values: np.ndarray  # (GX, GY, 5R) exact geodesic values at the nodes: d(·, v) [0, R),
    #   d(·, Ω(v, δ)) at R + 2v + δ, d(·, ρ(v, δ)) at 3R + 2v + δ; shape (0, 0, 5R) until pe_jax fills it
    field_admissible: np.ndarray  # (GX, GY, R) uint8 rounding directions at the nodes: bit 1 ccw, bit 2 cw
    # per tile of FIELD_TILE_SIDE × FIELD_TILE_SIDE cells (pe_jax.visibility.reflex_tiles): the reflex
    # vertices some point of the tile may see, and the walls that may block a segment to one of them;
    # shape (0, 0, 1) until pe_jax fills them with the field
    field_tile_reflex: np.ndarray  # (TX, TY, L) int32, −1 padded, TX = ⌈(GX − 1) / FIELD_TILE_SIDE⌉
    field_tile_walls: np.ndarray  # (TX, TY, O) int32 edges, −1 padded
    guard_values: np.ndarray  # (GX, GY, 2N) uint16 codes of the eq. 3.1 guard's field: d(·, R) at [0, N),
    #   d(·, Prev(R)) at N + R (GUARD_CODE_*); shape (0, 0, 2N) unless a guarded run asked for it
    #   (pe_jax.fields.with_guard_field)
    guard_quantum: np.ndarray  # () the length of one guard code: every geodesic distance in W is ≤ GUARD_CODE_MAX of them

    @property
    def num_reflex(self) -> int:
        return int(self.reflex_xy.shape[0])

    @property
    def num_regions(self) -> int:
        return int(self.mvg.shape[0])

    @property
    def max_threats(self) -> int:
        """The most threats any point's regions can have: the kernel's static number of threat slots
        (the width of region_grid_threats)."""
        return int(self.region_grid_threats.shape[-1])

    def validate(self) -> None:
        """Shape and dtype checks at the hand-over to the kernel; raises ArtifactError."""
        R, N = self.num_reflex, self.num_regions
        expect = {
            "region_halfplanes": (N, None, 3), "region_valid": (N, None), "region_bbox": (N, 4),
            "mvg": (N, N), "mvg_words": (N, max(1, -(-N // 32))), "mvg_block_order": (N,),
            "mvg_block_rows": (len(self.mvg_block_edges),), "mvg_block_cols": (len(self.mvg_block_edges),),
            "mvg_block_edges": (None, None, None), "threats": (N, R, 2), "reflex_xy": (R, 2), "reflex_e_a": (R, 2),
            "reflex_e_b": (R, 2), "reflex_sweep": (R,), "reflex_dist": (R, R),
            "prevention_ray": (R, 2, 2, 2), "omega_samples": (R, 2, None, 2), "omega_mask": (R, 2, None),
            "omega_segments": (R, 2, None, 2, 2), "omega_segment_valid": (R, 2, None),
            "omega_from_reflex": (R, R, 2), "edges": (None, 2, 2), "reflex_pred": (R, R), "rvg_adjacent": (R, R), "ray_from_reflex": (R, R, 2),
            "edge_wedge": (None, 2, 2), "region_grid": (None, None, None), "region_grid_frame": (4,),
            "region_grid_threats": (None, None, None),
            "region_reflex": (N, R), "region_edges": (N, None, 2, 2), "reflex_region_dist": (R, N),
            "guard_values": (None, None, 2 * N), "guard_quantum": (),
            "field_frame": (4,), "field_node_inside": (None, None), "field_cell_edges": (None, None, None),
            "field_values": (None, None, 5 * R), "field_admissible": (None, None, R),
            "field_tile_reflex": (None, None, None), "field_tile_walls": (None, None, None),
        }
        for name, shape in expect.items():
            arr = getattr(self, name)
            if arr.ndim != len(shape) or any(s is not None and s != a for s, a in zip(shape, arr.shape)):
                raise ArtifactError(f"MapTensors.{name} has shape {arr.shape}, expected {shape}")
        if not np.array_equal(self.mvg, self.mvg.T):
            raise ArtifactError("MapTensors.mvg is not symmetric")
        if not np.array_equal(np.sort(self.mvg_block_order), np.arange(N)):
            raise ArtifactError("MapTensors.mvg_block_order is not an order of the regions")
        if not np.array_equal(self.mvg_from_blocks(), self.mvg):
            raise ArtifactError("MapTensors.mvg_block_* do not hold the MVG")
        if self.region_grid_threats.shape[:2] != self.region_grid.shape[:2]:
            raise ArtifactError(f"MapTensors.region_grid_threats has shape {self.region_grid_threats.shape} for a "
                                f"{self.region_grid.shape[0]}×{self.region_grid.shape[1]} region grid")
        gx, gy = self.field_node_inside.shape
        if self.field_cell_edges.shape[:2] != (gx - 1, gy - 1):
            raise ArtifactError(f"MapTensors.field_cell_edges has shape {self.field_cell_edges.shape} for a {gx}×{gy} grid")
        for name in ("field_values", "field_admissible", "guard_values"):
            if getattr(self, name).shape[:2] not in ((gx, gy), (0, 0)):
                raise ArtifactError(f"MapTensors.{name} has shape {getattr(self, name).shape} for a {gx}×{gy} grid")
        tiles = (-(-(gx - 1) // FIELD_TILE_SIDE), -(-(gy - 1) // FIELD_TILE_SIDE))
        for name in ("field_tile_reflex", "field_tile_walls"):
            if getattr(self, name).shape[:2] not in (tiles, (0, 0)):
                raise ArtifactError(f"MapTensors.{name} has shape {getattr(self, name).shape} for a {gx}×{gy} grid")
        if self.has_guard_field and self.guard_values.dtype != GUARD_CODE_DTYPE:
            raise ArtifactError(f"MapTensors.guard_values holds {self.guard_values.dtype}, expected {np.dtype(GUARD_CODE_DTYPE)} codes")

    def mvg_from_blocks(self) -> np.ndarray:
        """The (N, N) MVG that the mvg_block_* arrays hold."""
        K, b, _ = self.mvg_block_edges.shape
        N = self.num_regions
        nb = -(-N // b)
        padded = np.zeros((nb, nb, b, b), bool)
        padded[self.mvg_block_rows, self.mvg_block_cols] = self.mvg_block_edges
        padded = padded.transpose(0, 2, 1, 3).reshape(nb * b, nb * b)[:N, :N]
        out = np.zeros((N, N), bool)
        out[np.ix_(self.mvg_block_order, self.mvg_block_order)] = padded
        return out

    @property
    def has_field(self) -> bool:
        """Whether the field values are filled in (pe_jax.fields.with_field)."""
        return self.field_values.shape[0] > 0

    @property
    def has_reflex_tiles(self) -> bool:
        """Whether the tiles' reflex vertices and walls are filled in (pe_jax.fields.with_field)."""
        return self.field_tile_reflex.shape[0] > 0

    def without_reflex_tiles(self) -> MapTensors:
        """These tensors with no reflex tiles: every sweep tests every vertex against every wall."""
        return self._replace(field_tile_reflex=no_tiles(), field_tile_walls=no_tiles())

    @property
    def has_guard_field(self) -> bool:
        """Whether the guard's field columns are filled in (pe_jax.fields.with_guard_field)."""
        return self.guard_values.shape[0] > 0


#: zlib level of the tensor files. office256's: level 1 writes them in 3.2–3.5 s and 116 MB, NumPy's
#: savez_compressed (level 6) in 5.5–6.0 s and 101 MB; loading takes 0.9 s either way
#: (benchmarks/precompute_shortcuts.py save-tensors office256).
TENSOR_ZIP_LEVEL = 1


def save_tensors(path: str | Path, tensors: MapTensors, metadata: dict) -> None:
    """Write ``tensors`` and ``metadata`` (JSON-serialisable) to ``path``: an .npz archive, as
    np.savez_compressed writes it but at :data:`TENSOR_ZIP_LEVEL`, which NumPy takes no argument for."""
    meta = {"format_version": FORMAT_VERSION, **metadata}
    arrays = {"__metadata__": np.frombuffer(json.dumps(meta).encode(), dtype=np.uint8), **tensors._asdict()}
    with zipfile.ZipFile(path, "w", compression=zipfile.ZIP_DEFLATED, compresslevel=TENSOR_ZIP_LEVEL) as archive:
        for name, array in arrays.items():
            with archive.open(f"{name}.npy", "w", force_zip64=True) as fh:
                np.lib.format.write_array(fh, np.asanyarray(array), allow_pickle=False)


def load_tensors(path: str | Path, expect: dict | None = None) -> tuple[MapTensors, dict]:
    """Read a MapTensors file; ``expect`` holds metadata values that must match (e.g. the map's
    ``map_sha256``, ``vp``, ``ve``). Raises ArtifactError naming what is wrong."""
    p = Path(path)
    try:
        with np.load(p, allow_pickle=False) as z:
            data = {k: z[k] for k in z.files}
    except FileNotFoundError:
        raise ArtifactError(f"tensor file not found: {p}") from None
    except (zipfile.BadZipFile, zlib.error, ValueError, OSError, EOFError):
        raise ArtifactError(f"{p} is not a readable MapTensors file: corrupt, truncated or not an .npz archive") from None
    if "__metadata__" not in data:
        raise ArtifactError(f"{p} has no pe-jax metadata record; it was not written by `pe-jax precompute`")
    try:
        meta = json.loads(data.pop("__metadata__").tobytes().decode())
    except (UnicodeDecodeError, json.JSONDecodeError):
        raise ArtifactError(f"{p}: its metadata record is corrupt") from None
    if meta.get("format_version") != FORMAT_VERSION:
        raise ArtifactError(f"{p} has tensor format {meta.get('format_version')}, this pe-jax reads {FORMAT_VERSION}; "
                            "rebuild it with `pe-jax precompute --force`")
    for key, want in (expect or {}).items():
        have = meta.get(key)
        same = np.isclose(have, want, rtol=1e-12, atol=0) if isinstance(want, float) and isinstance(have, float) else have == want
        if not same:
            raise ArtifactError(f"{p} is stale: it was built with {key} = {have!r}, expected {want!r}; "
                                "rebuild it with `pe-jax precompute --force`")
    missing = [name for name in MapTensors._fields if name not in data]
    if missing:
        raise ArtifactError(f"{p} is corrupt: arrays missing: {', '.join(missing)}")
    t = MapTensors(**{name: data[name] for name in MapTensors._fields})
    t.validate()
    return t, meta
