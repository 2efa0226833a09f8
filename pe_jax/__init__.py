"""pe-jax: visibility-based pursuit-evasion in polygonal maps, batched with JAX.

Importing the package does not import JAX; the kernel modules do.
"""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("pe-jax")
except PackageNotFoundError:  # running from a source tree that is not installed
    __version__ = "0.0.0+unknown"
