"""Shared test setup.

Numerics tests run in float64: x64 is switched on here, at import, before any test module
imports jax numerics (pytest imports conftest.py before it collects the test modules).

The scene fixtures are session-scoped so that every test using a scene reuses one build, one
neighbour allocation and one compiled rollout; compile time dominates the suite's run time.
"""
import jax

jax.config.update("jax_enable_x64", True)

import numpy as np  # noqa: E402
import pytest  # noqa: E402

# Variants that repeat a fast test's check on a second model or scene and cost CI time; they run
# with the full-size cases (pytest -m slow). The first variant of each stays fast.
SLOW_VARIANTS = (
    "tests/test_impact.py::test_runs_at_the_cfl_limit_and_at_the_papers_dt[rigid]",
    "tests/test_impact.py::test_no_penetration_of_the_abrasive[rigid]",
    "tests/test_resume.py::test_resume_equals_the_uninterrupted_run[abrasive_impact]",
)


def pytest_collection_modifyitems(config, items):
    for item in items:
        if item.nodeid in SLOW_VARIANTS:
            item.add_marker(pytest.mark.slow)

from jaxsph import scenes  # noqa: E402


@pytest.fixture(scope="session")
def hydrostatic_small():
    """Hydrostatic tank at dx = 0.1 m (50 fluid + 96 wall particles), float64: (cfg, params, state)."""
    return scenes.build("hydrostatic", dx=0.1, dtype="float64")


@pytest.fixture(scope="session")
def dam_break_small():
    """Dam break, L = 1 m at dx = 0.1 L (200 fluid + 456 wall particles), float64: (cfg, params, state).
    h = 1.25 dx and α = 0.05 are pinned: the overflow scenario of dam_break_runs (rows, then cells,
    within 200 steps) was sized for them, whatever the scene's defaults become."""
    return scenes.build("dam_break", dx=0.1, dtype="float64", h_factor=1.25, alpha=0.05)


def jittered_block(seed=7):
    """16 x 16 square lattice of spacing 0.05 m on [0.1, 0.9]² with uniform jitter ±0.01 m.
    test_neighbors and test_fluid both use it with h = 0.06 m in a 1.5 m box, so the neighbour
    allocation's eager ops compile once for both."""
    i, j = np.meshgrid(np.arange(16), np.arange(16), indexing="ij")
    pos = np.stack([0.1 + (i.ravel() + 0.5) * 0.05, 0.1 + (j.ravel() + 0.5) * 0.05], axis=1)
    return pos + np.random.default_rng(seed).uniform(-0.01, 0.01, pos.shape)


@pytest.fixture(scope="session")
def dam_break_runs(dam_break_small):
    """integrate.run of the dx = 0.1 dam break for 200 steps (8 frames of 25 steps, chunks of 2
    frames), twice:

    tight: from a list allocated at the initial occupancy (K = 20), too small once the column
           collapses (the neighbour rows overflow, later the cell buffer);
    ample: from a list with the capacities the tight run ended with (K and cells), rebuilt at the
           initial positions by update_sph (jit-safe, fixed capacities); it needs no recompute.
           Reusing those capacities reuses the tight run's compiled rollout.

    Returns a dict: cfg, params, tight, ample (RunResults), state0 (prepared initial state),
    nbrs0 (the ample lists at t = 0), nb_tight (the tight ones); the lists are SceneNeighbors."""
    from jaxsph import integrate, neighbors

    cfg, params, state = dam_break_small
    state0, nb_tight = integrate.prepare(cfg, params, state, capacity=1)  # raised to the occupancy
    kw = dict(n_frames=8, steps_per_frame=25, frames_per_chunk=2, progress=False)
    tight = integrate.run(cfg, params, state0, nbrs=nb_tight, **kw)
    nbrs0 = tight.nbrs._replace(sph=neighbors.update_sph(cfg, state0.position, tight.nbrs.sph))  # moved > skin/2
    ample = integrate.run(cfg, params, state0, nbrs=nbrs0, **kw)
    return dict(cfg=cfg, params=params, tight=tight, ample=ample, state0=state0, nbrs0=nbrs0, nb_tight=nb_tight)


def save_kinetic(params, state):
    """Per-frame output of the hydrostatic rollouts (module-level: a stable static argument)."""
    import jax.numpy as jnp

    from jaxsph import diagnostics

    return {"kinetic_energy": diagnostics.kinetic_energy(state), "density": state.density,
            "v_max": jnp.max(jnp.linalg.norm(state.velocity, axis=1))}


HYDRO_FRAMES, HYDRO_SPF = 20, 30  # 600 steps, 0.81 s; no other test uses these static arguments


@pytest.fixture(scope="session")
def hydrostatic_rollouts(hydrostatic_small):
    """Two integrate.rollout calls on the same hydrostatic cfg (dx = 0.1 m): the scene's params,
    then params with α and μ changed. Returns (cfg, params, frames, frames with the changed params,
    number of rollout traces the two calls caused)."""
    from jaxsph import integrate
    from jaxsph import params as P

    cfg, params, state = hydrostatic_small
    state, nbrs = integrate.prepare(cfg, params, state)
    before = integrate.trace_count()
    _, _, frames = integrate.rollout(cfg, params, state, nbrs, HYDRO_FRAMES, HYDRO_SPF, save_kinetic)
    other = P.replace(P.replace(params, "fluid.alpha", 0.3), "fluid.mu", 0.05)
    _, _, frames2 = integrate.rollout(cfg, other, state, nbrs, HYDRO_FRAMES, HYDRO_SPF, save_kinetic)
    traces = integrate.trace_count() - before
    to_np = lambda fr: {k: np.asarray(v) for k, v in fr.items()}  # noqa: E731
    return cfg, params, to_np(frames), to_np(frames2), traces


IMPACT_T_END, IMPACT_FRAMES = 1.5e-6, 15  # tests/test_impact.py's runs at the CFL dt: 15 frames of 33 steps
# (K, cells) of each list of impact_run's first runs, as neighbors.capacities gives them: what the runs grew
# to from the initial occupancy (measured; Type 1: the SPH-SPH list, then the SPH-to-disk list, whose K
# grew 2 -> 5 -> 7 and cells 20 -> 25 -> 30 as the disk reached the copper; Type 2: the SPH-SPH list, K 24
# -> 32, cells 80 -> 94 once the body's particles were near the copper's). A run that needs more still
# grows them (the driver's recompute); a lower need only leaves padding.
IMPACT_CAPS = {"dem": (24, 80, 7, 30), "rigid": (32, 94)}


@pytest.fixture(scope="session")
def impact_run():
    """``run(abrasive, n_frames=IMPACT_FRAMES, state_fn=None, **build_kw) -> (cfg, params, state, RunResult)``:
    integrate.run of the abrasive_impact scene (float64, the paper's dx = 0.06 mm) for ``n_frames``
    frames of the steps per frame that cover IMPACT_T_END in IMPACT_FRAMES frames at the CFL dt
    (33 steps), with ai.make_save, one frame per chunk. ``state_fn(cfg, state)`` edits the built
    state first. tests/test_impact.py and tests/test_rigid.py run through it so that every run of
    one model (any length, dt, α, speed) reuses one compiled rollout: the same static arguments,
    and lists at the capacities the model's earlier runs grew to, from IMPACT_CAPS on (started at
    the initial occupancy, the first run of a model grew them on overflow, each growth a compile;
    allocate_at raises each capacity to what a state needs). Results without state_fn are cached."""
    from jaxsph import integrate, neighbors
    from jaxsph.scenes import abrasive_impact as ai

    caps, steps, cache = dict(IMPACT_CAPS), {}, {}

    def run(abrasive, n_frames=IMPACT_FRAMES, state_fn=None, **build_kw):
        key = (abrasive, n_frames, tuple(sorted(build_kw.items())))
        if state_fn is None and key in cache:
            return cache[key]
        cfg, params, state = ai.build(abrasive=abrasive, dtype="float64", **build_kw)
        if abrasive not in steps:
            cfl = ai.build(abrasive=abrasive, dtype="float64")[1]
            steps[abrasive] = ai.run_plan(cfg, cfl, t_end=IMPACT_T_END, n_frames=IMPACT_FRAMES)[1]
        if state_fn is not None:
            state = state_fn(cfg, state)
        state0, nbrs = integrate.prepare(cfg, params, state)
        if abrasive in caps:
            nbrs = neighbors.allocate_at(cfg, state0, caps[abrasive])
        res = integrate.run(cfg, params, state0, nbrs=nbrs, n_frames=n_frames, steps_per_frame=steps[abrasive],
                            frames_per_chunk=1, save_fn=ai.make_save(cfg), progress=False)
        grown = neighbors.capacities(res.nbrs)
        caps[abrasive] = tuple(map(max, caps.get(abrasive, grown), grown))
        out = (cfg, params, state, res)
        if state_fn is None:
            cache[key] = out
        return out

    return run


# The small jet of tests/test_inlet.py and tests/test_inlet_bodies.py: awj_impact's jet of 6 columns at
# dx = 0.06 mm onto 1.44 mm x 0.36 mm of copper, released 0.5 mm above it, float64 (with abrasive="none"
# here; test_inlet_bodies adds a disk or a rigid body to the same geometry)
SMALL_JET = dict(width=1.44e-3, height=0.36e-3, base_layers=2, jet_width=0.36e-3, release_height=0.5e-3,
                 dtype="float64")


@pytest.fixture(scope="session")
def small_jet():
    """awj_impact(abrasive="none", **SMALL_JET) prepared once: (cfg, params, built state, state with its
    initial rates, lists at the initial occupancy). tests/test_inlet.py's run starts from them, and
    tests/test_inlet_bodies.py evaluates its reference rates (the same cfg) on lists of these
    capacities: the neighbour builds and evaluate_rates compile once for both files."""
    from jaxsph import integrate

    cfg, params, state = scenes.build("awj_impact", abrasive="none", **SMALL_JET)
    state0, nbrs0 = integrate.prepare(cfg, params, state)
    return cfg, params, state, state0, nbrs0
