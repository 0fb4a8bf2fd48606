"""Dam break: a water column of width L and height 2L collapsing onto a dry bed in a 4L tank.

Martin & Moyce (1952) n² = 2 tests and Koshizuka & Oka (1996). Dimensionless front
Z = z/L and time T = t sqrt(2g/L), z measured from the back (left) wall's face.
"""
from __future__ import annotations

import math
from importlib import resources

import jax.numpy as jnp
import numpy as np

from ._tank import G, build_tank

DEFAULTS = dict(dx=0.02, L=1.0, tank_length=4.0, wall_height=3.0, lid=True, h_factor=1.25, c0_factor=10.0, eos="tait",
                mu=1.0e-3, alpha=0.05, beta=0.0, delta=0.1, density_diffusion="molteni",
                negative_pressure="clamp", viscosity="lo_shao", layers=3, dtype="float32", dt=None,
                T_end=8.0, frame_dT=0.1)


def _merge(overrides):
    unknown = set(overrides) - set(DEFAULTS)
    if unknown:
        raise ValueError(f"dam_break: unknown key(s) {sorted(unknown)}; valid: {sorted(DEFAULTS)}")
    return {**DEFAULTS, **overrides}


def build(**overrides):
    """(cfg, params, state). Lengths in units of L: dx, tank_length, wall_height are × L.
    c0 = c0_factor sqrt(g 2L)."""
    o = _merge(overrides)
    L = float(o["L"])
    return build_tank(name="dam_break", water_width=L, water_height=2 * L, tank_width=o["tank_length"] * L,
                      wall_height=o["wall_height"] * L, headroom=1.0 * L, dx=o["dx"] * L, h_factor=o["h_factor"],
                      c0_factor=o["c0_factor"], eos=o["eos"], mu=o["mu"], alpha=o["alpha"], beta=o["beta"],
                      delta=o["delta"], density_diffusion=o["density_diffusion"],
                      negative_pressure=o["negative_pressure"], viscosity=o["viscosity"], layers=o["layers"],
                      dtype=o["dtype"], dt=o["dt"], lid=bool(o["lid"]))


def time_scale(cfg):
    """t = T × time_scale: sqrt(L / 2g)."""
    return math.sqrt(cfg.extra("L") / (2 * G))


def run_plan(cfg, params, T_end=None, frame_dT=None):
    """(n_frames, steps_per_frame) covering T_end with a frame every frame_dT (dimensionless)."""
    T_end = DEFAULTS["T_end"] if T_end is None else T_end
    frame_dT = DEFAULTS["frame_dT"] if frame_dT is None else frame_dT
    spf = max(1, int(round(frame_dT * time_scale(cfg) / float(params.dt))))
    n_frames = int(math.ceil(T_end * time_scale(cfg) / (spf * float(params.dt))))
    return n_frames, spf


def make_save(cfg):
    """Per-frame output: full fields plus the surge front x_max and the largest wall pressure."""
    from ..physics import make_pressure

    nf = cfg.n_fluid
    pressure = make_pressure(cfg)

    def save(params, state):
        p = pressure(params, state.density)
        return {"position": state.position, "velocity": state.velocity, "density": state.density,
                "front_x": jnp.max(state.position[:nf, 0]), "top_y": jnp.max(state.position[:nf, 1]), "wall_p_max": jnp.max(p[nf:]),
                "kinetic_energy": 0.5 * jnp.sum(state.mass[:nf] * jnp.sum(state.velocity[:nf] ** 2, 1))}

    return save


def front(cfg, frames):
    """(T [F], Z [F]) from frames holding 'time' and 'front_x'."""
    T = np.asarray(frames["time"]) / time_scale(cfg)
    Z = (np.asarray(frames["front_x"]) - cfg.extra("x0")) / cfg.extra("L")
    return T, Z


def reference(name):
    """Experimental (T, Z) arrays: 'martin_moyce' -> dict a_in -> (T, Z); 'koshizuka_oka' -> (T, Z)."""
    fname = {"martin_moyce": "dam_break_martin_moyce_1952.csv",
             "koshizuka_oka": "dam_break_koshizuka_oka_1996.csv"}[name]
    text = resources.files("jaxsph.data").joinpath(fname).read_text()
    rows = [l for l in text.splitlines() if l and not l.startswith("#")]
    data = np.array([[float(v) for v in r.split(",")] for r in rows[1:]])
    if name == "koshizuka_oka":
        return data[:, 0], data[:, 1]
    return {a: (data[data[:, 0] == a, 1], data[data[:, 0] == a, 2]) for a in np.unique(data[:, 0])}


def front_errors(T, Z):
    """Front metrics against both experiments.

    mm_max_rel: max over Martin & Moyce points with 1 <= T <= 3 (both column sizes) of
                |Z_sph - Z_exp| / Z_exp; ko_mean_abs: mean |ΔZ| over the 8 Koshizuka & Oka
                points with 0 < T <= 3.1.
    """
    rel = []
    for t_ref, z_ref in reference("martin_moyce").values():
        sel = (t_ref >= 1.0) & (t_ref <= 3.0)
        rel.extend(np.abs(np.interp(t_ref[sel], T, Z) - z_ref[sel]) / z_ref[sel])
    t_ko, z_ko = reference("koshizuka_oka")
    sel = (t_ko > 0) & (t_ko <= 3.1)
    ko = float(np.mean(np.abs(np.interp(t_ko[sel], T, Z) - z_ko[sel])))
    return float(np.max(rel)), ko


# Mean |ΔZ| over the 8 Koshizuka & Oka points (T <= 3.1) scored by established CPU codes at
# dx = 0.02 L (issue #2): 0.22–0.27. We must do at least as well as the best of them.
KO_ESTABLISHED_BEST = 0.22
WALL_PRESSURE_BOUND = 10.0  # max dummy-particle pressure / (ρ0 g 2L): impact peaks stay bounded


def validate(size="ci"):
    """Metrics for `jaxsph validate dam_break`: front vs both experiments (T <= 3) and the
    stability run through the far-wall impact and the plunging wave to T = 8."""
    from ._validate import metric

    from .. import integrate

    cfg, params, state = build(dx=0.02 if size == "ci" else 0.01)
    n_frames, spf = run_plan(cfg, params)
    res = integrate.run(cfg, params, state, n_frames=n_frames, steps_per_frame=spf, save_fn=make_save(cfg),
                        progress=False)  # raises SimulationError on NaN or escape
    T, Z = front(cfg, res.frames)
    mm, ko = front_errors(T, Z)
    p_scale = float(params.fluid.eos.rho0) * G * 2 * cfg.extra("L")
    wall_p = float(np.max(res.frames["wall_p_max"])) / p_scale
    x0, y0, L = cfg.extra("x0"), cfg.extra("y0"), cfg.extra("L")
    pos = res.frames["position"][:, :cfg.n_fluid]
    outside = int(np.sum((pos[..., 0] < x0) | (pos[..., 0] > x0 + cfg.extra("tank_width"))
                         | (pos[..., 1] < y0) | (pos[..., 1] > y0 + cfg.extra("wall_height"))))
    common = dict(particles=cfg.n_fluid, steps=n_frames * spf, wall_s=res.wall_s + res.compile_s)
    return [
        metric("dam_break", "martin_moyce_front_max_rel_error_T1_3", mm, 0.0, 0.10, rel_error=mm, **common,
               source="Martin & Moyce 1952, n^2 = 2, both column sizes, 1 <= T <= 3"),
        metric("dam_break", "koshizuka_oka_front_mean_abs_dZ_T3.1", ko, 0.0, KO_ESTABLISHED_BEST, rel_error=ko,
               **common, source="Koshizuka & Oka 1996, 8 points T <= 3.1; established codes 0.22-0.27"),
        metric("dam_break", "fluid_particles_outside_tank_to_T8", outside, 0, 0, **common,
               source="tank faces; run to T = 8 through impact and plunging wave without NaN"),
        metric("dam_break", "max_wall_pressure_over_rho_g_2L", wall_p, 0.0, WALL_PRESSURE_BOUND,
               passed=bool(np.isfinite(wall_p) and wall_p < WALL_PRESSURE_BOUND), rel_error=wall_p, **common,
               source="bounded impact pressure (hydrostatic scale rho0 g 2L)"),
    ]
