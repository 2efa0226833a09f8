"""pe-jax: visibility-based pursuit-evasion in polygonal maps, batched with JAX.

Importing the package does not import JAX; the kernel modules do. Before they do, the package sets
one XLA CPU flag measured to speed the kernel up on the jaxlib it was measured with (see
:data:`XLA_DEFAULTS`); set ``PE_JAX_NO_XLA_DEFAULTS=1`` to keep XLA's own defaults.
"""

import os
from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("pe-jax")
except PackageNotFoundError:  # running from a source tree that is not installed
    __version__ = "0.0.0+unknown"

#: XLA flags set by default, per jaxlib minor version they were measured on. YNN fusion off: the
#: kernel's gathers inside lax.scan otherwise go to slow library calls; measured 1.8-2.2x faster on
#: spike and zigzag4 (README, "Measured"). Unknown flags abort XLA, hence the version gate.
XLA_DEFAULTS = {"0.10": "--xla_cpu_experimental_ynn_fusion_type="}


def _set_xla_defaults() -> None:
    if os.environ.get("PE_JAX_NO_XLA_DEFAULTS"):
        return
    try:
        minor = ".".join(version("jaxlib").split(".")[:2])
    except PackageNotFoundError:
        return
    flag = XLA_DEFAULTS.get(minor)
    current = os.environ.get("XLA_FLAGS", "")
    if flag and flag.split("=")[0] not in current:
        os.environ["XLA_FLAGS"] = f"{current} {flag}".strip()


_set_xla_defaults()
