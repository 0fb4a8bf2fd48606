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
def type2_in_contact():
    """Type 2 impact (float64) stopped at 0.45 µs (first contact) with the body pushed 0.3 d_ini into the copper."""
    jax.config.update("jax_enable_x64", True)
    cfg, params, state = ai.build(abrasive="rigid", dtype="float64", t_end=0.45e-6, n_frames=15)
    nf, spf = ai.run_plan(cfg, params)
    res = integrate.run(cfg, params, state, n_frames=nf, steps_per_frame=spf, save_fn=ai.make_save(cfg),
                        progress=False)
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
    rates = make_rhs(cfg)(params, s, nbrs)
    np.testing.assert_allclose(np.asarray(rates.rigid.contact_force)[0], np.asarray(force)[0], rtol=1e-12)
    assert float(rates.rigid.angular_acceleration[0]) == pytest.approx(float(torque[0] / s.rigid.inertia[0]),
                                                                      rel=1e-12)


def test_force_free_body_moves_uniformly():
    # a rigid disk far from the copper: no contact, so X(t) = X0 + V t and θ(t) = ω t exactly
    jax.config.update("jax_enable_x64", True)
    cfg, params, state = ai.build(abrasive="rigid", dtype="float64", t_end=0.2e-6, n_frames=4, speed=10.0)
    rs = state.rigid._replace(omega=state.rigid.omega + 3.0e4, velocity=state.rigid.velocity * 0 + np.array([2.0, 5.0]))
    a, b = cfg.phases["rigid"]
    x_j, v_j = rigid.particle_kinematics(rs)
    state = state._replace(rigid=rs, position=state.position.at[a:b].set(x_j), velocity=state.velocity.at[a:b].set(v_j))
    nf, spf = ai.run_plan(cfg, params)
    res = integrate.run(cfg, params, state, n_frames=nf, steps_per_frame=spf, progress=False)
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
