"""Every geometric tolerance of pe-jax, named once.

Tolerances are relative to the map's scale (the larger side of its bounding box), so a map drawn in
millimetres behaves like the same map in metres. :class:`Tolerances` turns them into absolute values
for one map.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

#: Lengths below REL_LENGTH * scale are zero: coincident points, collinear vertices, ray hits.
REL_LENGTH = 1e-9
#: Grid of the snap-rounding noder that builds the arrangement (shapely ``grid_size``). Snap rounding
#: is what makes the noding robust (shapely issue 1736: un-noded lines lose faces in polygonize).
REL_SNAP_GRID = 1e-11
#: Growth of W for "segment inside W" tests, so segments along the boundary count as inside (W is closed).
REL_INSIDE_GROWTH = 1e-9
#: Angles (as sines / cross products of unit vectors) below this are zero: collinear, parallel, on a line.
ANGLE = 1e-9


#: The snap grid never goes below this many float64 ulps of the map's largest coordinate, so that
#: snap rounding stays meaningful for maps far from the origin.
SNAP_GRID_MIN_ULPS = 64


@dataclass(frozen=True)
class Tolerances:
    """Absolute tolerances for one map of the given scale (larger bounding-box side) and magnitude
    (largest absolute coordinate)."""

    scale: float
    magnitude: float = 0.0

    @property
    def length(self) -> float:
        return REL_LENGTH * self.scale

    @property
    def snap_grid(self) -> float:
        return max(REL_SNAP_GRID * self.scale, SNAP_GRID_MIN_ULPS * float(np.spacing(self.magnitude)))

    @property
    def inside_growth(self) -> float:
        return REL_INSIDE_GROWTH * self.scale

    @property
    def angle(self) -> float:
        return ANGLE


#: The kernel's and the reference's geometric tolerance, relative to the map's scale, per float
#: width: float64 resolves 1e-9·scale; float32 (24-bit mantissa, ~6e-8 relative) needs far more room
#: for the rounding of sums of lengths, measured with the float32 vs float64 agreement tests.
REL_KERNEL_F64 = 1e-9
REL_KERNEL_F32 = 2e-5

#: How far short of a wall a blocked mover stops (docs/step.md "Free length"), relative to the scale,
#: per float width: a few kernel tolerances off the wall, so that the stopped point is strictly
#: inside W for every later test, and small against a step. float64: 1000 tolerances; float32: 5.
#: (Until 2026-12-22 float32 also used 1000 of its tolerances, 2 % of the map's scale: more than any
#: step, so a blocked move did not move at all, and a pursuer within one step of a wall could not
#: step up to it. README, "A third surprise".)
REL_BACKOFF_F64 = 1e-6
REL_BACKOFF_F32 = 1e-4


def kernel_tolerance(scale: float, x64: bool = True) -> float:
    """The simulation's tolerance (a length) for a map of this scale: the kernel in float64 and the
    reference use ``x64=True``; the kernel in float32 ``x64=False``."""
    return (REL_KERNEL_F64 if x64 else REL_KERNEL_F32) * float(scale)


def wall_backoff(scale: float, x64: bool = True) -> float:
    """How far short of a wall a blocked mover stops (a length) for a map of this scale, per float
    width as :func:`kernel_tolerance`."""
    return (REL_BACKOFF_F64 if x64 else REL_BACKOFF_F32) * float(scale)
