"""``python -m pe_jax_cli``: the same as the ``pe-jax`` command."""

import sys

from pe_jax_cli import main

sys.exit(main())
