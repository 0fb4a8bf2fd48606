"""The tank scenes' builds, bit for bit: hydrostatic, dam_break and sedimentation (which share
scenes/_tank.py) at their defaults and the golden cases' overrides give the (cfg, params, state)
whose SHA-256 digests tests/data/tank_builds.json holds (repr of the cfg; path, dtype, shape and
bytes of every params leaf and state array).

The digests were written by ``python tests/test_tank_builds.py --write`` before the sedimentation
tank moved into the shared builder, and match after it. A change that is meant to move a build
(or a jax / numpy upgrade that moves its round-off) re-records them; say so in the commit message.
"""
import hashlib
import json
import sys
from pathlib import Path

import pytest

DATA = Path(__file__).parent / "data" / "tank_builds.json"
CASES = {
    "hydrostatic": ("hydrostatic", {}),
    "hydrostatic_golden": ("hydrostatic", dict(dx=0.1, dtype="float64")),
    "dam_break": ("dam_break", {}),
    "dam_break_golden": ("dam_break", dict(dx=0.1, h_factor=1.25, alpha=0.05, dtype="float64")),
    "sedimentation": ("sedimentation", {}),
    "sedimentation_golden": ("sedimentation", dict(dx=4.0e-3, dtype="float64")),
    "sedimentation_physical": ("sedimentation", dict(dx=4.0e-3, sound="physical", hc_factor=4.0, dtype="float64")),
}


def digest(case):
    import jax
    import numpy as np

    from jaxsph import scenes
    from jaxsph.state import to_arrays

    name, kw = CASES[case]
    cfg, params, state = scenes.build(name, **kw)
    h = hashlib.sha256(repr(cfg).encode())
    leaves = [(jax.tree_util.keystr(p), v) for p, v in jax.tree_util.tree_leaves_with_path(params)]
    leaves += sorted(to_arrays(state).items())
    for path, v in leaves:
        v = np.ascontiguousarray(np.asarray(v))
        h.update(f"{path}|{v.dtype}|{v.shape}|".encode())
        h.update(v.tobytes())
    return h.hexdigest()


@pytest.mark.parametrize("case", sorted(CASES))
def test_build_is_bit_identical(case):
    assert digest(case) == json.loads(DATA.read_text())[case]


if __name__ == "__main__":
    if sys.argv[1:] != ["--write"]:
        sys.exit("usage: python tests/test_tank_builds.py --write")
    import jax

    jax.config.update("jax_enable_x64", True)  # as tests/conftest.py
    DATA.write_text(json.dumps({c: digest(c) for c in sorted(CASES)}, indent=1) + "\n")
