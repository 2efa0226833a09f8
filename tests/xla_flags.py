"""The XLA flags the suite compiles with (set by conftest.py) and what they change, in one place.

LLVM at -O1 and, on the jaxlib it was measured on, XLA's MLIR fusion emitters off: compilation
and the programs' run time are most of the suite (README, "Tests" under Measured). At -O0 a kernel
compiled about 1 s faster but its code ran 5× slower; the cold suite took 1,037 worker-seconds at
-O1 against 1,105 at -O0 (one pair of runs). The agreement tests' short runs still compile their
rollout at -O0 (tests/kernel_helpers.simulate_short_run). ``PE_JAX_TEST_XLA_OPT=1`` compiles as
users do. Either way the suite runs on one CPU device (conftest.py, with
``pe_jax.with_host_devices``; pe_jax would make one per core): its two xdist workers already keep both cores busy, and tests/test_sharding.py runs the
sharded path on two. The suite's subprocesses inherit the flags.
"""

import os

LLVM_O1 = "--xla_backend_optimization_level=1"
NO_FUSION_EMITTERS = "--xla_cpu_use_fusion_emitters=false"
#: jaxlib minor version → the extra flags measured on it (an unknown flag aborts XLA)
BY_JAXLIB = {"0.10": NO_FUSION_EMITTERS}


def compiled_with(flag: str) -> bool:
    """Whether this process's XLA_FLAGS hold ``flag`` (set by the suite, or by the user)."""
    return flag in os.environ.get("XLA_FLAGS", "").split()
