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
from pe_jax_cli import cache_commands, geometry_commands, run_commands, sweep, verify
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
    verify.add_parser(sub)
    cache_commands.add_parser(sub)
    return ap


#: options whose value is a list of coordinates, which may begin with a minus sign
COORDINATE_OPTIONS = ("--start", "--waypoints")


def join_negative_values(argv: list[str]) -> list[str]:
    """``--start -5.5,3,…`` → ``--start=-5.5,3,…``: argparse takes a value that starts with '-' and is
    not a plain number for an option, so coordinate lists beginning with a negative number would be
    refused unless written with '='."""
    out: list[str] = []
    i = 0
    while i < len(argv):
        a = argv[i]
        nxt = argv[i + 1] if i + 1 < len(argv) else None
        if a in COORDINATE_OPTIONS and nxt is not None and len(nxt) > 1 and nxt[0] == "-" and (nxt[1].isdigit() or nxt[1] == "."):
            out.append(f"{a}={nxt}")
            i += 2
            continue
        out.append(a)
        i += 1
    return out


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(join_negative_values(sys.argv[1:] if argv is None else list(argv)))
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
