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
    default float, float32 unless x64 is enabled), booleans and signed integers keep their kind
    (int32), unsigned ones their width (the guard's 16-bit codes, the 8-bit rounding directions).
    Arrays already on the device in their final dtype are kept, not copied."""
    t.validate()
    fdt = jnp.zeros(()).dtype if dtype is None else dtype

    def conv(x):
        kind = np.dtype(x.dtype).kind
        target = fdt if kind == "f" else jnp.int32 if kind == "i" else x.dtype
        if isinstance(x, jax.Array) and x.dtype == target:
            return x  # already there (the guard field is built on the device): no second copy
        return jnp.asarray(np.asarray(x), dtype=target)

    return jax.tree_util.tree_map(conv, t)
