"""The README's measured claims, asserted as stated (issue 15, item 4).

- "Geodesic modes": the distance field's error is at most √2·h, with h ≈ √(bbox area / 65536), and on
  10⁴ random points per map it is far smaller. Per map, the max and the p99 of |field − exact| over
  the points of tests/test_fields.py (seed 12) are asserted at their measured level × 1.5 (and the max
  under √2·h): a change of the field that makes it worse fails here even while it stays under the bound.
  The field and the jitted comparison are tests/test_fields.py's own (imported, so a session running
  both builds each field and compiles each comparison once). The four small maps run by default; the
  maps whose fields take minutes on two cores (office58: about 4, comb and office58_tree: 3-4) are slow.
- "Measured": the critical ratio (fixed point, ±10⁻³) is 1.0 on every bundled map but l_shape (no RVG
  legs: no Ω ever empties). Every map runs by default (the geometry is the session's; the bisection
  takes under a second even on comb and office58).

Table 4.1 and Prop. 4.2 are in tests/test_reproduce.py, the executors' and the sharding's identity on a
non-trivial case in tests/test_executors.py and tests/test_sharding.py.
"""

from __future__ import annotations

import math

import jax
import numpy as np
import pytest
from helpers import geometry
from kernel_helpers import random_points
from test_fields import _field_and_exact, field_tensors

import pe_jax.fields as F
from precompute import omega as O
from sims.maps import bundled_maps

# ----------------------------------------------------------------------------------------------
# the distance field's error

#: name → (max, p99) of |field − exact| (lengths) over the finite values at tests/test_fields.py's
#: 10⁴ random points (seed 12), measured on this 2-core machine in float64, and √2·h beside them.
#: (Other seeds, 1 and 2: maxima within 10 % of these, l_shape's up to 2×; p99 within 50 %.)
FIELD_ERROR = {
    "l_shape": (4.373e-4, 3.593e-5),  # √2·h = 0.01105: max 4.0 %, p99 0.33 % of it
    "spike": (3.901e-2, 6.074e-4),  # √2·h = 0.06536: max 60 %, p99 0.93 %
    "zigzag4": (4.519e-2, 4.088e-3),  # √2·h = 0.07096: max 64 %, p99 5.8 %
    "pillar5": (2.876e-2, 9.939e-4),  # √2·h = 0.06052: max 48 %, p99 1.6 %
    "pillar5_with_corners": (3.885e-2, 1.444e-3),  # √2·h = 0.06052: max 64 %, p99 2.4 %
    "comb": (5.957e-2, 1.815e-2),  # √2·h = 0.1039: max 57 %, p99 17 %
    "office58_tree": (9.381e-2, 2.150e-2),  # √2·h = 0.1353: max 69 %, p99 16 %
    "office58": (9.381e-2, 2.150e-2),  # the same as office58_tree's (the same walls and vertices)
}
MARGIN = 1.5
SLOW_FIELDS = ("pillar5_with_corners", "comb", "office58_tree", "office58")
FIELD_MAPS = [pytest.param(n, marks=pytest.mark.slow) if n in SLOW_FIELDS else n for n in FIELD_ERROR]


@pytest.mark.x64
@pytest.mark.parametrize("name", FIELD_MAPS)
def test_field_error_at_its_measured_level(name):
    g, t, tol = field_tensors(name)
    assert g.num_reflex > 0
    xmin, ymin, xmax, ymax = g.spec.polygon.bounds
    h = float(np.asarray(t.field_frame)[2])
    assert h == pytest.approx(math.sqrt((xmax - xmin) * (ymax - ymin) / 65536), rel=0.05)  # the README's h
    if name == "office58":
        assert round(h, 3) == 0.096  # README: "0.096 m on office58"
    pts = random_points(g, 10_000, np.random.default_rng(12))  # tests/test_fields.py's points and batches
    out = [jax.device_get(_field_and_exact(pts[i:i + 2500], t, tol)) for i in range(0, len(pts), 2500)]
    field, exact = (np.concatenate(x) for x in list(zip(*out))[:2])
    assert (np.isinf(field) == np.isinf(exact)).all()
    err = np.abs(field - exact)[np.isfinite(exact)]
    bound = F.error_bound(t)
    worst, p99 = float(err.max()), float(np.quantile(err, 0.99))
    want_max, want_p99 = FIELD_ERROR[name]
    print(f"{name}: h = {h:.5g}, √2·h = {bound:.5g}; {err.size} values: max {worst:.4g} ({worst / bound:.1%} of "
          f"√2·h; asserted ≤ {MARGIN * want_max:.4g}), p99 {p99:.4g} ({p99 / bound:.2%}; asserted ≤ "
          f"{MARGIN * want_p99:.4g})")
    assert worst <= bound + 1e-9 * g.spec.tol.scale
    assert worst <= MARGIN * want_max
    assert p99 <= MARGIN * want_p99
    assert p99 <= 0.25 * bound  # "far smaller" holds for the bulk of the points (not for the max: see FIELD_ERROR)


# ----------------------------------------------------------------------------------------------
# the critical ratio on every bundled map

RESOLUTION = 1e-3  # the README's ±10⁻³ (critical_ratio's default)


def test_the_bundled_maps_are_the_ones_measured():
    assert bundled_maps(large=False) == sorted(["comb", "l_shape", "office58", "office58_tree", "pillar5",
                                                "pillar5_with_corners", "spike", "zigzag4"])
    assert bundled_maps() == sorted(bundled_maps(large=False) + ["office128", "office256"])


@pytest.mark.parametrize("name", bundled_maps(large=False))
def test_critical_ratio_as_stated(name):
    g = geometry(name)
    c = O.critical_ratio(g, "fixedpoint", resolution=RESOLUTION)
    print(f"{name}: critical ratio {c.ratio} (below: {c.below}), {len(c.collapsing)} states collapse, "
          f"{c.evaluations} Ω evaluations")
    legs = O.leg_distances(g)
    if name == "l_shape":  # no RVG legs: no Ω ever empties, whatever the speeds
        assert g.legs == {} and g.rvg.number_of_edges() == 0
        assert c.ratio == 0.0 and c.collapsing == []
        assert O.compute_omega(g, 0.05, "fixedpoint", legs=legs).empty_states() == []
        return
    assert g.legs  # the RVG has legs, so Ω can empty
    assert abs(c.ratio - 1.0) <= RESOLUTION and 1.0 - RESOLUTION <= c.below < c.ratio and c.collapsing
    # independently of the bisection: nothing empty at 1.0, something empty a resolution below it
    assert O.compute_omega(g, 1.0, "fixedpoint", legs=legs).empty_states() == []
    assert O.compute_omega(g, 1.0 - RESOLUTION, "fixedpoint", legs=legs).empty_states()
