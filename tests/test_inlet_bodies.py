"""An abrasive that leaves the jet scene through an outlet (issue #12 item 2): parked at
``inlet.body_parking`` at rest, counted, and out of the physics (boundaries.park_bodies,
steppers.InletBodies), on the small awj_impact scene of test_inlet.py, float64.

References: the rates of the water and the copper with the parked body equal those of the same
particles in the scene without an abrasive (abrasive="none": nothing couples to a body there), to
round-off (1e-12 of the largest value: the two scenes' lists sum the same pairs in other orders);
the coupling sums of eqs. 5, 25–30 for a disk whose SPH neighbours are all massless or padding:
ε_i = 1, u_f = 0, F = 0 exactly (the Shepard sum S_i = 0 is guarded), gradients finite."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxsph import coupling, integrate, neighbors, rigid, scenes
from jaxsph.kernels import get_kernel
from jaxsph.state import FREE, PARKED, to_arrays

from conftest import SMALL_JET as SMALL

STEPS = 20  # per frame; the body crosses the outlet in the first frame (6 µm at 200 m/s: ~14 steps)
FRAMES = 3
SPEED = 200.0  # outward [m/s]
PATCH = 8  # a PATCH × PATCH block of live water around the body, moving out with it


def exiting(kind):
    """The small jet with its abrasive dx/10 inside the left outlet, above the copper's top,
    moving out at SPEED inside a block of live water (taken from the parked reserve) that moves
    with it: part of the block stays inside, next to where the body left."""
    cfg, params, state = scenes.build("awj_impact", abrasive=kind, **SMALL)
    inl, dx = cfg.physics.inlet, cfg.dx
    r = cfg.extra("radius")
    centre = np.array([inl.outlets[0][0][0] + 0.1 * dx, cfg.extra("y_top") + r + 3 * dx])
    v = np.array([-SPEED, 0.0])
    f0, f1 = cfg.phases["fluid"]
    role = np.asarray(state.pool.role).copy()
    pos, vel = np.asarray(state.position).copy(), np.asarray(state.velocity).copy()
    rho, mass = np.asarray(state.density).copy(), np.asarray(state.mass).copy()
    k = np.arange(PATCH) - 0.5 * (PATCH - 1)
    block = centre + dx * np.stack(np.meshgrid(k, k), -1).reshape(-1, 2)
    if kind == "rigid":  # the body's particles take the place of the water inside it
        block = block[np.hypot(*(block - centre).T) >= r + 0.5 * dx]
    slots = np.nonzero(role == PARKED)[0][-len(block):]  # the reserve's last slots (not next in a refill)
    eps = np.ones(len(block))
    if kind == "dem":  # eq. 4–5 at t = 0, as the scene's own fluid near the disk
        w = np.asarray(get_kernel("cubic_spline").w(jnp.asarray(np.sum((block - centre) ** 2, axis=1)), cfg.h_c, 2))
        eps = 1.0 - w * np.pi * r ** 2
    role[slots], pos[slots], vel[slots] = FREE, block, v
    rho[slots], mass[slots] = 1000.0 * eps, 1000.0 * dx * dx * eps
    state = state._replace(position=jnp.asarray(pos), velocity=jnp.asarray(vel), density=jnp.asarray(rho),
                           mass=jnp.asarray(mass), pool=state.pool._replace(role=jnp.asarray(role, jnp.int32)))
    if kind == "dem":
        state = state._replace(dem=state.dem._replace(position=jnp.asarray(centre[None]), velocity=jnp.asarray(v[None])))
    else:
        r0, r1 = cfg.phases["rigid"]
        bodies = state.rigid._replace(position=jnp.asarray(centre[None]), velocity=jnp.asarray(v[None]))
        x_j, v_j = rigid.particle_kinematics(bodies)
        state = state._replace(rigid=bodies, position=state.position.at[r0:r1].set(x_j),
                               velocity=state.velocity.at[r0:r1].set(v_j))
    return cfg, params, state


# Type 2 repeats the check on the second abrasive model (its own two compiles, ~15 s): slow, as
# conftest's SLOW_VARIANTS
@pytest.fixture(scope="module", params=["dem", pytest.param("rigid", marks=pytest.mark.slow)])
def run(request):
    kind = request.param
    cfg, params, state = exiting(kind)
    state, nbrs = integrate.prepare(cfg, params, state)
    caps = neighbors.capacities(nbrs)
    out, nbrs, frames = integrate.rollout(cfg, params, state, nbrs, FRAMES, STEPS)
    return kind, cfg, params, state, out, frames, caps


def body(kind, state):
    b = state.dem if kind == "dem" else state.rigid
    return np.asarray(b.position[0]), np.asarray(b.velocity[0]), float(b.omega[0])


def test_the_body_is_parked_counted_and_held(run):
    kind, cfg, params, state0, out, frames, _ = run
    site = np.asarray(cfg.physics.inlet.body_parking[0])
    assert int(out.error) == 0
    x, v, w = body(kind, out)
    np.testing.assert_array_equal(x, site)  # held exactly, frames after it arrived
    assert np.all(v == 0.0) and w == 0.0
    np.testing.assert_array_equal(frames["bodies_out"], [1] * FRAMES)  # parked in the first frame, once
    # the time of exit: the first step whose end has the centre past the plane (~ 0.1 dx / SPEED)
    t_exit = float(out.pool.body_exit_time[0])
    t_cross = 0.1 * cfg.dx / SPEED
    dt = float(params.dt)
    assert t_cross - 2 * dt < t_exit < t_cross + 3 * dt, (t_exit, t_cross, dt)
    np.testing.assert_array_equal(frames["body_exit_time"][:, 0], t_exit)
    for name, a in to_arrays(out).items():  # no NaN anywhere in the state
        assert np.all(np.isfinite(a)), name
    if kind == "rigid":  # its particles ride on it, inside the box, beyond the reach of the live water
        r0, r1 = cfg.phases["rigid"]
        x_j = np.asarray(out.position[r0:r1])
        np.testing.assert_allclose(x_j, np.asarray(rigid.particle_kinematics(out.rigid)[0]), atol=1e-18)
        assert np.all(np.asarray(out.velocity[r0:r1]) == 0.0)
    else:
        assert float(out.dem.porosity[0]) == 1.0 and np.all(np.asarray(out.dem.fluid_force) == 0.0)
    # some of the block is still live inside the domain, and it is water the body touched
    live = (np.asarray(out.pool.role) == FREE) & (np.asarray(out.position[:cfg.n_fluid, 0]) < cfg.extra("x_outlets")[0] + 3 * cfg.dx)
    assert np.sum(live) >= PATCH


def test_water_and_copper_feel_nothing_of_the_parked_body(run, small_jet):
    """The rates of every live fluid row and every copper row with the body parked equal those of
    the same rows in the scene without an abrasive (reference: abrasive="none", to 1e-12 of the
    largest). Parked slots (mass 0) near the site are not compared: they act on nothing, and
    pool_step discards their rates."""
    kind, cfg, params, _, out, _, caps = run
    n = cfg.n_fluid + cfg.n_solid + cfg.n_support  # fluid, then copper; rigid rows last
    got = integrate.evaluate_rates(cfg, params, out, neighbors.allocate_at(cfg, out, caps))
    cfg0, params0, s0, _, nbrs0 = small_jet  # the same geometry without an abrasive (conftest)
    assert cfg0.n_sph == n
    ref = s0._replace(position=out.position[:n], velocity=out.velocity[:n], density=out.density[:n],
                      mass=out.mass[:n], solid=out.solid, pool=out.pool._replace(body_exit_time=s0.pool.body_exit_time),
                      time=out.time, step=out.step)
    # on lists of the small jet's capacities (raised where ref needs more): its compiled rates
    nbrs = neighbors.allocate_at(cfg0, ref, neighbors.capacities(nbrs0))
    want = integrate.evaluate_rates(cfg0, params0._replace(dt=params.dt), ref, nbrs)
    live = np.asarray(out.mass[:n]) > 0  # a parked slot's rates are discarded (pool_step: a = 0, Dρ̄/Dt = 0)
    assert np.sum(~live) > 0
    for name, a, b in (("acceleration", got.acceleration[:n][live], want.acceleration[live]),
                       ("density_rate", got.density_rate[:n][live], want.density_rate[live]),
                       ("stress_rate", got.solid.stress_rate, want.solid.stress_rate)):
        a, b = np.asarray(a), np.asarray(b)
        assert np.max(np.abs(b)) > 0, name
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-12 * np.max(np.abs(b)), err_msg=name)


def test_coupling_of_a_disk_without_live_neighbours_is_zero_and_finite():
    """Eqs. 5, 25–30 for one disk whose SPH neighbours are massless (parked slots) and one with
    only padding: no 0/0; ε_i = 1, u_f = 0, F = 0, the porosity ε_a it imposes weighs nothing;
    reverse-mode gradients through the forces finite."""
    from jaxsph.config import CouplingModel
    from jaxsph.params import coupling_params

    kernel, h_c, r = get_kernel("cubic_spline"), 0.48e-3, 0.12e-3
    rng = np.random.default_rng(0)
    n = 40
    sph = jnp.asarray(rng.uniform(0.0, 1e-3, (n, 2)))
    vel = jnp.asarray(rng.normal(0.0, 10.0, (n, 2)))
    rho, mass = jnp.full((n,), 1000.0), jnp.zeros((n,))  # all parked: mass 0
    centre = jnp.asarray([[0.5e-3, 0.5e-3], [5e-3, 5e-3]])
    idx = jnp.stack([jnp.arange(n), jnp.full((n,), n)])  # disk 0: all 40 (massless); disk 1: padding only
    theta = jnp.asarray(rng.normal(0.0, 1e3, (n, 2)))
    model, cp = CouplingModel(), coupling_params(dtype="float64")

    def forces(centre, v):
        eps = coupling.fluid_porosity(kernel, h_c, n, sph, centre, jnp.full((2,), r), idx)
        return coupling.particle_forces(model, cp, kernel, h_c, n, 1000.0, 1e-3, sph, vel, rho, mass, eps, theta,
                                        centre, v, jnp.full((2,), r), idx)

    v = jnp.asarray([[-200.0, 3.0], [0.0, 0.0]])
    cf = jax.jit(forces)(centre, v)
    np.testing.assert_array_equal(np.asarray(cf.porosity), 1.0)
    np.testing.assert_array_equal(np.asarray(cf.force), 0.0)
    np.testing.assert_array_equal(np.asarray(cf.fluid_velocity), 0.0)
    np.testing.assert_array_equal(np.asarray(cf.shepard), 0.0)
    np.testing.assert_array_equal(np.asarray(cf.reaction), 0.0)
    g = jax.jit(jax.grad(lambda c, v: jnp.sum(forces(c, v).force ** 2) + jnp.sum(forces(c, v).porosity),
                         argnums=(0, 1)))(centre, v)
    assert all(np.all(np.isfinite(np.asarray(a))) for a in g)


def test_diagnostics_name_the_parked_body(run):
    from jaxsph import diagnostics

    kind, cfg, _, state0, out, _, _ = run
    assert diagnostics.describe_bodies_out(cfg, state0) == ""
    msg = diagnostics.describe_bodies_out(cfg, out)
    name = "DEM disk 0" if kind == "dem" else "rigid body 0"
    assert "1 abrasive body(ies) left through an outlet" in msg and name in msg


def test_a_checkpoint_written_before_the_body_counters_still_loads():
    """A checkpoint without pool/bodies_out and pool/body_exit_time (written before they existed)
    restores with nothing counted (state.ADDED_LEAVES); any other missing leaf is still refused."""
    from jaxsph.state import from_arrays

    cfg, params, state = scenes.build("awj_impact", abrasive="dem", **SMALL)
    old = to_arrays(state)
    del old["pool/bodies_out"], old["pool/body_exit_time"]
    got = from_arrays(state, old)
    assert int(got.pool.bodies_out) == 0 and np.asarray(got.pool.body_exit_time).tolist() == [-1.0]
    np.testing.assert_array_equal(np.asarray(got.position), np.asarray(state.position))
    del old["pool/inflow"]
    with pytest.raises(ValueError, match="pool/inflow"):
        from_arrays(state, old)
