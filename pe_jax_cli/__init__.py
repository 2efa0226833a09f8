"""The ``pe-jax`` command line, the top layer: it wires precompute/, pe_jax/ and sims/ together, and
nothing imports it.

Errors a user can act on (:class:`~precompute.errors.PeJaxError`) are printed on one line and exit
with status 2. JAX, matplotlib and dask are imported only by the commands that need them (see each
command module), so ``pe-jax info`` and ``--help`` start without them.
"""

from __future__ import annotations

import argparse
import sys

import pe_jax
from pe_jax_cli import geometry_commands, run_commands, sweep
from precompute.errors import PeJaxError

EXIT_USER_ERROR = 2


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(
        prog="pe-jax",
        description="Visibility-based pursuit-evasion in polygonal maps (convex partition, Ω-borders, S set).",
    )
    ap.add_argument("--version", action="version", version=f"pe-jax {pe_jax.__version__}")
    sub = ap.add_subparsers(dest="command", required=True, metavar="COMMAND")
    geometry_commands.add_parsers(sub)
    run_commands.add_parsers(sub)
    sweep.add_parser(sub)
    return ap


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except PeJaxError as e:
        print(f"pe-jax: error: {e}", file=sys.stderr)
        return EXIT_USER_ERROR
    except KeyboardInterrupt:
        print("pe-jax: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:  # e.g. `pe-jax info MAP --json | head`
        sys.stderr.close()
        return 0


if __name__ == "__main__":
    sys.exit(main())
