"""What a sweep covers, and how its points are named: the Vp/Ve ratios (:func:`parse_ratios`,
:func:`normalise_ratios`), the (evader, pursuer) pairs (:func:`check_pairs`), a point's key in the
manifest (:func:`point_key`) and its table's path (:func:`table_path`), and the map it runs on
(:func:`load_geometry`).

The pair check reads the kernel's policy registries, and so imports the kernel (JAX) when it is
called, not when this module is imported: the command line builds its parser without JAX.
"""

from __future__ import annotations

import math
import sys
from collections.abc import Iterable, Sequence

import numpy as np

from precompute.build import MapGeometry, cached_geometry
from precompute.errors import PeJaxError
from precompute.mapio import MapSpec
from sims.maps import resolve_map

MAX_POINTS = 10_000  # ratios in one --ratios range; more is almost certainly a typo in STEP


# ----------------------------------------------------------------------------------------------
# ratios


def _ratio_error(text: str, why: str) -> PeJaxError:
    return PeJaxError(f"--ratios '{text}': {why} (give START:STOP:STEP, e.g. 1.0:2.0:0.05, or a comma list, "
                      "e.g. 1,1.5,2.5)")


def _number(text: str, item: str) -> float:
    try:
        x = float(item)
    except ValueError:
        raise _ratio_error(text, f"'{item.strip()}' is not a number") from None
    if not math.isfinite(x):
        raise _ratio_error(text, f"'{item.strip()}' is not a finite number")
    return x


def parse_ratios(text: str) -> list[float]:
    """``START:STOP:STEP`` (STOP included within rounding) or a comma list → sorted Vp/Ve ratios.

    Values are rounded to 10 decimals, so ``1:2:0.1`` gives 1.1, not 1.1000000000000001."""
    s = text.strip()
    if not s:
        raise _ratio_error(text, "empty")
    if ":" in s:
        if "," in s:
            raise _ratio_error(text, "mixes a range and a list")
        parts = s.split(":")
        if len(parts) != 3:
            raise _ratio_error(text, f"a range has three parts START:STOP:STEP, got {len(parts)}")
        start, stop, step = (_number(text, p) for p in parts)
        if step <= 0:
            raise _ratio_error(text, f"STEP must be positive, got {step:g}")
        if stop < start:
            raise _ratio_error(text, f"STOP {stop:g} is below START {start:g}")
        count = math.floor((stop - start) / step + 1e-9) + 1
        if count > MAX_POINTS:
            raise _ratio_error(text, f"{count} ratios (at most {MAX_POINTS}); is STEP right?")
        values = [start + i * step for i in range(count)]
    else:
        items = s.split(",")
        if any(not item.strip() for item in items):
            raise _ratio_error(text, "an empty item in the list")
        values = [_number(text, item) for item in items]
    return normalise_ratios(values, text)


def normalise_ratios(values: Iterable[float], text: str | None = None) -> list[float]:
    """Round to 10 decimals, check each is positive and finite and none repeats, sort."""
    values = list(values)
    label = text if text is not None else ",".join(str(v) for v in values)
    out = []
    for v in values:
        try:
            x = float(v)
        except (TypeError, ValueError):
            raise _ratio_error(label, f"{v!r} is not a number") from None
        if not math.isfinite(x) or x <= 0:
            raise _ratio_error(label, f"every ratio must be a positive finite number, got {x:g}")
        out.append(round(x, 10))
    if not out:
        raise _ratio_error(label, "no ratios")
    seen: set[float] = set()
    for x in out:
        if x in seen:
            raise _ratio_error(label, f"{x!r} appears twice")
        seen.add(x)
    return sorted(out)


def ratio_key(r: float) -> str:
    """The ratio as it names points and folders: the shortest repr of the rounded float ('1.05')."""
    return repr(round(float(r), 10))


def spread(values: Sequence[float], k: int) -> list[float]:
    """Up to k values spread evenly over ``values`` (first and last included)."""
    if len(values) <= k:
        return list(values)
    idx = sorted({int(round(i)) for i in np.linspace(0, len(values) - 1, k)})
    return [values[i] for i in idx]


# ----------------------------------------------------------------------------------------------
# pairs and points


def check_pairs(pairs: Sequence) -> list[tuple[str, str]]:
    """The (evader, pursuer) pairs, each name checked against the kernel's registries, repeats dropped."""
    from pe_jax.kernel import EVADER_POLICIES, PURSUER_POLICIES

    out: list[tuple[str, str]] = []
    for p in pairs:
        if isinstance(p, str) or len(p) != 2:
            raise PeJaxError(f"a policy pair is (evader, pursuer), got {p!r}")
        e, q = str(p[0]), str(p[1])
        if e not in EVADER_POLICIES:
            raise PeJaxError(f"unknown evader '{e}' (known: {', '.join(EVADER_POLICIES)})")
        if q not in PURSUER_POLICIES:
            raise PeJaxError(f"unknown pursuer '{q}' (known: {', '.join(PURSUER_POLICIES)})")
        if (e, q) not in out:
            out.append((e, q))
    if not out:
        raise PeJaxError("a sweep needs at least one (evader, pursuer) pair")
    return out


def point_key(r: float, evader: str, pursuer: str) -> str:
    return f"{ratio_key(r)}|{evader}|{pursuer}"


def table_path(r: float, evader: str, pursuer: str) -> str:
    """Per-trajectory table of a point, relative to the sweep directory."""
    return f"runs/ratio={ratio_key(r)}/{evader}-vs-{pursuer}.parquet"


# ----------------------------------------------------------------------------------------------
# the map


def load_geometry(map_ref, progress_cb=None) -> MapGeometry:
    """A MapGeometry from a path or bundled-map name, a MapSpec or a MapGeometry."""
    if isinstance(map_ref, MapGeometry):
        return map_ref
    spec = map_ref if isinstance(map_ref, MapSpec) else resolve_map(str(map_ref))
    for w in spec.warnings:
        print(f"pe-jax: warning: {w}", file=sys.stderr)
    return cached_geometry(spec, on_stage=progress_cb)
