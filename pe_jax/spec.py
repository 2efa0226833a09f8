"""One run's settings, defined once: :class:`RunSpec`.

Every setting of a simulation run and its default lives here, and nowhere else: the command line
takes its option defaults from these fields, a sweep job holds a RunSpec, and the spec builds the
kernel's static configuration and parameters (:meth:`RunSpec.kernel_config`,
:meth:`RunSpec.kernel_params`); the plain reference (``sims/reference.py``) reads it directly.

Importing this module does not import JAX (the kernel is imported by the two builders only), so the
command line can show its options and the reference can run without it.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

from precompute.errors import PeJaxError

#: The kernel's geodesic modes (pe_jax.kernel): ``field`` reads the S set's geodesics from the
#: distance field, ``exact`` evaluates each by visibility against every boundary edge.
GEODESIC_MODES = ("field", "exact")
#: How start states are drawn without a scenario or a fixed start: uniform in W with surveillance
#: holding (random); also with eq. 3.1's condition that the evader cannot escape at once (eq31); or
#: conditioned on the pursuer being in the S set of its start, P_0 ∈ S(E_0, P_0) (s_set); or in the
#: guarded S set of its start (guarded: also eq. 3.1 holds, docs/step.md "The eq. 3.1 guard").
START_MODES = ("random", "eq31", "s_set", "guarded")
#: The S set the pursuers are judged by: eq. 5.1's (none, the thesis) or eq. 5.1's intersected with
#: eq. 3.1's condition for every escapable region (eq31, the guarded S set; definitions §5b).
GUARDS = ("none", "eq31")
#: The escape kinds of the per-trajectory results (docs/step.md "Escape accounting"): thesis §5.1's
#: type 1 (the escape rounds no reflex vertex) and type 2 (it goes around one). The kernel codes
#: them 1 and 2 (0: no escape); tables hold the names ("" for none).
ESCAPE_KINDS = ("type1", "type2")
#: The causes of a first S-empty step, coded likewise: no candidate keeps MVG adjacency with E'
#: (region), or some do and each of them violates an eq. 5.1 constraint (threat), or some of those
#: satisfy eq. 5.1 and each of them fails the eq. 3.1 guard (guard).
S_EMPTY_CAUSES = ("region", "threat", "guard")


@dataclass(frozen=True)
class RunSpec:
    """What a simulation run is: everything recorded next to its results.

    Speeds ``vp``, ``ve`` and the time step ``dt``; ``steps`` T per trajectory; ``n`` trajectories
    drawn from ``seed``; the ``evader`` and ``pursuer`` policies (names of the kernel's and the
    reference's registries); ``n_headings`` K pursuer headings (candidates: P and K moves);
    ``turn_sigma``, the random walk's heading noise per step (rad); ``scenario`` (a scenario of the
    map: its start positions) or ``start`` ((Ex, Ey), (Px, Py)) or else ``starts`` (see
    :data:`START_MODES`); the kernel's ``geodesic`` mode; ``guard`` (see :data:`GUARDS`);
    ``evader_headings`` H of the adversary;
    ``waypoints`` ((x, y), ...) of the waypoints evader; ``trace_stride`` (0: no traces)."""

    vp: float
    ve: float
    dt: float = 0.05
    steps: int = 500
    n: int = 1024
    seed: int = 0
    evader: str = "random_walk"
    pursuer: str = "s_set"
    n_headings: int = 32
    turn_sigma: float = 0.3
    scenario: str | None = None
    starts: str = "random"
    geodesic: str = "field"
    evader_headings: int = 16
    waypoints: tuple = ()
    trace_stride: int = 0
    start: tuple | None = None
    guard: str = "none"

    def validate(self) -> None:
        """Raise PeJaxError naming the first bad setting (policy names are checked by the registries)."""
        for name in ("vp", "ve", "dt"):
            v = getattr(self, name)
            if not (v > 0 and math.isfinite(v)):
                raise PeJaxError(f"--{name} must be a positive number, got {v}")
        if self.steps < 1 or self.n < 1:
            raise PeJaxError(f"--steps and -n must be at least 1 (got {self.steps}, {self.n})")
        if self.starts not in START_MODES:
            raise PeJaxError(f"unknown start option '{self.starts}' (known: {', '.join(START_MODES)})")
        if self.geodesic not in GEODESIC_MODES:
            raise PeJaxError(f"unknown geodesic mode '{self.geodesic}' (known: {', '.join(GEODESIC_MODES)})")
        if self.guard not in GUARDS:
            raise PeJaxError(f"unknown guard '{self.guard}' (known: {', '.join(GUARDS)})")
        if self.evader == "waypoints" and not self.waypoints:
            raise PeJaxError("the waypoints evader needs --waypoints")
        if self.trace_stride < 0 or self.n_headings < 1 or self.evader_headings < 1:
            raise PeJaxError("--trace-stride must be ≥ 0 and the heading counts ≥ 1")

    @property
    def ratio(self) -> float:
        """Vp/Ve."""
        return self.vp / self.ve

    def replace(self, **changes) -> RunSpec:
        """A copy with some settings changed (``dataclasses.replace``)."""
        return dataclasses.replace(self, **changes)

    def as_dict(self) -> dict:
        """Every setting by name, as recorded in summaries."""
        return dataclasses.asdict(self)

    # the builders import the kernel (and so JAX) when called, not when this module is imported

    def kernel_params(self, scale: float, dtype=None):
        """The kernel's SimParams (a pytree) for a map of this scale, floats of ``dtype`` (default:
        JAX's default float); the tolerance is :func:`precompute.tolerances.kernel_tolerance`'s."""
        from pe_jax import kernel

        return kernel.make_params(self, scale, dtype)

    def kernel_config(self, tensors, params=None):
        """The kernel's static SimConfig for these map tensors (threat slots sized to the map); with
        ``params``, field-mode moves test only local edges where every move fits the field's margin."""
        from pe_jax import kernel

        return kernel.config_for(tensors, self, params)


def default(name: str):
    """The default of RunSpec field ``name`` (for the command line's option defaults)."""
    (f,) = [f for f in dataclasses.fields(RunSpec) if f.name == name]
    if f.default is dataclasses.MISSING:
        raise KeyError(f"RunSpec.{name} has no default")
    return f.default
