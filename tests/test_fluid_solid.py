"""Fluid–solid SPH pairs (physics.make_interface_rhs), float64.

References: Newton's third law — the pair bracket is the same in both directions, so the total
force Σ m_a dv_a/dt over a wall-free fluid + solid system vanishes to round-off at any state, and
total momentum is conserved to round-off along a run; statics — a still water layer on an
elastic slab (held by support rows) rests on it: the fluid's force on the slab is the water's
weight (less what the side walls carry) and the slab's mean vertical stress is the hydrostatic
load ρ_w g H plus its own weight above each row.
"""
import dataclasses

import jax
import numpy as np
import pytest

from jaxsph import integrate, neighbors
from jaxsph import params as P
from jaxsph.config import FluidModel, Physics, SceneConfig, SolidModel, WallModel
from jaxsph.physics import make_interface_rhs, make_rhs, make_solid_pressure
from jaxsph.scenes._geometry import lattice, tank_walls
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
    rates = jax.jit(make_rhs(cfg))(params, state, nbrs)  # jitted: one compile instead of op-by-op dispatch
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


def _energy(cfg, params, state):
    """Kinetic + the water's EOS energy + the block's volumetric and deviatoric elastic energy [J/m]
    (both EOS linear, P = c0² (ρ − ρ0): e = c0² (ln(ρ/ρ0) + ρ0/ρ − 1) per unit mass; deviatoric
    (τ_xx² + τ_yy² + τ_zz² + 2 τ_xy²) / (4 G ρ) per unit mass, plane strain)."""
    m, v, rho = (np.asarray(a) for a in (state.mass, state.velocity, state.density))
    nf = cfg.n_fluid

    def eos(rho, ep):
        c2, r0 = float(ep.c0) ** 2, float(ep.rho0)
        return c2 * (np.log(rho / r0) + r0 / rho - 1.0)

    tau = np.asarray(state.solid.stress)
    dev = (tau[:, 0] ** 2 + tau[:, 1] ** 2 + tau[:, 3] ** 2 + 2 * tau[:, 2] ** 2) / (4 * float(params.solid.shear_modulus))
    return (0.5 * np.sum(m * np.sum(v * v, axis=1)) + np.sum(m[:nf] * eos(rho[:nf], params.fluid.eos))
            + np.sum(m[nf:] * (eos(rho[nf:], params.solid.eos) + dev / rho[nf:])))


def test_energy_is_conserved_through_the_impact_without_dissipation():
    # conservation of energy: with Π off on both sides and across (α = β = 0) and no artificial
    # stress, the interface's pair forces do work only through the water's EOS (its density sees
    # the block's motion) and the block's deviatoric stress (its velocity gradient sees the water's):
    # measured drift 1.4e-4 of the initial kinetic energy over 200 steps. The former interface (both
    # pressures in the bracket, the block's density also seeing the water) gained 2.6 %.
    cfg, params, state = water_on_block(speed=0.5)
    physics = dataclasses.replace(cfg.physics, solid=dataclasses.replace(cfg.physics.solid, artificial_stress=False,
                                                                          artificial_viscosity=False),
                                  fluid=dataclasses.replace(cfg.physics.fluid, artificial_viscosity=False))
    cfg = dataclasses.replace(cfg, physics=physics)
    params = params._replace(fluid=params.fluid._replace(alpha=np.asarray(0.0), beta=np.asarray(0.0)))
    state, nbrs = integrate.prepare(cfg, params, state)
    # integrate.rollout, not run: run's input checks refuse a fluid without dissipation (it goes
    # unstable in a tank over seconds; 200 steps here are 0.02 s)
    end, _, _ = integrate.rollout(cfg, params, state, nbrs, 4, 50)
    ke0 = 0.5 * float(np.sum(np.asarray(state.mass) * np.sum(np.asarray(state.velocity) ** 2, axis=1)))
    e0, e1 = _energy(cfg, params, state), _energy(cfg, params, end)
    assert abs(e1 - e0) < 5e-4 * ke0
    # the impact happened: 9 % of the kinetic energy went into the EOS and elastic energies
    assert 0.5 * float(np.sum(np.asarray(end.mass) * np.sum(np.asarray(end.velocity) ** 2, axis=1))) < 0.95 * ke0


def test_coupled_scene_with_a_solid_is_accepted_and_staged():
    """Fluid + DEM coupling + solid in one scene (the water jet's Type 1, issue 12): accepted, with the
    interface and coupling stages both active (the fluid stage leaves the solid neighbours to stage
    interface; tests/test_awj.py checks the momentum of such a scene)."""
    from jaxsph import physics
    from jaxsph.config import CouplingModel, DemModel

    cfg, params, state = water_on_block()
    both = SceneConfig(**{**{k: getattr(cfg, k) for k in ("name", "n_fluid", "n_wall", "n_solid", "dx", "h", "box")},
                          "n_points": 1, "h_c": 0.02},
                       physics=Physics(fluid=FluidModel(), walls=None, solid=SolidModel(), dem=DemModel(),
                                       coupling=CouplingModel()))
    stages = physics.active_stages(both)
    for name in ("porosity", "fluid", "solid", "interface", "penalty_contact", "coupling"):
        assert name in stages
    assert both.per_particle_mass


G = 9.81


def water_on_slab():
    """A 20 × 10 water layer (low-Mach linear EOS, c0 = 20 m/s, dummy side walls) at rest on a
    20 × 6 elastic slab (E = 5 MPa, ν = 0.3, ρ_s = 1200 kg/m³) on 3 support rows, with gravity; the
    water starts hydrostatic, the slab unstressed."""
    x0 = y0 = 0.05
    support = lattice(x0, y0, 20, 3, DX)
    slab = lattice(x0, y0 + 3 * DX, 20, 6, DX)
    y_top = y0 + 9 * DX
    water = lattice(x0, y_top, 20, 10, DX)
    walls = tank_walls(x0, y0, 20 * DX, 9 * DX + 15 * DX, DX, 3)
    depth = y_top + 10 * DX - water[:, 1]
    cfg = SceneConfig(name="water_on_slab", n_fluid=len(water), n_wall=len(walls), n_solid=len(slab),
                      n_support=len(support), dx=DX, h=1.3 * DX, box=(0.4, 0.4), dtype="float64",
                      extras=(("y_top", y_top), ("depth", 10 * DX)),
                      physics=Physics(fluid=FluidModel(eos="linear", viscosity=None), walls=WallModel(), gravity=True,
                                      solid=SolidModel(eos="linear")))
    fp = P.fluid_params(P.eos_params("linear", rho0=1000.0, c0=20.0, dtype="float64"), alpha=0.2, dtype="float64")
    sp = P.elastic_solid_params(E=5.0e6, nu=0.3, rho0=1200.0, dtype="float64")
    params = P.Params(fluid=fp, gravity=np.array([0.0, -G]), dt=np.asarray(1.0), solid=sp)
    n_s = len(slab) + len(support)
    pos = np.concatenate([water, walls, slab, support])
    rho = np.concatenate([1000.0 * (1.0 + G * depth / 20.0 ** 2), np.full(len(walls), 1000.0), np.full(n_s, 1200.0)])
    mass = np.concatenate([np.full(len(water) + len(walls), 1000.0 * DX * DX), np.full(n_s, 1200.0 * DX * DX)])
    state = make_state(pos, 0.0, rho, mass, dtype="float64", solid=make_solid_state(n_s, "float64"))
    dt = integrate.stable_dt(cfg, params, v_max=0.5, state=state)
    return cfg, params._replace(dt=np.asarray(dt)), state


@pytest.fixture(scope="module")
def slab_at_rest():
    cfg, params, state = water_on_slab()
    res = integrate.run(cfg, params, state, n_frames=8, steps_per_frame=int(0.05 / float(params.dt)), progress=False)
    return cfg, params, state, res


def test_still_water_rests_on_an_elastic_slab(slab_at_rest):
    cfg, params, state, res = slab_at_rest
    s = res.state
    nf, (s0, s1) = cfg.n_fluid, cfg.solid_range
    # settled: no growth, residual motion < 1 % of sqrt(g H)
    v = np.abs(np.asarray(s.velocity)).max()
    assert v < 0.01 * np.sqrt(G * cfg.extra("depth")), v
    # the slab carries the water: fluid force on the solid = water weight (the walls take the rest)
    nbrs = neighbors.allocate(cfg, s)
    _, _, acc_solid, _ = jax.jit(make_interface_rhs(cfg))(params, s, nbrs)
    force = (np.asarray(s.mass)[s0:s1, None] * np.asarray(acc_solid)).sum(0)
    weight = float(np.asarray(s.mass)[:nf].sum()) * G
    assert abs(force[1] / -weight - 1.0) < 0.03, force / weight
    assert abs(force[0]) < 1e-6 * weight
    # mean vertical stress of the free slab = −(ρ_w g H + ρ_s g (y_top − y)), averaged over its rows
    n_slab = cfg.n_solid
    p = np.asarray(jax.jit(make_solid_pressure(cfg))(params, s.density[s0:s1]))[:n_slab]
    syy = -p + np.asarray(s.solid.stress)[:n_slab, 1]
    y = np.asarray(s.position)[s0:s0 + n_slab, 1]
    ref = -(1000.0 * G * cfg.extra("depth") + 1200.0 * G * (cfg.extra("y_top") - y))
    assert abs(syy.mean() / ref.mean() - 1.0) < 0.02, (syy.mean(), ref.mean())


def test_the_block_s_first_law_through_the_impact():
    # the first law for the block alone (diagnostics.target_energy): the change of its kinetic and
    # elastic energy and AV heat equals what the water delivered to it (SolidState.external_work:
    # the interface forces' work at the block's velocity, the AV heat on its side and the deviatoric
    # traction's straining), with Π on both sides and across. Measured: within 0.5 % at every frame
    # (the residual: the continuity's ρ_a Σ V_b form against the momentum's P/ρ² form at ~1 % density
    # change). Bonet–Lok's corrected velocity gradient (the elastic default, off in awj_impact) is not
    # work-conjugate to eq. 10's stress term and would leave ~1 %; artificial stress does work no
    # energy records, so both are off here.
    from jaxsph import diagnostics

    cfg, params, state = water_on_block(speed=0.5)
    solid_model = dataclasses.replace(cfg.physics.solid, artificial_stress=False, gradient_correction=False)
    cfg = dataclasses.replace(cfg, physics=dataclasses.replace(cfg.physics, solid=solid_model))
    state = state._replace(solid=state.solid._replace(stress=np.zeros_like(state.solid.stress)))
    state, nbrs = integrate.prepare(cfg, params, state)
    energy = jax.jit(lambda s: diagnostics.target_energy(cfg, params, s))
    e0 = energy(state)
    for _ in range(4):
        state, nbrs, _ = integrate.rollout(cfg, params, state, nbrs, 1, 50)
        e = energy(state)
        gained = sum(float(e[k] - e0[k]) for k in ("kinetic", "elastic", "av_heat", "plastic_work", "friction_heat"))
        delivered = float(e["external_work"])
        assert abs(gained / delivered - 1.0) < 0.01
    # the water did work on the block, and some of it is heat
    assert delivered > 0.3 * float(e["kinetic"]) and float(e["av_heat"]) > 0.05 * delivered
