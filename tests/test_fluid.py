"""Fluid physics against conservation laws and the hydrostatic rest state.

References: exact mass conservation (particle masses are constants of the scheme); linear
momentum conservation (eq. 7's pressure, Monaghan artificial viscosity, Lo & Shao and Morris
laminar terms are all antisymmetric in a pair, so with no walls and no gravity Σ m v is constant
to round-off); the still tank's velocities decay to ≪ sqrt(g H) (shared/reference/README.md).
"""
import math

import jax.numpy as jnp
import numpy as np
import pytest

from jaxsph import diagnostics, integrate, neighbors
from jaxsph import params as P
from jaxsph.config import FluidModel, Physics, SceneConfig
from jaxsph.state import make_state

from conftest import jittered_block

# ---- (a) mass and finiteness after a short dam break -----------------------------------


def test_dam_break_mass_conserved_and_finite(dam_break_runs):
    """After 200 steps of the dx = 0.1 dam break (conftest's dam_break_runs, float64): Σ m is
    bit-for-bit unchanged, every density is finite and near ρ0 (weakly compressible: |ρ/ρ0 - 1| of
    order Mach² ~ 1 %; 5 % allowed), no error bit is set."""
    ample, initial = dam_break_runs["ample"], dam_break_runs["state0"]
    state = ample.state
    assert float(diagnostics.total_mass(state)) == float(diagnostics.total_mass(initial))
    np.testing.assert_array_equal(np.asarray(state.mass), np.asarray(initial.mass))
    rho = np.asarray(state.density)
    assert np.all(np.isfinite(rho)) and np.all(np.isfinite(np.asarray(state.position)))
    assert np.max(np.abs(rho / 1000.0 - 1.0)) < 0.05
    assert int(state.error) == 0
    assert np.all(np.isfinite(ample.frames["density"]))


# ---- (b) momentum in a wall-free block ----------------------------------------------------

def save_momentum(params, state):
    return {"momentum": diagnostics.linear_momentum(state)}


@pytest.mark.parametrize("viscosity", ["lo_shao", "morris"])
def test_momentum_conserved_without_walls(viscosity):
    """Wall-free, gravity-free block of 256 particles (jittered lattice, random velocities of
    0.2 m/s and a random ±0.2 % density field) with Tait EOS, artificial viscosity (α = β = 0.1),
    laminar viscosity and Molteni δ-diffusion, 200 steps: |Σ m v(t) - Σ m v(0)| / Σ m |v| < 1e-12."""
    rng = np.random.default_rng(42)
    pos = jittered_block()
    n, dx, rho0 = len(pos), 0.05, 1000.0
    physics = Physics(fluid=FluidModel(eos="tait", viscosity=viscosity, artificial_viscosity=True,
                                       density_diffusion="molteni"), walls=None, gravity=False)
    cfg = SceneConfig(name="free_block", n_fluid=n, n_wall=0, dx=dx, h=0.06, box=(1.5, 1.5), physics=physics,
                      dtype="float64")
    f64 = "float64"
    params = P.Params(fluid=P.fluid_params(P.eos_params("tait", rho0=rho0, c0=10.0, dtype=f64), mu=0.5, alpha=0.1,
                                           beta=0.1, delta=0.1, dtype=f64),
                      gravity=jnp.zeros(2, f64), dt=jnp.asarray(1.0, f64))
    params = params._replace(dt=jnp.asarray(integrate.stable_dt(cfg, params, v_max=1.0), f64))
    velocity = rng.normal(0.0, 0.2, (n, 2))
    density = rho0 * (1.0 + rng.uniform(-2e-3, 2e-3, n))
    state = make_state(pos, velocity, density, rho0 * dx * dx, f64)
    state, nbrs = integrate.prepare(cfg, params, state)  # the default K; overflow is asserted against
    p0 = np.asarray(diagnostics.linear_momentum(state))
    abs0 = float(jnp.sum(state.mass * jnp.linalg.norm(state.velocity, axis=1)))

    final, nbrs, frames = integrate.rollout(cfg, params, state, nbrs, 4, 50, save_momentum)
    assert int(final.error) == 0 and not bool(neighbors.overflowed(nbrs))
    assert int(final.step) == 200
    drift = np.max(np.linalg.norm(np.asarray(frames["momentum"]) - p0, axis=1)) / abs0
    assert drift < 1e-12
    # the run did something: velocities changed by far more than the tolerance
    assert np.max(np.abs(np.asarray(final.velocity) - velocity)) > 1e-3
    assert np.linalg.norm(p0) > 1e-3 * abs0  # a non-trivial total momentum to conserve


# ---- (c) the still tank comes to rest -----------------------------------------------------

def test_hydrostatic_kinetic_energy_decays(hydrostatic_rollouts):
    """Hydrostatic tank (dx = 0.1 m, H = 0.5 m) started from the hydrostatic density: the start-up
    transient's kinetic energy decays (last frame < first frame, by more than 10x over 600 steps) and
    the velocities stay ≪ sqrt(g H) = 2.2 m/s (max |v| < 10 % of it throughout, < 1 % at the end)."""
    cfg, params, frames, _, _ = hydrostatic_rollouts
    ke = np.asarray(frames["kinetic_energy"])
    v_max = np.asarray(frames["v_max"])
    scale = math.sqrt(9.81 * cfg.extra("H"))
    assert ke[-1] < ke[0]
    assert ke[-1] < 0.1 * ke[0]
    assert ke[0] > 0  # there was a transient to decay
    assert v_max.max() < 0.1 * scale
    assert v_max[-1] < 0.01 * scale
    assert np.all(np.isfinite(np.asarray(frames["density"])))
