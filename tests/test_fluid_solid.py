"""Fluid–solid SPH pairs (physics.make_interface_rhs), float64.

References: Newton's third law — the pair bracket is the same in both directions, so the total
force Σ m_a dv_a/dt over a wall-free fluid + solid system vanishes to round-off at any state, and
total momentum is conserved to round-off along a run; traction continuity at rest — a still
water layer on an elastic slab loads the slab's surface with its hydrostatic pressure ρ g H.
"""
import numpy as np
import pytest

from jaxsph import integrate, neighbors
from jaxsph import params as P
from jaxsph.config import FluidModel, Physics, SceneConfig, SolidModel
from jaxsph.physics import make_rhs
from jaxsph.scenes._geometry import lattice
from jaxsph.state import make_solid_state, make_state

DX = 0.01  # [m]


def water_on_block(speed=0.5, gravity=False, seed=0):
    """A 20 × 10 water block (low-Mach linear EOS, c0 = 20 m/s) moving at ``speed`` towards a
    20 × 8 elastic block (E = 2 MPa, ν = 0.3, ρ = 1200 kg/m³) just below it; no walls, no supports."""
    rng = np.random.default_rng(seed)
    solid_pos = lattice(0.1, 0.1, 20, 8, DX)
    fluid_pos = lattice(0.1, 0.1 + 8 * DX, 20, 10, DX)
    cfg = SceneConfig(name="fluid_solid", n_fluid=len(fluid_pos), n_wall=0, n_solid=len(solid_pos), dx=DX,
                      h=1.3 * DX, box=(0.5, 0.5), dtype="float64",
                      physics=Physics(fluid=FluidModel(eos="linear", viscosity=None), walls=None, gravity=gravity,
                                      solid=SolidModel(eos="linear", artificial_stress=True)))
    fp = P.fluid_params(P.eos_params("linear", rho0=1000.0, c0=20.0, dtype="float64"), alpha=0.1, dtype="float64")
    sp = P.elastic_solid_params(E=2.0e6, nu=0.3, rho0=1200.0, alpha=0.5, beta=0.5, dtype="float64")
    params = P.Params(fluid=fp, gravity=np.array([0.0, -9.81 if gravity else 0.0]), dt=np.asarray(1.0), solid=sp)
    pos = np.concatenate([fluid_pos, solid_pos])
    vel = np.zeros_like(pos)
    vel[:len(fluid_pos), 1] = -speed
    vel += 0.05 * speed * rng.standard_normal(vel.shape)
    rho = np.concatenate([np.full(len(fluid_pos), 1000.0), np.full(len(solid_pos), 1200.0)])
    rho *= 1.0 + 1e-3 * rng.standard_normal(rho.shape)
    mass = np.concatenate([np.full(len(fluid_pos), 1000.0 * DX * DX), np.full(len(solid_pos), 1200.0 * DX * DX)])
    stress = 1.0e3 * rng.standard_normal((len(solid_pos), 4))
    state = make_state(pos, vel, rho, mass, dtype="float64", solid=make_solid_state(len(solid_pos), "float64", stress))
    dt = integrate.stable_dt(cfg, params, v_max=speed, state=state)
    return cfg, params._replace(dt=np.asarray(dt)), state


def test_interface_forces_balance():
    cfg, params, state = water_on_block()
    nbrs = neighbors.allocate(cfg, state)
    rates = make_rhs(cfg)(params, state, nbrs)
    force = np.asarray(state.mass)[:, None] * np.asarray(rates.acceleration)
    nf = cfg.n_fluid
    on_fluid, on_solid = force[:nf].sum(0), force[nf:].sum(0)
    # the fluid and the solid push on each other (not zero) ...
    assert np.abs(on_fluid).max() > 1e-3
    # ... equally and oppositely (each side's own pairs cancel within the side)
    assert np.abs(on_fluid + on_solid).max() <= 1e-12 * np.abs(force).sum()


@pytest.fixture(scope="module")
def impact_run():
    cfg, params, state = water_on_block(speed=0.5)
    res = integrate.run(cfg, params, state, n_frames=4, steps_per_frame=50, progress=False)
    return cfg, params, state, res


def test_momentum_is_conserved_through_the_impact(impact_run):
    cfg, params, state, res = impact_run
    m = np.asarray(state.mass)[:, None]
    p0 = (m * np.asarray(state.velocity)).sum(0)
    p_frames = (m[None] * res.frames["velocity"]).sum(1)
    nf = cfg.n_fluid
    # the water has hit the block and the solid has taken up momentum
    p_solid = (m[nf:] * res.frames["velocity"][-1][nf:]).sum(0)
    assert p_solid[1] < -0.05 * abs(p0[1])
    assert np.abs(p_frames - p0).max() <= 1e-11 * np.abs(m * np.asarray(state.velocity)).sum()


def test_fluid_solid_scene_needs_no_coupling():
    cfg, params, state = water_on_block()
    with pytest.raises(ValueError, match="coupled SPH–DEM scenes with a solid"):
        from jaxsph.config import CouplingModel, DemModel

        SceneConfig(**{**{k: getattr(cfg, k) for k in ("name", "n_fluid", "n_wall", "n_solid", "dx", "h", "box")},
                       "n_points": 1, "h_c": 0.02},
                    physics=Physics(fluid=FluidModel(), walls=None, solid=SolidModel(), dem=DemModel(),
                                    coupling=CouplingModel()))
