"""Rigid bodies of SPH particles (the paper's Type 2 abrasive, rigid.py).

References: rigid-body kinematics v = V + ω ẑ × r (analytic, checked against the time derivative of
x_j(t) = X + R(θ0 + ω t) o_j); Newton's third law and the balance of angular momentum for the
eq. 23 contact forces; a force-free rigid body moves uniformly (Newton's first law), which the
kick–drift–kick integrates exactly.
"""
import math

import jax
import numpy as np
import pytest

from jaxsph import dem, integrate, neighbors, rigid
from jaxsph.config import Physics, RigidModel, SceneConfig, SolidModel
from jaxsph.scenes import abrasive_impact as ai


def test_disk_offsets_are_rings_inside_the_surface():
    dx, r = 0.06e-3, 0.12e-3
    o = rigid.disk_offsets(r, dx)
    rad = np.linalg.norm(o, axis=1)
    # R = 2 dx: rings at 1.5 dx (9 particles) and 0.5 dx (3): 12 particles, the area π R² / dx² = 12.57
    assert o.shape == (12, 2)
    np.testing.assert_allclose(np.sort(np.unique(rad.round(12))), [0.5 * dx, 1.5 * dx], rtol=1e-12)
    assert abs(len(o) * dx * dx / (math.pi * r * r) - 1.0) < 0.05
    assert np.abs(o.mean(axis=0)).max() < 1e-12 * r  # centroid at the centre of mass
    with pytest.raises(ValueError, match="R >= dx/2"):
        rigid.disk_offsets(0.2 * dx, dx)


def test_particle_velocity_is_the_time_derivative_of_the_rigid_motion():
    body, _ = rigid.make_rigid_disk((1.0e-3, 2.0e-3), 0.12e-3, 0.03e-3, 7800.0, velocity=(3.0, -4.0),
                                    omega=2.0e4, dtype="float64")
    body = body._replace(angle=body.angle + 0.3)
    x, v = (np.asarray(a) for a in rigid.particle_kinematics(body))
    eps = 1e-9

    def at(t):
        b = body._replace(position=body.position + t * body.velocity, angle=body.angle + t * body.omega)
        return np.asarray(rigid.particle_positions(b))

    np.testing.assert_allclose((at(eps) - at(-eps)) / (2 * eps), v, rtol=1e-6, atol=1e-9)
    # the offsets keep their length (rigid) and the centre of mass is X
    np.testing.assert_allclose(np.linalg.norm(x - np.asarray(body.position[0]), axis=1),
                               np.linalg.norm(np.asarray(body.offset), axis=1), rtol=1e-12)
    np.testing.assert_allclose(x.mean(axis=0), np.asarray(body.position[0]), atol=1e-15)


def test_body_loads_sum_forces_and_moments():
    body, _ = rigid.make_rigid_disk((0.0, 0.0), 2.0, 1.0, 1.0, dtype="float64")
    x = np.asarray(rigid.particle_positions(body))
    f = np.zeros_like(x)
    f[0] = (0.0, 5.0)
    moment = np.zeros(len(x))
    moment[1] = 0.25
    force, torque = rigid.body_loads(body, x, f, moment, 1)
    np.testing.assert_allclose(np.asarray(force)[0], (0.0, 5.0))
    assert float(torque[0]) == pytest.approx(x[0, 0] * 5.0 + 0.25, rel=1e-12)


@pytest.fixture(scope="module")
def type2_in_contact(impact_run):
    """Type 2 impact (float64) stopped at 0.40 µs (first contact: 4 frames of tests/test_impact.py's
    CFL run, its compiled rollout) with the body pushed 0.3 d_ini into the copper."""
    cfg, params, state, res = impact_run("rigid", 4)
    s = res.state
    rs = s.rigid._replace(position=s.rigid.position - np.array([0.0, 0.3 * cfg.dx]), omega=s.rigid.omega + 1.0e5)
    x_j, v_j = rigid.particle_kinematics(rs)
    a, b = cfg.phases["rigid"]
    s = s._replace(rigid=rs, position=s.position.at[a:b].set(x_j), velocity=s.velocity.at[a:b].set(v_j))
    return cfg, params, s, res.nbrs


def test_contact_forces_are_equal_and_opposite_and_conserve_angular_momentum(type2_in_contact):
    from jaxsph.physics import make_rhs

    cfg, params, s, nbrs = type2_in_contact
    idx = neighbors.sph_part(nbrs).idx
    a, b = cfg.phases["rigid"]
    pen = dem.penalty_contacts(params.dt, params.rigid.penetration, cfg.dx, s.position[a:b], s.velocity[a:b],
                               s.rigid.omega[s.rigid.body], np.zeros(cfg.n_rigid), s.position, s.velocity, s.mass,
                               idx[a:b], solid_range=cfg.solid_range, friction=params.rigid.friction,
                               contact_point="particle")
    assert int(np.asarray(pen.n_contacts).sum()) >= 3
    force, torque = rigid.body_loads(s.rigid, s.position[a:b], pen.dem_force, pen.dem_torque, 1)
    f_solid = np.asarray(pen.sph_force)
    scale = np.abs(np.asarray(force)).max()
    assert scale > 0
    # Newton's third law: the body's force plus every solid particle's is zero to round-off
    assert np.abs(np.asarray(force)[0] + f_solid.sum(0)).max() <= 1e-12 * scale
    # no net moment about the origin: X × F + T + Σ_a x_a × f_a = 0
    x = np.asarray(s.position)
    X = np.asarray(s.rigid.position[0])
    moment = (X[0] * force[0, 1] - X[1] * force[0, 0] + torque[0]
              + np.sum(x[:, 0] * f_solid[:, 1] - x[:, 1] * f_solid[:, 0]))
    assert abs(float(moment)) <= 1e-12 * scale * np.abs(x).max()
    # the scene's right-hand side applies the same loads
    rates = jax.jit(make_rhs(cfg))(params, s, nbrs)  # jitted: one compile instead of op-by-op dispatch
    np.testing.assert_allclose(np.asarray(rates.rigid.contact_force)[0], np.asarray(force)[0], rtol=1e-12)
    assert float(rates.rigid.angular_acceleration[0]) == pytest.approx(float(torque[0] / s.rigid.inertia[0]),
                                                                      rel=1e-12)


def test_force_free_body_moves_uniformly(impact_run):
    # a rigid disk far from the copper: no contact, so X(t) = X0 + V t and θ(t) = ω t exactly
    # (2 frames of 33 steps, the impact runs' compiled rollout: 0.21 µs)
    def moving_away(cfg, state):
        rs = state.rigid._replace(omega=state.rigid.omega + 3.0e4,
                                  velocity=state.rigid.velocity * 0 + np.array([2.0, 5.0]))
        a, b = cfg.phases["rigid"]
        x_j, v_j = rigid.particle_kinematics(rs)
        return state._replace(rigid=rs, position=state.position.at[a:b].set(x_j),
                              velocity=state.velocity.at[a:b].set(v_j))

    cfg, params, state, res = impact_run("rigid", 2, state_fn=moving_away, speed=10.0)
    rs = state.rigid
    a, b = cfg.phases["rigid"]
    t = float(res.state.time)
    np.testing.assert_allclose(np.asarray(res.state.rigid.position[0]), np.asarray(rs.position[0]) + t * np.array([2.0, 5.0]),
                               rtol=1e-12)
    assert float(res.state.rigid.angle[0]) == pytest.approx(3.0e4 * t, rel=1e-10)
    # the particle rows follow the body
    np.testing.assert_allclose(np.asarray(res.state.position[a:b]), np.asarray(rigid.particle_positions(res.state.rigid)),
                               rtol=0, atol=1e-15)


def test_bad_rigid_input_is_refused():
    solid_model = SolidModel()
    base = dict(name="t", n_fluid=0, n_wall=0, n_solid=10, dx=1.0, h=1.25, box=(100.0, 100.0))
    with pytest.raises(ValueError, match="n_rigid = 4 with physics.rigid = None"):
        SceneConfig(**base, n_rigid=4, n_bodies=1, physics=Physics(fluid=None, walls=None, solid=solid_model))
    with pytest.raises(ValueError, match="n_bodies = 0"):
        SceneConfig(**base, n_rigid=4, physics=Physics(fluid=None, walls=None, solid=solid_model, rigid=RigidModel()))
    with pytest.raises(ValueError, match="abrasive = 'sph'"):
        ai.build(abrasive="sph")
    cfg, params, state = ai.build(abrasive="rigid", dtype="float64", t_end=0.1e-6, n_frames=1)
    a, _ = cfg.phases["rigid"]
    moved = state._replace(position=state.position.at[a].add(1e-6))
    with pytest.raises(ValueError, match="must follow their bodies"):
        integrate.check_state(cfg, moved)
    with pytest.raises(ValueError, match="params.rigid"):
        integrate.stability_bounds(cfg, params._replace(rigid=None), state=state)


# ---- Type 2 in water: the rigid particles as moving dynamic-boundary neighbours of the fluid ----

def rigid_disk_in_water(*, walls, gravity, speed=0.0, body_density=2000.0, dx=0.02, radius=0.1):
    """A rigid disk of ``body_density`` in a 1 m × 0.6 m water pool (low-Mach linear EOS,
    c0 = 20 m/s, started hydrostatic), with or without dummy walls."""
    from jaxsph import params as P
    from jaxsph.config import FluidModel, WallModel
    from jaxsph.scenes._geometry import lattice, tank_walls
    from jaxsph.state import make_state

    x0 = y0 = 0.1
    width, depth = 1.0, 0.6
    centre = np.array([x0 + 0.5 * width, y0 + 0.5 * depth])
    water = lattice(x0, y0, int(round(width / dx)), int(round(depth / dx)), dx)
    water = water[np.linalg.norm(water - centre, axis=1) > radius + 0.5 * dx]
    wall = tank_walls(x0, y0, width, 1.2 * depth, dx, 3) if walls else np.zeros((0, 2))
    body, area = rigid.make_rigid_disk(centre, radius, dx, body_density, velocity=(speed, 0.0), dtype="float64")
    x_j, v_j = (np.asarray(a) for a in rigid.particle_kinematics(body))
    g = 9.81 if gravity else 0.0
    c0, rho0 = 20.0, 1000.0
    top = y0 + depth

    def rho_at(y):
        return rho0 * (1.0 + g * np.maximum(top - y, 0.0) / c0 ** 2)

    cfg = SceneConfig(name="disk_in_water", n_fluid=len(water), n_wall=len(wall), n_rigid=len(x_j), n_bodies=1,
                      dx=dx, h=1.3 * dx, box=(x0 + width + 0.2, y0 + 1.4 * depth), dtype="float64",
                      physics=Physics(fluid=FluidModel(eos="linear", viscosity="lo_shao"),
                                      walls=WallModel() if walls else None, gravity=gravity, rigid=RigidModel()))
    fp = P.fluid_params(P.eos_params("linear", rho0=rho0, c0=c0, dtype="float64"), alpha=0.1, mu=1e-3,
                        dtype="float64")
    params = P.Params(fluid=fp, gravity=np.array([0.0, -g]), dt=np.asarray(1.0), rigid=P.rigid_params(dtype="float64"))
    pos = np.concatenate([water, wall, x_j])
    vel = np.concatenate([np.zeros((len(water) + len(wall), 2)), v_j])
    rho = np.concatenate([rho_at(water[:, 1]), np.full(len(wall), rho0), rho_at(x_j[:, 1])])
    mass = np.concatenate([np.full(len(water) + len(wall), rho0 * dx * dx), np.full(len(x_j), rho0 * area)])
    state = make_state(pos, vel, rho, mass, dtype="float64", rigid=body)
    dt = integrate.stable_dt(cfg, params, v_max=max(speed, 0.5), state=state)
    return cfg, params._replace(dt=np.asarray(dt)), state


def test_fluid_and_rigid_body_exchange_momentum_exactly():
    # no walls, no gravity: the disk drives through the water; fluid + body momentum is constant
    cfg, params, state = rigid_disk_in_water(walls=False, gravity=False, speed=0.5)
    res = integrate.run(cfg, params, state, n_frames=4, steps_per_frame=50, progress=False)
    nf = cfg.n_fluid

    def momentum(s):
        return (np.asarray(s.mass)[:nf, None] * np.asarray(s.velocity)[:nf]).sum(0) + \
            np.asarray(s.rigid.mass)[0] * np.asarray(s.rigid.velocity)[0]

    p0, p1 = momentum(state), momentum(res.state)
    scale = np.asarray(state.rigid.mass)[0] * 0.5
    assert np.asarray(res.state.rigid.velocity)[0, 0] < 0.5 * (1 - 1e-3)  # the water slows the disk
    assert np.abs(p1 - p0).max() <= 1e-12 * scale, (p0, p1)


def test_neutrally_buoyant_disk_is_carried_by_the_water():
    # Archimedes: still water pushes a submerged body up with ρ g A (A = π R²); a disk of the water's
    # density therefore stays where it is. The pool starts hydrostatic, so the force oscillates
    # (sloshing): its mean over 0.3 s is compared.
    cfg, params, state = rigid_disk_in_water(walls=True, gravity=True, body_density=1000.0)

    def save(params, s):
        return {"fluid_force": s.rigid.fluid_force, "centre": s.rigid.position}

    res = integrate.run(cfg, params, state, n_frames=10, steps_per_frame=int(0.03 / float(params.dt)), save_fn=save,
                        progress=False)
    f = res.frames["fluid_force"][:, 0]
    buoyancy = 1000.0 * 9.81 * math.pi * 0.1 ** 2
    assert abs(f[:, 1].mean() / buoyancy - 1.0) < 0.05, f[:, 1] / buoyancy
    assert np.abs(f[:, 0]).max() < 1e-6 * buoyancy  # symmetric pool
    drift = np.abs(res.frames["centre"][:, 0] - np.asarray(state.rigid.position)[0]).max()
    assert drift < cfg.dx, drift


def test_released_disk_accelerates_with_the_cylinder_s_added_mass():
    # Potential flow: a circular cylinder accelerating in still water carries an added mass
    # C_a ρ_f π R² with C_a = 1 (e.g. Newman, Marine Hydrodynamics, 1977, §4.13), so a disk released
    # under gravity starts at a = (ρ_s − ρ_f)/(ρ_s + ρ_f) g: 0.6 g for ρ_s = 4000. Fitted over
    # 0.01–0.04 s, after the pressure field has formed (R/c0 = 5 ms) and before viscous drag grows.
    # R = 5 dx here (0.94 × a); at the jet's R = 2 / 1 dx the same fit gives 0.87 / 0.72 × a, an
    # effective C_a of 1.7 / 3.0 (issue 12's note).
    rho_s, rho_f, g = 4000.0, 1000.0, 9.81
    cfg, params, state = rigid_disk_in_water(walls=True, gravity=True, body_density=rho_s)

    def save(params, s):
        return {"velocity": s.rigid.velocity}

    spf = 8
    res = integrate.run(cfg, params, state, n_frames=16, steps_per_frame=spf, save_fn=save, progress=False)
    t = np.arange(1, 17) * spf * float(params.dt)
    window = (t > 0.0095) & (t < 0.0395)
    a = -np.polyfit(t[window], res.frames["velocity"][window, 0, 1], 1)[0]
    expected = (rho_s - rho_f) / (rho_s + rho_f) * g
    assert abs(a / expected - 1.0) < 0.10, (a, expected)
