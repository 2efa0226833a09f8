"""Test configuration: the tests' own cache, the x64 marker, the fixtures, hypothesis profiles.

- XLA's compiled programs are cached on disk in ``.pytest_cache/xla`` (``JAX_COMPILATION_CACHE_DIR``
  overrides it), for every worker and subprocess of the run and for the next run. They are compiled
  with less of LLVM's optimisation (``PE_JAX_TEST_XLA_OPT=1``: as users compile them), below.
- Built tensors are cached on disk (pe_jax.simulate.cached_tensors): the tests always use a cache
  folder of their own (one per run, shared by the workers), whatever ``PE_JAX_CACHE`` says, so they
  never write into a user's cache.
- ``@pytest.mark.x64`` (or ``pytestmark = pytest.mark.x64`` in a module) runs a test with JAX's x64
  enabled, for that test alone (``jax.enable_x64``); every other test runs float32, as users do.
- Fixtures: ``geometry`` (name → MapGeometry, built once per session) and ``expected`` (name → the
  fixture's independent expected counts).
- Hypothesis profiles: ``ci`` (the default): 60 examples per property test, no deadline (geometry
  builds vary in time), derandomized so that CI runs the same examples every time; ``slow``: used by
  the ``@pytest.mark.slow`` variants (``pytest -m slow``); select it for every hypothesis test with
  ``HYPOTHESIS_PROFILE=slow``.
"""

import os
import tempfile
from pathlib import Path

import pytest
from hypothesis import HealthCheck, settings

# The tests' own cache folder, made once by the xdist controller and inherited by its workers and the
# subprocesses: each map's tensors are built once a run, not once a worker (writes are atomic)
if "PE_JAX_TEST_CACHE" not in os.environ:
    os.environ["PE_JAX_TEST_CACHE"] = tempfile.mkdtemp(prefix="pe-jax-test-cache-")
os.environ["PE_JAX_CACHE"] = os.environ["PE_JAX_TEST_CACHE"]
# XLA's compiled programs on disk, shared by the xdist workers and the CLI subprocesses (they inherit
# the environment): measured, a cold suite 509 → 467 s (programs compiled twice within a run), a warm
# one 225 s. Compilation is more than half of the suite. Set before anything imports JAX.
os.environ.setdefault("JAX_COMPILATION_CACHE_DIR", str(Path(__file__).resolve().parents[1] / ".pytest_cache" / "xla"))
os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0.2")
os.environ.setdefault("JAX_COMPILATION_CACHE_MAX_SIZE", str(2 * 2**30))  # least recently used evicted
# XLA's HLO passes as users get them, the code generation cheaper (tests/xla_flags.py): LLVM's
# optimisation off cut a kernel's compile (adversary × S set, zigzag4, float64:
# benchmarks/compile_costs.py) from 11.4 to 7.6 s; with the MLIR fusion emitters off as well, from
# 10.4 to 4.9 s on a later day. But code at -O0 ran 5× slower, so the suite now compiles at -O1. The
# tests that run long programs (field builds) run them on smaller grids. PE_JAX_TEST_XLA_OPT=1
# compiles as users do (tests/test_sharding.py and tests/test_visibility.py then expect the bits
# that the cheaper code generation rounds alike).
import pe_jax  # noqa: E402 (imports no JAX; sets its XLA defaults, which the lines below amend)
import xla_flags  # noqa: E402

if os.environ.get("PE_JAX_TEST_XLA_OPT") != "1":
    from importlib.metadata import version

    _more = xla_flags.BY_JAXLIB.get(".".join(version("jaxlib").split(".")[:2]), "")
    os.environ["XLA_FLAGS"] = " ".join([os.environ.get("XLA_FLAGS", ""), xla_flags.LLVM_O1, _more]).strip()
# one CPU device (pe_jax makes one per core): the two xdist workers already keep both cores busy
os.environ["XLA_FLAGS"] = pe_jax.with_host_devices(os.environ.get("XLA_FLAGS", ""), 1)

import helpers  # noqa: E402 (after the cache folder is set)


def _x64(marked: bool):
    if not marked:
        yield
        return
    import jax  # only tests that ask for x64 need JAX here

    with jax.enable_x64(True):
        yield


@pytest.fixture(scope="module", autouse=True)
def _x64_module(request):
    """x64 for a whole module marked x64 (its module-scoped fixtures too)."""
    yield from _x64(request.node.get_closest_marker("x64") is not None)


@pytest.fixture(autouse=True)
def _x64_test(request, _x64_module):
    """x64 for a test marked x64 (nested in its module's when both are: the same setting)."""
    yield from _x64(request.node.get_closest_marker("x64") is not None)


@pytest.fixture(scope="session")
def geometry():
    """name → the bundled map's MapGeometry (built once per session)."""
    return helpers.geometry


@pytest.fixture(scope="session")
def expected():
    """name → the fixture's independent expected results (tests/data/expected)."""
    return helpers.expected


settings.register_profile(
    "ci",
    max_examples=60,
    deadline=None,
    derandomize=True,
    print_blob=True,
    suppress_health_check=[HealthCheck.too_slow],
)
settings.register_profile(
    "slow",
    max_examples=1000,
    deadline=None,
    print_blob=True,
    suppress_health_check=[HealthCheck.too_slow],
)
settings.register_profile("dev", max_examples=10, deadline=None)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "ci"))
