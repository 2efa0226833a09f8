"""Eq. 3.1's escapable and prevention regions, and the threat table of definitions §5.

Direction index 0 is ccw, 1 is cw throughout. The prevention ray of (v, ccw) is ρ_b, of (v, cw) ρ_a:
the inflection ray collinear with the edge the evader ends up beside (definitions §2).
"""

from __future__ import annotations

import networkx as nx
import numpy as np
import shapely
from shapely.geometry import Polygon

from precompute.geometry import SECTOR_A, SECTOR_B, ReflexVertex

DIR_CCW, DIR_CW = 0, 1
#: Sector an evader rounding v ends in, per direction: ccw ends in B (beside e_b), cw in A (beside e_a).
END_SECTOR = {DIR_CCW: SECTOR_B, DIR_CW: SECTOR_A}
#: Which inflection ray (index 0 = ρ_a, 1 = ρ_b) prevents an escape rounding v in each direction.
PREVENTION_RAY = {DIR_CCW: 1, DIR_CW: 0}


def mvg_matrix(mvg: nx.Graph, n: int) -> np.ndarray:
    """The MVG as an (n, n) boolean matrix with a true diagonal."""
    m = np.zeros((n, n), dtype=bool)
    for i, j in mvg.edges():
        m[i, j] = m[j, i] = True
    np.fill_diagonal(m, True)
    return m


def escapable_regions(mvg_mat: np.ndarray, j: int) -> np.ndarray:
    """Eq. 3.1: regions not MVG-adjacent to the pursuer's region R_j. → indices."""
    return np.flatnonzero(~mvg_mat[j])


def prevention_regions(mvg_mat: np.ndarray, r: int) -> np.ndarray:
    """Eq. 3.1: the regions MVG-adjacent to the escapable region R (a pursuer there sees all of R)."""
    return np.flatnonzero(mvg_mat[r])


def reflex_incidence(regions: list[Polygon], reflex: list[ReflexVertex], tol_len: float) -> list[list[tuple[int, int]]]:
    """For each reflex vertex, the (region, sector) pairs of the regions touching it.

    Rays and edges through v are partition lines, so each touching region lies in one sector;
    the direction to its centroid tells which.
    """
    out: list[list[tuple[int, int]]] = [[] for _ in reflex]
    if not regions or not reflex:
        return out
    arr = np.array(regions, dtype=object)
    pts = shapely.points(np.array([v.xy for v in reflex]))
    tree = shapely.STRtree(arr)
    vi, ri = tree.query(pts, predicate="dwithin", distance=tol_len)
    cent = shapely.get_coordinates(shapely.centroid(arr))
    for v, r in zip(vi, ri):
        sector = int(reflex[v].sector_of(cent[r] - reflex[v].xy))
        out[int(v)].append((int(r), sector))
    for lst in out:
        lst.sort()
    return out


def threat_table(mvg_mat: np.ndarray, incidence: list[list[tuple[int, int]]]) -> np.ndarray:
    """threats[j, v, δ]: whether (v, δ) is a threat for a pursuer in region R_j (definitions §5).

    (v, δ) threatens R_j when v touches a region MVG-adjacent to R_j and rounding v in direction δ
    enters a region touching v (one in the sector the evader ends in) that is not MVG-adjacent to R_j.
    Shape (num_regions, num_reflex, 2).
    """
    n = mvg_mat.shape[0]
    out = np.zeros((n, len(incidence), 2), dtype=bool)
    for v, lst in enumerate(incidence):
        if not lst:
            continue
        touching = np.array([r for r, _ in lst])
        sectors = np.array([s for _, s in lst])
        seen = mvg_mat[:, touching].any(axis=1)  # (n,) v touches a region visible from R_j
        for d, sector in END_SECTOR.items():
            entered = touching[sectors == sector]
            if len(entered):
                hidden = (~mvg_mat[:, entered]).any(axis=1)
                out[:, v, d] = seen & hidden
    return out
