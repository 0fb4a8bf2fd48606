"""Golden float64 states: every scene after 300 steps, against states saved from main before the
pair-layer redesign (issue #11: "nothing moved in the physics"). A refactoring that only moves
code reproduces every leaf of the state (positions, velocities, densities, the rates the leapfrog
carries, stresses, plastic strains, DEM and rigid-body states) to 1e-12 of the leaf's largest value.

The data in tests/data/golden/ were written by ``python tests/test_golden.py --write`` on the
commit named in each file's ``commit`` entry. Intended physics changes re-record them (say so in
the commit message). Each case compiles its own scene, so all but three are ``slow``; the
redesign runs them with ``pytest -m slow tests/test_golden.py``.
"""
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from jaxsph.state import ADDED_LEAVES

DATA = Path(__file__).parent / "data" / "golden"
STEPS = 300
RTOL = 1e-12
# Leaves that amplify round-off beyond RTOL in 300 steps, whatever the code: measured on the golden
# commit's own code by scaling the initial velocities by (1 + 2.2e-16) (one ulp) and comparing the
# two runs after 300 steps. In the oscillating plate the rates then differ by 1.9e-11 (acceleration),
# 2.5e-11 (density rate), 5.7e-12 (stress rate) and the stress by 1.1e-12 of their largest values
# (positions by 6e-16), so any reordering of a float sum moves them that much. These leaves are
# held to 5x their one-ulp sensitivity; every other leaf keeps RTOL.
_PLATE_ONE_ULP = {"acceleration": 1.9e-11, "density_rate": 2.5e-11, "solid/stress_rate": 5.7e-12,
                  "solid/stress": 1.1e-12}
ROUND_OFF_AMPLIFIED = {("oscillating_plate", leaf): 5 * v for leaf, v in _PLATE_ONE_ULP.items()}

_IMPACT = dict(width=1.44e-3, height=0.72e-3, dtype="float64")


def _scene(name, **kw):
    def build():
        from jaxsph import scenes

        return scenes.build(name, **kw)

    return build


def _water_on_slab():
    from test_fluid_solid import water_on_slab

    return water_on_slab()


CASES = {
    "hydrostatic": _scene("hydrostatic", dx=0.1, dtype="float64"),
    "dam_break": _scene("dam_break", dx=0.1, h_factor=1.25, alpha=0.05, dtype="float64"),
    "sedimentation": _scene("sedimentation", dx=4.0e-3, dtype="float64"),
    "abrasive_impact_dem": _scene("abrasive_impact", **_IMPACT),
    "abrasive_impact_rigid": _scene("abrasive_impact", abrasive="rigid", **_IMPACT),
    "colliding_rings": _scene("colliding_rings", dx=2.5e-3, dtype="float64"),
    "oscillating_plate": _scene("oscillating_plate", dtype="float64"),
    "water_on_slab": _water_on_slab,
}
FAST = {"dam_break", "oscillating_plate", "colliding_rings"}  # each ~6 s; their validations are slow


def final_state(case):
    """Every leaf of the state after STEPS steps of ``case`` (numpy, by field path)."""
    from jaxsph import integrate
    from jaxsph.state import to_arrays

    cfg, params, state = CASES[case]()
    state, nbrs = integrate.prepare(cfg, params, state)
    state, _, _ = integrate.rollout(cfg, params, state, nbrs, 1, STEPS)
    assert int(state.error) == 0, case
    return to_arrays(state)


@pytest.mark.parametrize("case", [c if c in FAST else pytest.param(c, marks=pytest.mark.slow) for c in CASES])
def test_state_after_300_steps_matches_the_golden_state(case):
    golden = dict(np.load(DATA / f"{case}.npz"))
    commit = str(golden.pop("commit"))
    got = final_state(case)
    # a leaf added to the state after the golden was written (state.ADDED_LEAVES: new bookkeeping,
    # e.g. solid/external_work) is not in it; every leaf it has must still match
    for name in ADDED_LEAVES:
        if name not in golden:
            got.pop(name, None)
    assert set(got) == set(golden), (case, sorted(set(got) ^ set(golden)))
    for name, want in golden.items():
        assert got[name].shape == want.shape and got[name].dtype == want.dtype, (case, name)
        scale = np.abs(want).max(initial=0.0)
        err = np.abs(got[name] - want).max(initial=0.0)
        rtol = ROUND_OFF_AMPLIFIED.get((case, name), RTOL)
        assert err <= rtol * scale, f"{case} {name}: max |diff| {err:.3g} > {rtol} x {scale:.3g} (golden from {commit})"


if __name__ == "__main__" and "--write" in sys.argv:
    import jax

    jax.config.update("jax_enable_x64", True)
    sys.path.insert(0, str(Path(__file__).parent))
    DATA.mkdir(parents=True, exist_ok=True)
    commit = subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True,
                            cwd=Path(__file__).parent).stdout.strip()
    for case in [a for a in sys.argv[1:] if a in CASES] or CASES:
        np.savez_compressed(DATA / f"{case}.npz", commit=np.asarray(commit), **final_state(case))
        print(f"wrote {DATA / case}.npz ({commit})")
