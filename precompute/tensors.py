"""MapTensors: the one pytree of padded, fixed-shape arrays that crosses from precompute/ to the kernel.

precompute/ fills it with NumPy arrays for one map and one speed pair; pe_jax registers the class as a
pytree and moves it to the device at its boundary. Saved as ``.npz`` with a JSON metadata record
(map SHA-256, speeds, discretisation, package version, format version); :func:`load_tensors` refuses
a stale or corrupt file with a message saying which.

Shapes use R reflex vertices, N regions, M max half-planes per region, E boundary edges,
S max Ω segments per state and K max samples per ray. Direction axis: 0 = ccw, 1 = cw.
"""

from __future__ import annotations

import json
import zipfile
from dataclasses import dataclass, fields
from pathlib import Path

import numpy as np

from precompute.build import MapGeometry
from precompute.errors import PeJaxError
from precompute.omega import OmegaResult, state_ray_index

FORMAT_VERSION = 1


class ArtifactError(PeJaxError):
    """A saved MapTensors file is corrupt, stale or for another map."""


@dataclass(frozen=True)
class MapTensors:
    """Everything the kernel needs about one map at one speed pair (all float64 / bool / int32)."""

    edges: np.ndarray  # (E, 2, 2) boundary edges, W on the left
    region_halfplanes: np.ndarray  # (N, M, 3) rows (nx, ny, c): x inside iff nx·x + ny·y ≤ c for all rows
    region_valid: np.ndarray  # (N, M) bool, real half-planes (padding rows are always satisfied)
    region_bbox: np.ndarray  # (N, 4) xmin, ymin, xmax, ymax
    mvg: np.ndarray  # (N, N) bool, true diagonal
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

    @property
    def num_reflex(self) -> int:
        return int(self.reflex_xy.shape[0])

    @property
    def num_regions(self) -> int:
        return int(self.mvg.shape[0])

    def validate(self) -> None:
        """Shape and dtype checks at the hand-over to the kernel; raises ArtifactError."""
        R, N = self.num_reflex, self.num_regions
        expect = {
            "region_halfplanes": (N, None, 3), "region_valid": (N, None), "region_bbox": (N, 4),
            "mvg": (N, N), "threats": (N, R, 2), "reflex_xy": (R, 2), "reflex_e_a": (R, 2),
            "reflex_e_b": (R, 2), "reflex_sweep": (R,), "reflex_dist": (R, R),
            "prevention_ray": (R, 2, 2, 2), "omega_samples": (R, 2, None, 2), "omega_mask": (R, 2, None),
            "omega_segments": (R, 2, None, 2, 2), "omega_segment_valid": (R, 2, None),
            "omega_from_reflex": (R, R, 2), "edges": (None, 2, 2),
        }
        for name, shape in expect.items():
            arr = getattr(self, name)
            if arr.ndim != len(shape) or any(s is not None and s != a for s, a in zip(shape, arr.shape)):
                raise ArtifactError(f"MapTensors.{name} has shape {arr.shape}, expected {shape}")
        if not np.array_equal(self.mvg, self.mvg.T):
            raise ArtifactError("MapTensors.mvg is not symmetric")


def build_tensors(geom: MapGeometry, omega: OmegaResult) -> MapTensors:
    """Fill MapTensors from the geometry and the Ω-borders at one speed ratio."""
    R, N = geom.num_reflex, geom.num_regions
    # regions as half-planes: ccw rings, so inside is to the left of every edge
    rings = [np.asarray(r.exterior.coords)[:-1] for r in geom.regions]
    M = max(len(r) for r in rings)
    hp = np.zeros((N, M, 3))
    hp[:, :, 2] = 1.0  # padding rows 0·x ≤ 1
    valid = np.zeros((N, M), dtype=bool)
    for j, ring in enumerate(rings):
        a, b = ring, np.roll(ring, -1, axis=0)
        d = b - a
        n = np.stack([d[:, 1], -d[:, 0]], axis=1)  # outward normal of a ccw ring
        n /= np.linalg.norm(n, axis=1, keepdims=True)
        hp[j, : len(ring), :2] = n
        hp[j, : len(ring), 2] = (n * a).sum(axis=1)
        valid[j, : len(ring)] = True
    bbox = np.array([r.bounds for r in geom.regions]).reshape(N, 4)

    K = max(len(s) for s in omega.legs.samples) if R else 1
    samples = np.zeros((R, 2, K, 2))
    mask = np.zeros((R, 2, K), dtype=bool)
    ray = np.zeros((R, 2, 2, 2))
    segs_list = {}
    for v in range(R):
        for d in (0, 1):
            xy = omega.legs.samples[state_ray_index((v, d))]
            samples[v, d, : len(xy)] = xy
            samples[v, d, len(xy):] = xy[-1]
            mask[v, d, : len(xy)] = omega.masks[(v, d)]
            r = geom.prevention_ray(v, d)
            ray[v, d] = [r.start, r.end]
            segs_list[(v, d)] = omega.segments((v, d))
    S = max([len(s) for s in segs_list.values()] + [1])
    segs = np.zeros((R, 2, S, 2, 2))
    seg_valid = np.zeros((R, 2, S), dtype=bool)
    for (v, d), lst in segs_list.items():
        for k, s in enumerate(lst):
            segs[v, d, k] = s
            seg_valid[v, d, k] = True
    # d(u, Ω(v, δ)) = min over the border's segments; padding segments are masked out
    from_reflex = np.full((R, R, 2), np.inf)
    if R and seg_valid.any():
        flat = segs[seg_valid]  # (Z, 2, 2)
        owner = np.argwhere(seg_valid)  # (Z, 3): v, δ, k
        dist = geom.geodesic.reflex_to_segments(flat[:, 0], flat[:, 1])  # (R, Z)
        for z, (v, d, _) in enumerate(owner):
            from_reflex[:, v, d] = np.minimum(from_reflex[:, v, d], dist[:, z])
    t = MapTensors(
        edges=geom.edges.copy(),
        region_halfplanes=hp,
        region_valid=valid,
        region_bbox=bbox,
        mvg=geom.mvg_mat.copy(),
        threats=geom.threats.copy(),
        reflex_xy=np.array([v.xy for v in geom.reflex]).reshape(R, 2),
        reflex_e_a=np.array([v.e_a for v in geom.reflex]).reshape(R, 2),
        reflex_e_b=np.array([v.e_b for v in geom.reflex]).reshape(R, 2),
        reflex_sweep=np.array([v.sweep for v in geom.reflex]).reshape(R),
        reflex_dist=geom.geodesic.D.copy(),
        prevention_ray=ray,
        omega_samples=samples,
        omega_mask=mask,
        omega_segments=segs,
        omega_segment_valid=seg_valid,
        omega_from_reflex=from_reflex,
    )
    t.validate()
    return t


def save_tensors(path: str | Path, tensors: MapTensors, metadata: dict) -> None:
    """Write ``tensors`` and ``metadata`` (JSON-serialisable) to ``path`` (.npz)."""
    meta = {"format_version": FORMAT_VERSION, **metadata}
    arrays = {f.name: getattr(tensors, f.name) for f in fields(MapTensors)}
    with open(path, "wb") as fh:
        np.savez_compressed(fh, __metadata__=np.frombuffer(json.dumps(meta).encode(), dtype=np.uint8), **arrays)


def load_tensors(path: str | Path, expect: dict | None = None) -> tuple[MapTensors, dict]:
    """Read a MapTensors file; ``expect`` holds metadata values that must match (e.g. the map's
    ``map_sha256``, ``vp``, ``ve``). Raises ArtifactError naming what is wrong."""
    p = Path(path)
    try:
        with np.load(p, allow_pickle=False) as z:
            data = {k: z[k] for k in z.files}
    except FileNotFoundError:
        raise ArtifactError(f"tensor file not found: {p}") from None
    except (zipfile.BadZipFile, ValueError, OSError, EOFError):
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
    missing = [f.name for f in fields(MapTensors) if f.name not in data]
    if missing:
        raise ArtifactError(f"{p} is corrupt: arrays missing: {', '.join(missing)}")
    t = MapTensors(**{f.name: data[f.name] for f in fields(MapTensors)})
    t.validate()
    return t, meta
