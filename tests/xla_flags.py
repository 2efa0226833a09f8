"""The XLA flags the suite compiles with (set by conftest.py) and what they change, in one place.

LLVM's optimisation off and, on the jaxlib it was measured on, XLA's MLIR fusion emitters off:
compilation is most of the suite (README, "Tests" under Measured). ``PE_JAX_TEST_XLA_OPT=1``
compiles as users do. The suite's subprocesses inherit the flags.
"""

import os

LLVM_O0 = "--xla_backend_optimization_level=0"
NO_FUSION_EMITTERS = "--xla_cpu_use_fusion_emitters=false"
#: jaxlib minor version → the extra flags measured on it (an unknown flag aborts XLA)
BY_JAXLIB = {"0.10": NO_FUSION_EMITTERS}


def compiled_with(flag: str) -> bool:
    """Whether this process's XLA_FLAGS hold ``flag`` (set by the suite, or by the user)."""
    return flag in os.environ.get("XLA_FLAGS", "").split()
