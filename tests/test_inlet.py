"""The jet's inlet pool (config.InletModel, boundaries.pool_step, docs/design.md §10) on a small
awj_impact scene (jet of 6 columns onto 1.44 mm of copper, no abrasive), float64.

References: conservation of slots and mass (every slot has exactly one role; inflow − outflow −
Δ(in-domain) = 0 exactly in slot counts and to round-off in mass); the neighbour list against a
brute-force search right after a refill moved slots by millimetres; the buffer lattice (spacing dx,
moving at V); linear momentum of a free configuration with every pairing of the jet case active
(no walls, no supports, no inlet: nothing outside the system acts on it)."""
import numpy as np
import pytest

from jaxsph import boundaries, driver, integrate, neighbors
from jaxsph.state import BUFFER, FREE, PARKED

from test_neighbors import brute_pairs, list_pairs

STEPS = 50  # per frame
FRAMES = 48  # 2 400 steps, ~5.3 µs: the film reaches both outlets, several refills


@pytest.fixture(scope="module")
def jet(small_jet):
    """driver.run of the small jet (conftest.small_jet) from its lists at the initial occupancy, in
    chunks of one frame: a list that overflows costs one frame's recompute (not the whole run's),
    and test_the_list_is_exact_right_after_a_refill replays frames with the same compiled rollout."""
    cfg, params, state, state0, nbrs0 = small_jet
    traces = integrate.trace_count()
    res = driver.run(cfg, params, state0, nbrs=nbrs0, n_frames=FRAMES, steps_per_frame=STEPS, frames_per_chunk=1,
                     progress=False)
    return cfg, params, state, res, integrate.trace_count() - traces


def test_slots_keep_one_role_and_the_mass_balances(jet):
    cfg, params, state0, res, traces = jet
    f = res.frames
    free0 = int(np.sum(np.asarray(state0.pool.role) == FREE))
    assert np.all(f["pool_free"] + f["pool_buffer"] + f["pool_parked"] == cfg.n_fluid)
    # slots moved both ways: some came in, some left through the side outlets, the buffer was refilled
    assert f["pool_inflow"][-1] > 80 and f["pool_outflow"][-1] > 0
    np.testing.assert_array_equal(f["pool_inflow"] - f["pool_outflow"] - (f["pool_free"] - free0), 0)
    m0 = float(np.sum(np.where(np.asarray(state0.pool.role) == FREE, np.asarray(state0.mass[:cfg.n_fluid]), 0.0)))
    balance = f["inflow_mass"] - f["outflow_mass"] - (f["domain_mass"] - m0)
    assert np.max(np.abs(balance)) < 1e-12 * m0
    # the inflow mass is the slots' mass: ρ0 dx² each
    np.testing.assert_allclose(f["inflow_mass"], f["pool_inflow"] * 1000.0 * cfg.dx ** 2, rtol=1e-12)
    assert traces <= 1 + res.recomputed_chunks  # one compile per capacity (0 if another test compiled it)


def test_parked_slots_are_massless_and_buffer_moves_with_the_jet(jet):
    cfg, params, state0, res, _ = jet
    s = res.state
    role = np.asarray(s.pool.role)
    f = slice(0, cfg.n_fluid)
    mass, vel, pos = np.asarray(s.mass[f]), np.asarray(s.velocity[f]), np.asarray(s.position[f])
    assert np.all(mass[role == PARKED] == 0.0) and np.all(mass[role != PARKED] > 0.0)
    v_jet = float(params.inlet.speed)
    np.testing.assert_allclose(vel[role == BUFFER], np.array([[0.0, -v_jet]]) * np.ones((np.sum(role == BUFFER), 1)))
    # the buffer is a lattice of spacing dx upstream of the plane: rows dx apart, no slot twice
    inl = cfg.physics.inlet
    y_in = inl.centre[1]
    yb = np.sort(np.unique(np.round((pos[role == BUFFER, 1] - y_in) / cfg.dx - 0.5, 6)))
    np.testing.assert_allclose(np.diff(yb), 1.0, atol=1e-6)
    assert yb[0] > -1.0 and yb[-1] < inl.buffer_rows
    live = pos[role != PARKED]
    d2 = np.sum((live[:, None] - live[None]) ** 2, axis=-1) + np.eye(len(live))
    assert np.sqrt(d2.min()) > 0.2 * cfg.dx  # no two live slots on one site
    # every slot inside the box (parked ones on their lattice or held in it)
    assert np.all((pos >= 0) & (pos < np.asarray(cfg.box)))


def test_the_list_is_exact_right_after_a_refill(jet):
    """Step one step at a time from just before a refill: at the step after it (slots moved from the
    outlets and the lot to the buffer, mm away) the SPH–SPH list holds every pair within 2h of the
    positions the right-hand side was evaluated at, and was rebuilt there."""
    cfg, params, state0, res, _ = jet
    # the frame before the buffer count jumps
    jump = int(np.nonzero(np.diff(res.frames["pool_buffer"]) > 0)[0][0]) + 1  # the frame with the refill
    nbrs = neighbors.allocate_at(cfg, state0, neighbors.capacities(res.nbrs))  # the run's capacities
    state = integrate.evaluate_rates(cfg, params, state0, nbrs)
    traces = integrate.trace_count()
    for _ in range(jump):  # frame by frame, as driver.run called it: the run's compiled rollout
        state, nbrs, _ = integrate.rollout(cfg, params, state, nbrs, 1, STEPS, integrate.default_save)
    assert integrate.trace_count() == traces
    before = int(np.sum(np.asarray(state.pool.role) == BUFFER))
    for _ in range(STEPS):
        state, nbrs, _ = integrate.rollout(cfg, params, state, nbrs, 1, 1)
        if int(np.sum(np.asarray(state.pool.role) == BUFFER)) > before:
            break
    else:
        pytest.fail("no refill in the frame")
    rebuilds = int(nbrs.sph.rebuilds)
    state, nbrs, _ = integrate.rollout(cfg, params, state, nbrs, 1, 1)  # the step after the refill
    assert int(nbrs.sph.rebuilds) == rebuilds + 1  # the jump forced a rebuild
    pos = np.asarray(state.position)
    np.testing.assert_allclose(np.asarray(nbrs.sph.reference), pos, atol=1e-15)  # built where evaluated
    want = brute_pairs(pos, 2 * cfg.h)
    have = list_pairs(nbrs.sph.idx, cfg.n_sph)
    assert want <= have, f"{len(want - have)} pairs within 2h missing after the refill"


def test_a_pool_that_runs_dry_is_flagged_and_named(small_jet):
    """A refill that finds fewer parked slots than its rows need: pool_step says so (ERR_POOL in
    the step), and the driver's message names the shortfall."""
    import jax.numpy as jnp

    from jaxsph import diagnostics
    from jaxsph.state import ERR_POOL

    cfg, params, state = small_jet[:3]
    inl = cfg.physics.inlet
    f = slice(0, cfg.n_fluid)
    role = np.asarray(state.pool.role)
    # the buffer advanced by refill_rows rows, and every parked slot made free
    pos = np.asarray(state.position[f]).copy()
    pos[role == BUFFER, 1] -= inl.refill_rows * cfg.dx
    pos[role == PARKED] = [inl.centre[0], cfg.extra("y_top") + 0.1e-3]  # inside the domain, between the outlets
    pool = state.pool._replace(role=jnp.asarray(np.where(role == PARKED, FREE, role), jnp.int32))
    args = [jnp.asarray(pos)] + [a[f] for a in (state.velocity, state.density, state.mass, state.acceleration,
                                                state.density_rate)]
    *_, ok = boundaries.pool_step(cfg, params, pool, *args)
    assert not bool(ok)
    *_, ok = boundaries.pool_step(cfg, params, state.pool, *args)  # with the scene's parked slots
    assert bool(ok)
    bad = state._replace(pool=pool, error=jnp.asarray(ERR_POOL, jnp.int32), error_step=jnp.asarray(7, jnp.int32))
    msg = diagnostics.describe_error(cfg, bad)
    assert "inlet pool ran dry first at step 7" in msg and f"n_fluid = {cfg.n_fluid}" in msg
    assert "larger reserve" in msg


def test_buffer_lattice_and_parking_sites_geometry(small_jet):
    cfg, params, state = small_jet[:3]
    inl = cfg.physics.inlet
    buf = boundaries.buffer_lattice(inl, cfg.dx)
    assert buf.shape == (inl.buffer_rows * inl.columns, 2)
    np.testing.assert_allclose(buf[:, 1].min() - inl.centre[1], 0.5 * cfg.dx)
    np.testing.assert_allclose(np.ptp(buf[:, 0]), (inl.columns - 1) * cfg.dx)
    lot = boundaries.parking_sites(inl, cfg.dx, cfg.n_fluid)
    live = np.asarray(state.position)[cfg.n_fluid:]  # copper
    gap = np.sqrt(np.min(np.sum((lot[:, None] - live[None]) ** 2, axis=-1)))
    assert gap > cfg.cutoff  # parked slots are nobody's neighbours
