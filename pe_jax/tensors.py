"""The hand-over of MapTensors from NumPy (precompute/) to the device.

MapTensors is a NamedTuple, so JAX treats it as a pytree without any registration: importing this
module has no side effect.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from precompute.maptensors import MapTensors


def to_device(t: MapTensors, dtype=None) -> MapTensors:
    """Validate and move every array to the default device; floats become ``dtype`` (default: JAX's
    default float, float32 unless x64 is enabled), booleans and integers keep their kind."""
    t.validate()
    fdt = jnp.zeros(()).dtype if dtype is None else dtype

    def conv(x):
        x = np.asarray(x)
        if x.dtype.kind == "f":
            return jnp.asarray(x, dtype=fdt)
        if x.dtype.kind in "iu":
            return jnp.asarray(x, dtype=jnp.int32)
        return jnp.asarray(x)

    return jax.tree_util.tree_map(conv, t)
