"""Input validation: bad input raises a ValueError that names the field, the value and the bound.

Reference for the dt checks: the stability bounds of jaxsph.integrate (acoustic CFL
Δt <= 0.4 h/(c0 + v_max), Morris et al. 1997 viscous Δt <= 0.125 h² ρ0/μ, Monaghan 1992 body
force Δt <= 0.25 sqrt(h/|g|)), written out again here for the hydrostatic scene.
"""
import math
import re

import pytest

from jaxsph import integrate, scenes
from jaxsph.config import FluidModel, Physics, SceneConfig, WallModel

BASE = dict(name="t", n_fluid=4, n_wall=0, dx=0.1, h=0.12, box=(2.0, 2.0), physics=Physics(walls=None))


def _raises(fn, *fragments):
    with pytest.raises(ValueError) as exc:
        fn()
    msg = str(exc.value)
    for frag in fragments:
        assert frag in msg, f"{frag!r} not in {msg!r}"
    return msg


@pytest.mark.parametrize("field", ["dx", "h"])
@pytest.mark.parametrize("value", [0.0, -1.0, float("nan"), float("inf")])
def test_scene_config_nonpositive_length(field, value):
    """dx and h must be finite and > 0: message names the field, its value and the bound "> 0"."""
    _raises(lambda: SceneConfig(**{**BASE, field: value}), f"{field} = {value!r}", "> 0")


@pytest.mark.parametrize("value", [0.0, -0.5])
def test_scene_config_nonpositive_h_c(value):
    _raises(lambda: SceneConfig(**BASE, h_c=value), f"h_c = {value!r}", "> 0")


@pytest.mark.parametrize("field", ["skin", "wall_skin"])
@pytest.mark.parametrize("value", [-0.01, float("nan"), float("inf")])
def test_scene_config_bad_skins(field, value):
    """Verlet skins (0: the default) must be finite and >= 0; the message names field, value, bound."""
    _raises(lambda: SceneConfig(**{**BASE, field: value}), f"{field} = {value!r}", ">= 0")


def test_scene_config_accepts_valid_and_derives_cutoff():
    """A valid config builds; cutoff = 2h + skin with the default skin 0.25 h (config.py)."""
    cfg = SceneConfig(**BASE, h_c=0.05)
    assert cfg.verlet_skin == pytest.approx(0.25 * 0.12, rel=1e-15)
    assert cfg.cutoff == pytest.approx(2 * 0.12 + 0.03, rel=1e-15)


def test_scene_config_small_box():
    """Each box side must hold 3 search cells (>= 3 × cutoff = 0.81 m here)."""
    _raises(lambda: SceneConfig(**{**BASE, "box": (0.8, 2.0)}), "box[0] = 0.8", "0.81")


def test_scene_config_unknown_kernel():
    _raises(lambda: SceneConfig(**BASE, kernel="gaussian"), "kernel", "'gaussian'", "cubic_spline", "wendland_c2")


@pytest.mark.parametrize("field,value,valid", [
    ("eos", "ideal_gas", ["linear", "mie_gruneisen", "tait"]),
    ("viscosity", "sph_les", ["lo_shao", "morris"]),
    ("density_diffusion", "antuono", ["molteni"]),
    ("negative_pressure", "drop", ["keep", "clamp"]),
])
def test_fluid_model_unknown_names(field, value, valid):
    """Unknown model names raise naming the field (fluid.<field>), the value and the valid choices."""
    _raises(lambda: FluidModel(**{field: value}), f"fluid.{field}", repr(value), *valid)


def test_wall_model_bad_layers():
    _raises(lambda: WallModel(layers=0), "walls.layers = 0", ">= 1")


@pytest.mark.parametrize("dx", [0, -1])
def test_scene_build_bad_dx(dx):
    """scenes.build("hydrostatic", dx=0 / -1) fails before building any geometry."""
    _raises(lambda: scenes.build("hydrostatic", dx=dx), f"dx = {dx!r}", "> 0")


def test_scene_build_unknown_eos():
    _raises(lambda: scenes.build("hydrostatic", eos="ideal_gas"), "eos", "ideal_gas", "tait")


@pytest.mark.parametrize("scene", ["hydrostatic", "dam_break"])
def test_scene_build_unknown_key_lists_valid(scene):
    """An unknown override key is named and every valid key (the scene's DEFAULTS) is listed."""
    msg = _raises(lambda: scenes.build(scene, dxx=0.1), scene, "dxx")
    for key in scenes.get(scene).DEFAULTS:
        assert repr(key) in msg


def test_unknown_scene_lists_valid():
    _raises(lambda: scenes.get("nope"), "scene", "'nope'", "dam_break", "hydrostatic")
    _raises(lambda: scenes.build("nope"), "'nope'", "dam_break", "hydrostatic")


def test_default_dt_passes_check_and_equals_bound(hydrostatic_small):
    """The scene's default dt is 0.6 × the tightest bound; for this scene that is the acoustic CFL
    0.4 h/c0 with c0 = c0_factor sqrt(g H) (scenes/_tank.py); check_dt accepts it."""
    cfg, params, _ = hydrostatic_small
    integrate.check_dt(cfg, params)  # must not raise
    defaults = scenes.get("hydrostatic").DEFAULTS
    c0 = defaults["c0_factor"] * math.sqrt(9.81 * defaults["depth"])
    h = cfg.h
    assert h == pytest.approx(defaults["h_factor"] * 0.1, rel=1e-12)
    assert float(params.fluid.eos.c0) == pytest.approx(c0, rel=1e-12)
    assert float(params.dt) == pytest.approx(0.6 * 0.4 * h / c0, rel=1e-12)
    assert integrate.stable_dt(cfg, params) == pytest.approx(0.6 * 0.4 * h / c0, rel=1e-12)
    bounds = integrate.stability_bounds(cfg, params)
    assert min(bounds.values()) == pytest.approx(0.4 * h / c0, rel=1e-12)
    mu = float(params.fluid.mu)
    assert bounds["viscous 0.125 h² ρ0/μ"] == pytest.approx(0.125 * h * h * 1000.0 / mu, rel=1e-12)
    assert bounds["body force 0.25 sqrt(h/|g|)"] == pytest.approx(0.25 * math.sqrt(h / 9.81), rel=1e-12)


def test_dt_above_cfl_bound(hydrostatic_small):
    """dt = 10 × stable_dt (6 × the acoustic CFL bound) is rejected at build; message names dt,
    its value, the bound and the bound's value."""
    cfg, params, _ = hydrostatic_small
    dt = 10 * integrate.stable_dt(cfg, params)
    msg = _raises(lambda: scenes.build("hydrostatic", dx=0.1, dtype="float64", dt=dt), "dt", "bound", "acoustic")
    bound = 0.4 * cfg.h / float(params.fluid.eos.c0)
    numbers = [float(x) for x in re.findall(r"[-+]?\d+\.?\d*(?:e[-+]?\d+)?", msg)]
    assert any(x == pytest.approx(dt, rel=1e-5) for x in numbers), msg
    assert any(x == pytest.approx(bound, rel=1e-5) for x in numbers), msg


def test_check_dt_at_the_bound(hydrostatic_small):
    """check_dt accepts dt exactly at the tightest bound and rejects 1 % above it."""
    cfg, params, _ = hydrostatic_small
    bound = min(integrate.stability_bounds(cfg, params).values())
    integrate.check_dt(cfg, params._replace(dt=params.dt * 0 + bound))
    _raises(lambda: integrate.check_dt(cfg, params._replace(dt=params.dt * 0 + 1.01 * bound)), "dt", "bound")
    _raises(lambda: integrate.check_dt(cfg, params._replace(dt=params.dt * 0 - 1.0)), "dt = -1", "> 0")


def test_non_finite_or_outside_initial_state_is_refused():
    """Bad initial state -> ValueError naming the field, the particle and the bound, before any step."""
    import jax.numpy as jnp

    cfg, params, state = scenes.build("hydrostatic", dx=0.05)
    bad = state._replace(density=state.density.at[3].set(jnp.nan))
    with pytest.raises(ValueError, match=r"state\.density\[3\] = nan: must be finite"):
        integrate.run(cfg, params, bad, n_frames=1, steps_per_frame=1, progress=False)
    out = state._replace(position=state.position.at[5, 0].set(-0.1))
    with pytest.raises(ValueError, match=r"state\.position\[5\].*outside the box"):
        integrate.run(cfg, params, out, n_frames=1, steps_per_frame=1, progress=False)
