"""Run plans live apart from the config (issue #11): a scene's ``run_plan(cfg, params, **plan)``
takes the plan values (t_end, n_frames, T_end, periods, ...) with defaults from the scene's
DEFAULTS, and ``build`` checks them but keeps them out of the static ``SceneConfig``, so that a
run of another length reuses the compiled rollout."""
import inspect

import jax.numpy as jnp
import numpy as np
import pytest

from jaxsph import integrate, runner, scenes

# small builds (~50-400 particles), as tests/test_inputs.py
SMALL = {"hydrostatic": dict(dx=0.1), "dam_break": dict(dx=0.2), "sedimentation": dict(dx=4e-3),
         "oscillating_plate": dict(n_thick=2), "colliding_rings": dict(dx=5e-3),
         "abrasive_impact": dict(width=1.44e-3, height=0.72e-3)}
# a non-default value for every run_plan keyword of every scene
OTHER = {"hydrostatic": dict(t_end=0.2, n_frames=3), "dam_break": dict(T_end=0.6, frame_dT=0.25),
         "sedimentation": dict(t_end=0.06, frame_dt=0.01), "oscillating_plate": dict(periods=1.9, frames_per_period=7),
         "colliding_rings": dict(t_end=1.1e-4, n_frames=9), "abrasive_impact": dict(t_end=1.7e-6, n_frames=7)}

# (n_frames, steps_per_frame) at a fixed dt, recorded before the plan left the config (the
# abrasive_impact / colliding_rings / oscillating_plate plans then read cfg.extras)
DT = {"hydrostatic": 1.35e-3, "dam_break": 1.62e-3, "sedimentation": 3.81e-5, "oscillating_plate": 3.97e-5,
      "colliding_rings": 2.69e-7, "abrasive_impact": 1.53e-8}
PINNED = [
    ("abrasive_impact", {}, (40, 7)), ("abrasive_impact", dict(t_end=1.7e-6), (40, 3)),
    ("abrasive_impact", dict(n_frames=7), (7, 38)), ("abrasive_impact", dict(t_end=0.3e-6, n_frames=15), (15, 2)),
    ("colliding_rings", {}, (35, 38)), ("colliding_rings", dict(t_end=1.1e-4), (35, 12)),
    ("colliding_rings", dict(n_frames=9), (9, 145)),
    ("hydrostatic", {}, (20, 75)), ("hydrostatic", dict(t_end=0.2), (20, 8)), ("hydrostatic", dict(n_frames=3), (3, 494)),
    ("oscillating_plate", {}, (88, 160)), ("oscillating_plate", dict(periods=1.9), (76, 160)),
    ("oscillating_plate", dict(frames_per_period=7), (16, 915)),
    ("dam_break", {}, (80, 14)), ("dam_break", dict(T_end=0.6), (6, 14)), ("dam_break", dict(frame_dT=0.25), (32, 35)),
    ("sedimentation", {}, (261, 131)), ("sedimentation", dict(t_end=0.06), (13, 131)),
    ("sedimentation", dict(frame_dt=0.01), (131, 262)),
]


@pytest.fixture(scope="module")
def built():
    cache = {}

    def get(name, **plan):
        key = (name, tuple(sorted(plan.items())))
        if key not in cache:
            cache[key] = scenes.build(name, **SMALL[name], dtype="float64", **plan)
        return cache[key]

    return get


def plan_keys(name):
    return set(inspect.signature(scenes.get(name).run_plan).parameters) - {"cfg", "params"}


def test_other_names_every_plan_key():
    for name in SMALL:
        assert plan_keys(name) == set(OTHER[name]), name
        assert plan_keys(name) <= set(scenes.get(name).DEFAULTS), name


@pytest.mark.parametrize("name", sorted(SMALL))
def test_plan_values_leave_the_config(built, name):
    """Building with other plan values gives an equal, equally hashed cfg (the jit cache key)
    and the same params and state; no plan key is among the cfg's extras."""
    cfg, params, state = built(name)
    keys = {k for k, _ in cfg.extras}
    assert not keys & plan_keys(name), keys
    for k, v in OTHER[name].items():
        cfg2, params2, state2 = built(name, **{k: v})
        assert cfg2 == cfg and hash(cfg2) == hash(cfg), k
        assert float(params2.dt) == float(params.dt)
        np.testing.assert_array_equal(np.asarray(state2.position), np.asarray(state.position))


@pytest.mark.parametrize("name,plan,expected", PINNED, ids=[f"{n}-{sorted(p)}" for n, p, _ in PINNED])
def test_plan_is_unchanged(built, name, plan, expected):
    cfg, params, _ = built(name)
    params = params._replace(dt=jnp.asarray(DT[name]))
    assert scenes.get(name).run_plan(cfg, params, **plan) == expected


@pytest.mark.parametrize("name", ["abrasive_impact", "colliding_rings", "hydrostatic"])
def test_plan_covers_t_end(built, name):
    cfg, params, _ = built(name)
    dt = float(params.dt)
    t_end = 0.37 * scenes.get(name).DEFAULTS["t_end"]
    nf, spf = scenes.get(name).run_plan(cfg, params, t_end=t_end)
    assert nf == scenes.get(name).DEFAULTS["n_frames"]
    assert nf * spf * dt >= t_end > nf * (spf - 1) * dt


@pytest.mark.parametrize("name", ["abrasive_impact", "colliding_rings", "oscillating_plate"])
def test_cli_plan_overrides_reach_run_plan(built, name):
    """`jaxsph run NAME --set t_end=...`: runner.run_plan passes the plan keys among the overrides
    to the scene's run_plan (the others are build keys)."""
    cfg, params, _ = built(name)
    mod = scenes.get(name)
    overrides = dict(OTHER[name], **SMALL[name])
    assert runner.run_plan(mod, cfg, params, overrides) == mod.run_plan(cfg, params, **OTHER[name])
    assert mod.run_plan(cfg, params, **OTHER[name]) != mod.run_plan(cfg, params)


@pytest.mark.parametrize("name,bad", [("abrasive_impact", dict(t_end=-1.0)), ("abrasive_impact", dict(n_frames=0)),
                                      ("colliding_rings", dict(t_end=float("inf"))),
                                      ("colliding_rings", dict(n_frames=2.5)),
                                      ("oscillating_plate", dict(periods=0.0))])
def test_build_still_checks_plan_values(name, bad):
    (key, value), = bad.items()
    with pytest.raises(ValueError, match=f"{key} = {value!r}: must be"):
        scenes.build(name, **SMALL[name], dtype="float64", **bad)


def _save_tip(params, state):  # this module's own save_fn: no other test shares its compiled rollout
    return {"y_min": jnp.min(state.position[:, 1])}


def test_other_t_end_reuses_the_compiled_rollout(built):
    """colliding_rings built with two end times: one trace of integrate.rollout serves both, and
    the two runs agree (the end time only sets how many frames the host asks for). The rings
    compile in ~5 s here, abrasive_impact in ~35 s; test_plan_values_leave_the_config shows that
    its cfgs are equal and hash equal, which is all the jit cache looks at."""
    a = built("colliding_rings", t_end=1.0e-4)
    b = built("colliding_rings", t_end=2.0e-4)
    assert a[0] == b[0] and hash(a[0]) == hash(b[0])
    before = integrate.trace_count()
    out = []
    for cfg, params, state in (a, b):
        state, nbrs = integrate.prepare(cfg, params, state)
        s, _, frames = integrate.rollout(cfg, params, state, nbrs, 1, 3, _save_tip)
        out.append((np.asarray(s.position), np.asarray(frames["y_min"])))
    assert integrate.trace_count() - before == 1
    np.testing.assert_array_equal(out[0][0], out[1][0])
    np.testing.assert_array_equal(out[0][1], out[1][1])
    assert scenes.get("colliding_rings").run_plan(*a[:2], t_end=1.0e-4) != scenes.get("colliding_rings").run_plan(*b[:2], t_end=2.0e-4)


# ---- one run-plan helper (scenes/_plan.py) --------------------------------------------------

def _times(name, cfg, params, plan):
    """The scene's plan values in seconds, as its run_plan hands them to _plan.frames_plan."""
    from jaxsph.scenes import _plan

    mod = scenes.get(name)

    def v(key):
        return plan.get(key, mod.DEFAULTS[key])

    if name == "dam_break":
        ts = mod.time_scale(cfg)
        return dict(t_end=v("T_end") * ts, frame_dt=v("frame_dT") * ts)
    if name == "sedimentation":
        return dict(t_end=plan["t_end"] if "t_end" in plan else mod.default_t_end(cfg, params), frame_dt=v("frame_dt"))
    if name == "oscillating_plate":
        return dict(frame_dt=cfg.extra("period") / v("frames_per_period"),
                    n_frames=_plan.ceil(v("periods") * v("frames_per_period")))
    return dict(t_end=v("t_end"), n_frames=v("n_frames"))


@pytest.mark.parametrize("name", sorted(SMALL))
def test_run_plan_is_the_shared_frames_plan(built, name):
    """Every scene's run_plan is _plan.frames_plan of its times, at the defaults and the OTHER values."""
    from jaxsph.scenes import _plan

    cfg, params, _ = built(name)
    mod = scenes.get(name)
    for plan in [{}, OTHER[name], *({k: v} for k, v in OTHER[name].items())]:
        assert mod.run_plan(cfg, params, **plan) == _plan.frames_plan(params, **_times(name, cfg, params, plan)), plan


# Round values whose plan is a whole number up to the division's round-off: before the shared
# helper the plain ceilings gave the second value (one step per frame or one frame too many).
TIES = [("hydrostatic", 1e-7, dict(t_end=0.1, n_frames=4), (4, 250000), (4, 250001)),
        ("colliding_rings", 1.6e-6, dict(t_end=1e-3, n_frames=25), (25, 25), (25, 26)),
        ("sedimentation", 2e-6, dict(t_end=1.3, frame_dt=0.05), (26, 25000), (27, 25000)),
        ("oscillating_plate", 4e-5, dict(periods=2.2, frames_per_period=25), 55, 56)]


@pytest.mark.parametrize("name,dt,plan,expected,before", TIES, ids=[t[0] for t in TIES])
def test_plan_at_a_tie_is_the_exact_count(built, name, dt, plan, expected, before):
    cfg, params, _ = built(name)
    got = scenes.get(name).run_plan(cfg, params._replace(dt=jnp.asarray(dt, jnp.float64)), **plan)
    if name == "oscillating_plate":  # 2.2 × 25 = 55.000000000000007 frames
        got = got[0]
    assert got == expected and got != before


def test_frames_plan_takes_two_of_three():
    from jaxsph.scenes._plan import ceil, frames_plan

    params = scenes.build("hydrostatic", dx=0.1, dtype="float64")[1]._replace(dt=jnp.asarray(0.01))
    assert frames_plan(params, t_end=1.0, n_frames=4) == (4, 25)
    assert frames_plan(params, t_end=1.0, frame_dt=0.3) == (4, 30)
    assert frames_plan(params, frame_dt=0.251, n_frames=4) == (4, 26)
    assert frames_plan(params, t_end=1.0, frame_dt=1e-4) == (100, 1)  # at least one step a frame
    for bad in (dict(t_end=1.0), dict(t_end=1.0, frame_dt=0.1, n_frames=3), {}):
        with pytest.raises(TypeError, match="exactly two"):
            frames_plan(params, **bad)
    assert (ceil(3.0000000000000004), ceil(3.000001), ceil(0.2), ceil(7.0)) == (3, 4, 1, 7)
