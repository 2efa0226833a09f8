"""The design card's rules, checked: import-linter's contracts (pyproject.toml), precompute without
JAX, and one set of policy names in the kernel, the reference and the command line."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent


def test_import_contracts_kept():
    lint = shutil.which("lint-imports", path=str(Path(sys.executable).parent)) or shutil.which("lint-imports")
    assert lint, "lint-imports (import-linter, in the test extra) is not installed"
    done = subprocess.run([lint, "--config", str(ROOT / "pyproject.toml")], cwd=ROOT, capture_output=True, text=True)
    assert done.returncode == 0, done.stdout[-4000:] + done.stderr[-2000:]
    assert "0 broken" in done.stdout


@pytest.mark.parametrize("module", ["precompute", "precompute.build", "precompute.omega", "precompute.tensors",
                                    "precompute.starts", "pe_jax", "pe_jax.spec", "sims.reference", "pe_jax_cli"])
def test_module_imports_without_jax(module):
    """precompute never imports JAX; neither do the run settings, the reference or building the parser."""
    code = (f"import sys, {module}\n"
            + ("import pe_jax_cli; pe_jax_cli.build_parser()\n" if module == "pe_jax_cli" else "")
            + "print(sorted(m for m in sys.modules if m == 'jax' or m.startswith('jax.')))")
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]", out.stdout


def test_policy_names_agree():
    """The kernel's and the reference's registries and the command line's choices hold the same names."""
    import pe_jax.kernel as K
    from pe_jax_cli import build_parser
    from sims import reference as R

    assert list(K.EVADER_POLICIES) and list(K.PURSUER_POLICIES)
    assert set(K.EVADER_POLICIES) == set(R.EVADER_POLICIES)
    assert set(K.PURSUER_POLICIES) == set(R.PURSUER_POLICIES)
    sub = next(a for a in build_parser()._actions if a.dest == "command")
    for command in ("simulate", "sweep", "bench"):
        opts = {a.dest: a for a in sub.choices[command]._actions}
        assert set(opts["evader"].choices) == set(K.EVADER_POLICIES), command
        assert set(opts["pursuer"].choices) == set(K.PURSUER_POLICIES), command


def test_unknown_policy_raises():
    import numpy as np

    import pe_jax.kernel as K
    from pe_jax.spec import RunSpec
    from precompute.errors import PeJaxError

    class Sized:  # config_for reads the threat slots and the field's presence only
        max_threats = np.asarray(1)
        field_values = np.zeros((0, 0, 0))

    for bad in ({"evader": "teleport"}, {"pursuer": "oracle"}):
        with pytest.raises(PeJaxError, match="unknown (evader|pursuer) policy"):
            K.config_for(Sized(), RunSpec(vp=1.0, ve=1.0, geodesic="exact", **bad))
