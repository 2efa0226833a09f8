"""Hypothesis settings profiles.

``ci`` (the default): 60 examples per property test, no deadline (geometry builds vary in time),
derandomized so that CI runs the same examples every time (the ``slow`` profile explores).
``slow``: used by the ``@pytest.mark.slow`` variants of the property tests (``pytest -m slow``);
select it for every hypothesis test with ``HYPOTHESIS_PROFILE=slow``.
"""

import os
import tempfile

# built tensors are cached on disk (pe_jax.simulate.cached_tensors): keep the tests' cache apart
os.environ.setdefault("PE_JAX_CACHE", tempfile.mkdtemp(prefix="pe-jax-test-cache-"))

from hypothesis import HealthCheck, settings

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
