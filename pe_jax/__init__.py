"""pe-jax: visibility-based pursuit-evasion in polygonal maps, batched with JAX.

Importing the package does not import JAX; the kernel modules do. Before they do, the package sets
XLA flags measured to speed the kernel up: one CPU flag per jaxlib it was measured with (see
:data:`XLA_DEFAULTS`), and one CPU device per usable core (:data:`HOST_DEVICES_FLAG`), over which
``simulate``, sweeps and ``bench`` shard their batches where the map tensors are small enough to copy
(:data:`pe_jax.simulate.SHARD_REPLICA_BUDGET`). A flag the user set in ``XLA_FLAGS`` is left as it
is; ``PE_JAX_NO_XLA_DEFAULTS=1`` keeps XLA's own defaults. It also sets glibc's malloc to reuse
freed memory (:func:`precompute.machine.keep_freed_memory`: XLA's buffers were page-faulted in afresh
on every call; ``PE_JAX_NO_MALLOC_DEFAULTS=1`` keeps glibc's defaults).
"""

import os
from importlib.metadata import PackageNotFoundError, version

from precompute.machine import keep_freed_memory as _keep_freed_memory

try:
    __version__ = version("pe-jax")
except PackageNotFoundError:  # running from a source tree that is not installed
    __version__ = "0.0.0+unknown"

#: XLA flags set by default, per jaxlib minor version they were measured on. YNN fusion off: the
#: kernel's gathers inside lax.scan otherwise go to slow library calls; measured 1.8-2.2x faster on
#: spike and zigzag4 (README, "Measured"). Unknown flags abort XLA, hence the version gate.
XLA_DEFAULTS = {"0.10": "--xla_cpu_experimental_ynn_fusion_type="}
#: One CPU device per usable core: a batch sharded over them ran faster than on one device (office58
#: on 2 cores, 4096 × 50 steps, `pe-jax bench` paired: random walk 1.5-1.6x, adversary 1.06-1.08x,
#: guarded random walk 1.04x; README, "Measured"). After the kernel's fewer gathers of 2026-12-23 the
#: random walk gains 1.06-1.2x from it: one device already uses the second core, 1.4-1.8x over one
#: pinned to a single core (README, "Scale"). It changes nothing on other platforms.
HOST_DEVICES_FLAG = "--xla_force_host_platform_device_count"


def with_host_devices(flags: str, n: int | None) -> str:
    """XLA_FLAGS ``flags`` with the CPU device count set to n (None: left to pe_jax's default), any
    count they held removed."""
    kept = [f for f in flags.split() if not f.startswith(HOST_DEVICES_FLAG + "=")]
    return " ".join(kept + ([f"{HOST_DEVICES_FLAG}={n}"] if n is not None else []))


def _set_xla_defaults() -> None:
    if os.environ.get("PE_JAX_NO_XLA_DEFAULTS"):
        return
    try:
        minor = ".".join(version("jaxlib").split(".")[:2])
    except PackageNotFoundError:
        return
    from precompute.machine import usable_cores

    cores = usable_cores()
    flags = [XLA_DEFAULTS.get(minor), f"{HOST_DEVICES_FLAG}={cores}" if cores > 1 else None]
    for flag in filter(None, flags):
        current = os.environ.get("XLA_FLAGS", "")
        if flag.split("=")[0] not in current:
            os.environ["XLA_FLAGS"] = f"{current} {flag}".strip()


_set_xla_defaults()
_keep_freed_memory()
