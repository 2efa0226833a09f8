"""Named maps, scenarios and experiments, and the public Python API (:mod:`sims.api`).

``import sims as pe``: :func:`~sims.api.load_map`, :func:`~sims.api.build`,
:func:`~sims.api.map_tensors`, :func:`~sims.api.simulate` (→ :class:`~sims.api.Result`),
:func:`~sims.api.summarise`, :func:`~sims.api.sweep_ratios` (→ :class:`~sims.api.SweepResult`), with
:class:`~pe_jax.spec.RunSpec` and :class:`~precompute.errors.PeJaxError`. The bundled maps ship as
package data in ``sims/maps`` (:func:`bundled_maps`). Importing the package imports neither JAX
nor matplotlib.
"""

from sims.maps import bundled_maps, resolve_map
from sims.api import (PeJaxError, Result, RunSpec, SweepResult, build, load_map, map_tensors, simulate, summarise,
                      sweep_ratios)

__all__ = ["PeJaxError", "Result", "RunSpec", "SweepResult", "build", "bundled_maps", "load_map", "map_tensors",
           "resolve_map", "simulate", "summarise", "sweep_ratios"]
