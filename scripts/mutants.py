"""Mutation checks: does a test fail when the code it guards is broken on purpose?

Each mutant copies the project (without .venv, .git and caches) to a temporary folder, replaces one
piece of source text and runs the named tests there against the copy (``PYTHONPATH``). A mutant is
*killed* when the tests fail. The numbers the README and the closing notes quote come from this.

    .venv/bin/python scripts/mutants.py                 # every mutant (≈ 15 minutes on 2 cores)
    .venv/bin/python scripts/mutants.py s_set_no_tie    # one

Exit status 1 if some mutant survives.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
AGREEMENT = ["tests/test_agreement.py"]
ADVERSARY = ["tests/test_adversary.py"]
REF = "sims/reference.py"
ADV = "def _evade_adversary("  # the adversary's method in the reference: its mutants are scoped to it

#: name → (file, function whose body holds the text or None, text, replacement, pytest arguments)
MUTANTS = {
    "s_set_no_tie": ("pe_jax/kernel.py", None, "k = _lowest_within(-score, tol)", "k = jnp.argmax(score)",
                     AGREEMENT + ["-k", "random_walk and s_set"]),
    "nan_slack": ("pe_jax/kernel.py", None,
                  "acc = jnp.where(active[:, j : j + 1], jnp.minimum(acc, bound[:, j : j + 1] - d_omega[None, :, j]), acc)",
                  "acc = jnp.minimum(acc, jnp.where(active[:, j : j + 1], bound[:, j : j + 1], jnp.inf)"
                  " - d_omega[None, :, j])", AGREEMENT + ["-k", "shortest_escape"]),
    "argmax": (REF, ADV, "o = lowest_within(reply, self.tol)", "o = lowest_within(-reply, self.tol)", ADVERSARY),
    "no_option_tol": (REF, ADV, "o = lowest_within(reply, self.tol)", "o = int(np.argmin(reply))", ADVERSARY),
    "second_best": (REF, ADV, "o = lowest_within(reply, self.tol)", "o = int(np.argsort(reply, kind='stable')[1])",
                    ADVERSARY),
    "dash_no_time_tol": (REF, ADV, "times[j][2] < times[j][3] - self.time_tol", "times[j][2] < times[j][3]",
                         ADVERSARY),
    "dash_on_tie": (REF, ADV, "times[j][2] < times[j][3] - self.time_tol",
                    "times[j][2] <= times[j][3] + self.time_tol", ADVERSARY),
    "urgent_no_tol": (REF, None, "return lowest_within(gap, self.time_tol)", "return int(np.argmin(gap))", ADVERSARY),
    "dash_first_threat": (REF, ADV, "v, d, _, _ = times[j]", "j = 0; v, d, _, _ = times[j]", ADVERSARY),
    "admissible_from_E": (REF, None, "adm[v] = self.admissible(Eo, v)", "adm[v] = self.admissible(options[0], v)",
                          ADVERSARY),
    "no_region_ok": (REF, None, "ok = np.array([self._adjacent(rc, re) for rc in reg_c])",
                     "ok = np.ones(len(reg_c), dtype=bool)", ADVERSARY),
    "no_ratio": (REF, None, "dE_all[o, v] * self.ratio - om[:, k]", "dE_all[o, v] - om[:, k]", ADVERSARY),
    "no_dash_options": (REF, ADV, "opts.extend(self.dash(E, v, d, L) for v, d, _, _ in times)", "pass", ADVERSARY),
    "no_backoff": (REF, ADV, "m, _ = self._move_lengths(self._free_lengths(E, self._evader_headings, L), L)",
                   "m = self._free_lengths(E, self._evader_headings, L)", ADVERSARY),
    "min_not_max_reply": (REF, None, "out[o] = np.where(ok, slack, -np.inf).max()",
                          "out[o] = np.where(ok, slack, np.inf).min()", ADVERSARY),
}


def mutate(text: str, scope: str | None, old: str, new: str) -> str:
    """``text`` with the one ``old`` (inside function ``scope`` if given) replaced by ``new``."""
    start = text.index(scope) if scope else 0
    end = text.find("\n    def ", start + 1) if scope else len(text)
    end = len(text) if end < 0 else end
    body = text[start:end]
    if body.count(old) != 1:
        raise SystemExit(f"the text to mutate occurs {body.count(old)} times, not once: {old!r}")
    return text[:start] + body.replace(old, new) + text[end:]


def run(name: str) -> bool:
    """True if the mutant is killed (its tests fail)."""
    path, scope, old, new, tests = MUTANTS[name]
    with tempfile.TemporaryDirectory(prefix=f"pe-jax-mutant-{name}-") as tmp:
        copy = Path(tmp) / "tree"
        shutil.copytree(ROOT, copy, ignore=shutil.ignore_patterns(".venv", ".git", "__pycache__", ".pytest_cache",
                                                                  "*.egg-info", "out", ".hypothesis"))
        target = copy / path
        target.write_text(mutate(target.read_text(), scope, old, new))
        env = {**os.environ, "PYTHONPATH": str(copy)}
        done = subprocess.run([sys.executable, "-m", "pytest", "-q", "-x", "-p", "no:cacheprovider", *tests],
                              cwd=copy, env=env, capture_output=True, text=True)
        last = (done.stdout.strip().splitlines() or [""])[-1]
        print(f"{name:20s} {'killed' if done.returncode else 'SURVIVED'}: {last}", flush=True)
        return done.returncode != 0


def main(argv: list[str]) -> int:
    names = argv or list(MUTANTS)
    unknown = [n for n in names if n not in MUTANTS]
    if unknown:
        print(f"unknown mutants {unknown}; known: {', '.join(MUTANTS)}", file=sys.stderr)
        return 2
    survived = [n for n in names if not run(n)]
    print(f"{len(names) - len(survived)} of {len(names)} mutants killed" + (f"; survived: {survived}" if survived else ""))
    return 1 if survived else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
