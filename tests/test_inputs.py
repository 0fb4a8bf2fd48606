"""Bad input is refused at build / check time with a ValueError naming the field, the value and
the bound (issue #13, items 6-9): never a NaN later, nor another exception type. Builders only:
nothing here compiles a rollout."""
import math
import re

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxsph import integrate, scenes
from jaxsph import params as P
from jaxsph.scenes import _checks

NAN, INF = float("nan"), float("inf")
# small resolutions: each build has ~50-400 particles
SMALL = {"hydrostatic": dict(dx=0.1), "dam_break": dict(dx=0.2), "sedimentation": dict(dx=4e-3),
         "oscillating_plate": dict(n_thick=2), "colliding_rings": dict(dx=5e-3),
         "abrasive_impact": dict(dx=0.3e-3),
         "awj_impact": dict(abrasive="none", width=1.44e-3, height=0.36e-3, base_layers=2, jet_width=0.36e-3,
                            release_height=0.5e-3)}

REFUSED = [
    # item 6: impossible physics
    ("abrasive_impact", dict(penetration=1.0, speed=1000.0), r"penetration = 1\.0: must be in \[0\.0, 1\.0\)"),
    ("abrasive_impact", dict(abrasive="rigid", penetration=1.0), r"penetration = 1\.0: must be in \[0"),
    ("abrasive_impact", dict(friction=-0.3), r"friction = -0\.3: must be a finite number >= 0"),
    ("abrasive_impact", dict(rho_abrasive=-7800.0), r"rho_abrasive = -7800\.0: must be a finite number > 0"),
    ("abrasive_impact", dict(abrasive="rigid", rho_abrasive=0.0), r"rho_abrasive = 0\.0: must be a finite number > 0"),
    ("sedimentation", dict(rho_p=-1250.0), r"rho_p = -1250\.0: must be a finite number > 0 \(disk density"),
    ("hydrostatic", dict(h_factor=0.3), r"h_factor = 0\.3: must be a finite number >= 1\.0"),
    ("dam_break", dict(h_factor=0.9), r"h_factor = 0\.9: must be a finite number >= 1\.0"),
    ("colliding_rings", dict(h_factor=0.5), r"h_factor = 0\.5: must be a finite number >= 1\.0"),
    ("hydrostatic", dict(alpha=NAN), r"alpha = nan: must be a finite number >= 0"),
    ("hydrostatic", dict(mu=-1e-3), r"mu = -0\.001: must be a finite number >= 0"),
    ("hydrostatic", dict(mu=NAN), r"mu = nan: must be a finite number >= 0"),
    ("hydrostatic", dict(beta=-1.0), r"beta = -1\.0: must be a finite number >= 0"),
    ("dam_break", dict(delta=-0.1), r"delta = -0\.1: must be a finite number >= 0"),
    ("sedimentation", dict(cd=-1.0), r"cd = -1\.0: must be a finite number >= 0"),
    ("sedimentation", dict(cd=NAN), r"cd = nan: must be a finite number >= 0"),
    ("sedimentation", dict(mu=0.0), r"mu = 0\.0: must be a finite number > 0"),
    ("hydrostatic", dict(width=0.05), r"width = 0\.05: must be a finite number >= dx = 0\.1"),
    ("sedimentation", dict(width=1e-3), r"width = 0\.001: must be a finite number >= dx = 0\.004"),
    ("dam_break", dict(tank_length=0.5), r"tank_length = 0\.5: must be a finite number >= 1\.0"),
    ("dam_break", dict(wall_height=1.5), r"wall_height = 1\.5: must be a finite number >= 2\.0"),
    ("colliding_rings", dict(offset=0.035), r"offset = 0\.035: must be a finite number >= r_out = 0\.04"),
    ("colliding_rings", dict(r_out=0.032), r"r_out = 0\.032: must be a finite number >= r_in \+ dx"),
    ("oscillating_plate", dict(nu=0.5), r"nu = 0\.5: must be in \(-1\.0, 0\.5\)"),
    ("sedimentation", dict(k_n=-1.0), r"params\.dem\.k_n = -1\.0: must be finite and > 0"),
    ("sedimentation", dict(restitution=NAN), r"params\.dem\.restitution = nan: must be in \(0, 1\]"),
    ("sedimentation", dict(friction=-1.0), r"params\.dem\.friction = -1\.0: must be finite and >= 0"),
    # item 8: what raised ZeroDivisionError / OverflowError / ran nonsense
    ("hydrostatic", dict(c0_factor=0.0), r"c0_factor = 0\.0: must be a finite number > 0"),
    ("sedimentation", dict(c0=0.0), r"c0 = 0\.0: must be a finite number > 0"),
    ("sedimentation", dict(rho_p=0.0), r"rho_p = 0\.0: must be a finite number > 0"),
    ("sedimentation", dict(rho_f=-1000.0), r"rho_f = -1000\.0: must be a finite number > 0"),
    ("hydrostatic", dict(depth=0.0), r"depth = 0\.0: must be a finite number > 0"),
    ("hydrostatic", dict(n_frames=0), r"n_frames = 0: must be an integer >= 1"),
    ("hydrostatic", dict(t_end=INF), r"t_end = inf: must be a finite number > 0"),
    ("hydrostatic", dict(t_end=-1.0), r"t_end = -1\.0: must be a finite number > 0"),
    ("dam_break", dict(T_end=0.0), r"T_end = 0\.0: must be a finite number > 0"),
    ("colliding_rings", dict(safety=0.0), r"safety = 0\.0: must be in \(0\.0, 1\.0\]"),
    ("abrasive_impact", dict(safety=1.5), r"safety = 1\.5: must be in \(0\.0, 1\.0\]"),
    ("oscillating_plate", dict(n_thick=0), r"n_thick = 0: must be an integer >= 1"),
    ("colliding_rings", dict(E=-1.0), r"E = -1\.0: must be a finite number > 0"),
    ("dam_break", dict(dx=5.0), r"dx = 5\.0: must be in \(0\.0, 1\.0\]"),
    ("hydrostatic", dict(dx=INF), r"dx = inf: must be a finite number > 0"),
    ("abrasive_impact", dict(dt=-1e-9), r"dt = -1e-09: must be a finite number > 0"),
    ("oscillating_plate", dict(dt=1.0), r"dt = 1 s: above the stability bound solid acoustic CFL"),
    ("hydrostatic", dict(layers=0), r"layers = 0: must be an integer >= 1"),
    ("dam_break", dict(lid="no"), r"lid = 'no': must be True or False"),
]


@pytest.mark.parametrize("scene,overrides,match", REFUSED,
                         ids=[f"{s}-{'-'.join(f'{k}={v}' for k, v in o.items())}" for s, o, _ in REFUSED])
def test_bad_input_is_refused(scene, overrides, match):
    with pytest.raises(ValueError, match=match):
        scenes.build(scene, **{**SMALL[scene], "dtype": "float64", **overrides})


PLANS = [("hydrostatic", dict(t_end=INF), "t_end = inf"), ("hydrostatic", dict(t_end=-1.0), "t_end = -1.0"),
         ("hydrostatic", dict(n_frames=0), "n_frames = 0"), ("hydrostatic", dict(n_frames=2.5), "n_frames = 2.5"),
         ("dam_break", dict(T_end=0.0), "T_end = 0.0"), ("dam_break", dict(frame_dT=NAN), "frame_dT = nan"),
         ("sedimentation", dict(frame_dt=0.0), "frame_dt = 0.0"), ("sedimentation", dict(t_end=-1.0), "t_end = -1.0"),
         ("colliding_rings", dict(t_end=INF), "t_end = inf"), ("colliding_rings", dict(n_frames=0), "n_frames = 0"),
         ("oscillating_plate", dict(periods=0.0), "periods = 0.0"),
         ("oscillating_plate", dict(frames_per_period=-1.0), "frames_per_period = -1.0")]


@pytest.fixture(scope="module")
def built():
    cache = {}

    def get(name):
        if name not in cache:
            cache[name] = scenes.build(name, **SMALL[name], dtype="float64")
        return cache[name]

    return get


@pytest.mark.parametrize("scene,kw,match", PLANS, ids=[f"{s}-{m}" for s, _, m in PLANS])
def test_bad_run_plan_is_refused(built, scene, kw, match):
    cfg, params, _ = built(scene)
    with pytest.raises(ValueError, match=re.escape(match) + ": must be"):
        scenes.get(scene).run_plan(cfg, params, **kw)
    with pytest.raises(ValueError, match=r"params\.dt = 0\.0: must be a finite number > 0"):
        scenes.get(scene).run_plan(cfg, params._replace(dt=params.dt * 0))


@pytest.mark.parametrize("name", scenes.names())
def test_every_numeric_default_refuses_nan_and_inf(name):
    """Each scene's DEFAULTS key with a number refuses NaN and inf (and a negative value, unless
    the key is a signed speed), naming the key."""
    mod = scenes.get(name)
    signed = {"speed", "vf", "offset"}
    for key, default in mod.DEFAULTS.items():
        if isinstance(default, bool) or not isinstance(default, (int, float)):
            continue
        for bad in (NAN, INF) + (() if key in signed else (-abs(default) - 1.0,)):
            with pytest.raises(ValueError, match=re.escape(f"{key} = ")):
                scenes.build(name, **{**SMALL[name], "dtype": "float64", key: bad})


def test_fluid_on_top_of_walls_is_refused():
    from jaxsph.scenes._tank import check_clearance

    fluid = np.array([[0.0, 0.0], [1.0, 0.0]])
    walls = np.array([[1.02, 0.0], [3.0, 0.0]])
    with pytest.raises(ValueError, match=r"fluid particle 1 .* 0\.02 m from wall particle 0 .* must be >= 0\.5 dx"):
        check_clearance(fluid, walls, dx=0.1)
    check_clearance(fluid, walls, dx=0.04)  # 0.02 >= 0.5 x 0.04


def test_params_checked_where_bounds_are_computed(built):
    """A bad value put into params directly (P.replace) is named by check_dt, not reported as a
    bad dt; so is a missing sub-tree."""
    cfg, params, state = built("hydrostatic")
    for path, value, match in (("fluid.alpha", NAN, r"params\.fluid\.alpha = nan"),
                               ("fluid.mu", -1.0, r"params\.fluid\.mu = -1\.0"),
                               ("fluid.eos.c0", 0.0, r"params\.fluid\.eos\.c0 = 0\.0: must be a finite number > 0"),
                               ("fluid.eos.rho0", -1.0, r"params\.fluid\.eos\.rho0 = -1\.0")):
        with pytest.raises(ValueError, match=match):
            integrate.check_dt(cfg, P.replace(params, path, value), state=state)
    cfg_s, params_s, state_s = built("sedimentation")
    with pytest.raises(ValueError, match=r"params\.coupling\.cd_b = -4\.8"):
        integrate.check_dt(cfg_s, P.replace(params_s, "coupling.cd_b", -4.8), state=state_s)
    with pytest.raises(ValueError, match=r"params\.fluid\.mu = 0\.0: must be > 0 with fluid–particle coupling"):
        integrate.check_dt(cfg_s, P.replace(params_s, "fluid.mu", 0.0), state=state_s)


def test_dt_follows_the_fastest_particle_of_the_state(built):
    """Item 9: a 100 m/s flow in the tank (c0 = 22 m/s) makes the default dt violate the acoustic
    CFL 0.4 h/(c0 + v_max) read from the state; stable_dt with the state respects it; the v_max
    argument still counts when it is the larger."""
    cfg, params, state = built("hydrostatic")
    fast = state._replace(velocity=state.velocity.at[:cfg.n_fluid, 0].set(100.0))
    integrate.check_dt(cfg, params, state=state)  # at rest: the default dt passes
    with pytest.raises(ValueError, match=r"above the stability bound acoustic CFL 0\.4 h/\(c0\+v_max\)"):
        integrate.check_dt(cfg, params, state=fast)
    c0, h = float(params.fluid.eos.c0), cfg.h
    assert integrate.stable_dt(cfg, params, state=fast) == pytest.approx(0.6 * 0.4 * h / (c0 + 100.0), rel=1e-12)
    assert integrate.stable_dt(cfg, params, v_max=200.0, state=fast) == pytest.approx(
        0.6 * 0.4 * h / (c0 + 200.0), rel=1e-12)
    assert integrate.stable_dt(cfg, params) == pytest.approx(0.6 * 0.4 * h / c0, rel=1e-12)  # no state: as before
    with pytest.raises(ValueError, match=r"v_max = -1\.0: must be a finite number >= 0"):
        integrate.stable_dt(cfg, params, v_max=-1.0)


def test_no_dissipation_is_refused():
    """Item 2: α = β = 0 without density diffusion (and a negligible laminar viscosity) is unstable
    at every dt in the hydrostatic tank (integrate.check_dissipation has the measurements)."""
    with pytest.raises(ValueError, match=r"alpha = 0\.0, no density diffusion .*no dissipation"):
        scenes.build("hydrostatic", dx=0.1, dtype="float64", alpha=0.0)
    scenes.build("hydrostatic", dx=0.1, dtype="float64", alpha=0.0, density_diffusion="molteni")  # δ = 0.1: fine


def test_float64_needs_x64(monkeypatch):
    """Item 7: dtype='float64' with jax_enable_x64 off would silently store float32."""
    assert jax.config.jax_enable_x64  # conftest switches it on
    _checks.check_dtype("float64")
    monkeypatch.setattr(_checks, "x64_enabled", lambda: False)
    with pytest.raises(ValueError, match=r"dtype = 'float64': jax_enable_x64 is off"):
        scenes.build("hydrostatic", dx=0.1, dtype="float64")
    _checks.check_dtype("float32")


def test_min_h_factor_kernel_sums():
    """The numbers behind MIN_H_FACTOR: on the square lattice the cubic spline's Shepard and
    gradient sums are within 1.3 % of 1 from h/dx = 1 on, and off below 0.9."""
    from jaxsph.kernels import get_kernel

    k = get_kernel("cubic_spline")
    i = np.arange(-6, 7)
    x, y = (a.ravel() for a in np.meshgrid(i * 1.0, i * 1.0))
    r2 = jnp.asarray(x * x + y * y)

    def sums(hf):
        return float(jnp.sum(k.w(r2, hf, 2))), float(-jnp.sum(x * x * k.grad_factor(r2, hf, 2)))

    for hf in (1.0, 1.25, 1.5, 2.0):
        assert all(abs(s - 1) < 0.015 for s in sums(hf)), hf
    for hf in (0.8, 0.75, 0.6):
        assert max(abs(s - 1) for s in sums(hf)) > 0.1, hf
    assert math.isclose(_checks.MIN_H_FACTOR, 1.0)
