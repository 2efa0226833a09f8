"""What pe_jax's import sets up for the process: glibc's malloc options (precompute.machine)."""

import os
import subprocess
import sys

import pytest

# a program with a 64 MB output, called again and again as a field build calls its chunks: the
# minor page faults of 30 calls after 3 to warm up
FAULTS_PER_CALLS = """
import resource
import pe_jax
import jax, jax.numpy as jnp
f = jax.jit(lambda x: jnp.sin(x) * 2.0)
x = jnp.ones(1 << 24, jnp.float32)
for _ in range(3):
    f(x).block_until_ready()
before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
for _ in range(30):
    f(x).block_until_ready()
print(resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before)
"""


def _faults(**env) -> int:
    base = {k: v for k, v in os.environ.items() if k != "PE_JAX_NO_MALLOC_DEFAULTS"}
    done = subprocess.run([sys.executable, "-c", FAULTS_PER_CALLS], capture_output=True, text=True, timeout=120,
                          env={**base, **env})
    assert done.returncode == 0, done.stderr
    return int(done.stdout.split()[-1])


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="glibc's mallopt: Linux only")
def test_freed_memory_is_reused_not_faulted_in_again():
    """With glibc's defaults every call maps its 64 MB buffer afresh and faults it in, 4 kB at a time
    (16,384 faults a call, measured); pe_jax's options keep the freed block for the next call (16,384
    to 49,152 in all, measured: the heap grew once to three times)."""
    kept, default = _faults(), _faults(PE_JAX_NO_MALLOC_DEFAULTS="1")
    assert default > 15 * 16_384  # what the options are for
    assert kept < default / 3
