"""Dam break: a water column of width L and height 2L collapsing onto a dry bed in a 4L tank.

Martin & Moyce (1952) n² = 2 tests and Koshizuka & Oka (1996). Dimensionless front
Z = z/L and time T = t sqrt(2g/L), z measured from the back (left) wall's face.
"""
from __future__ import annotations

import math
from importlib import resources

import jax.numpy as jnp
import numpy as np

from .. import diagnostics
from . import _checks as C
from ._overrides import merge_overrides
from ._plan import frames_plan
from ._tank import G, build_tank

DEFAULTS = dict(dx=0.02, L=1.0, tank_length=4.0, wall_height=3.0, lid=True, h_factor=1.5, c0_factor=10.0, eos="tait",
                mu=1.0e-3, alpha=0.1, beta=0.0, delta=0.1, density_diffusion="molteni",
                negative_pressure="clamp", viscosity="lo_shao", layers=3, dtype="float32", dt=None,
                T_end=8.0, frame_dT=0.1)


RULES = dict(C.FLUID_RULES, dx=("> 0", "particle spacing, in units of L"), L=("> 0", "column width [m]"),
             tank_length=("> 0", "tank length, in units of L"), wall_height=("> 0", "wall height, in units of L"),
             lid=("bool", ""), c0_factor=("> 0", "c0 = c0_factor sqrt(2 g L)"),
             T_end=("> 0", "dimensionless end time T = t sqrt(2g/L)"),
             frame_dT=("> 0", "dimensionless time between frames"))


def _merge(overrides):
    o = C.check("dam_break", merge_overrides("dam_break", overrides, DEFAULTS), RULES)
    # the water column is 1 x 2 (in units of L): the tank must hold it
    C.at_least("tank_length", o["tank_length"], 1.0, "tank length in units of L; the water column is L wide")
    C.at_least("wall_height", o["wall_height"], 2.0, "wall height in units of L; the water column is 2 L high")
    C.interval("dx", o["dx"], 0.0, 1.0, lo_closed=False, what="particle spacing in units of L; the column "
               "(1 x 2 L) needs at least one particle across")
    return o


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
    """(n_frames, steps_per_frame) covering T_end with a frame every frame_dT (dimensionless; in
    seconds × :func:`time_scale` for :func:`_plan.frames_plan`)."""
    T_end = C.plan_time("T_end", DEFAULTS["T_end"] if T_end is None else T_end,
                        "dimensionless end time T = t sqrt(2g/L)")
    frame_dT = C.plan_time("frame_dT", DEFAULTS["frame_dT"] if frame_dT is None else frame_dT,
                           "dimensionless time between frames")
    return frames_plan(params, t_end=T_end * time_scale(cfg), frame_dt=frame_dT * time_scale(cfg))


def make_save(cfg):
    """Per-frame output: full fields plus the surge front x_max and the largest wall pressure."""
    from ..physics import make_pressure

    nf = cfg.n_fluid
    pressure = make_pressure(cfg)

    def save(params, state):
        p = pressure(params, state.density)
        return {"position": state.position, "velocity": state.velocity, "density": state.density,
                "front_x": jnp.max(state.position[:nf, 0]), "top_y": jnp.max(state.position[:nf, 1]), "wall_p_max": jnp.max(p[nf:]),
                "kinetic_energy": diagnostics.kinetic_energy(state, slice(0, nf))}

    return save


def front(cfg, frames):
    """(T [F], Z [F]) from frames holding 'time' and 'front_x'."""
    T = np.asarray(frames["time"]) / time_scale(cfg)
    Z = (np.asarray(frames["front_x"]) - cfg.extra("x0")) / cfg.extra("L")
    return T, Z


def front_colour(cfg, params, frames, level=0.5):
    """(T [F], Z [F]) with the front taken as the SPH colour-function interface along the bed.

    c(x) = Σ_b (m_b/ρ_b) W(x - x_b, h) on a probe line one spacing above the bed; the front is
    the largest x with c >= ``level`` (the usual SPH free-surface iso-value 0.5). A connected
    film one particle thick has c ≈ 0.55 and counts; an isolated droplet (c ≈ 0.29) does not,
    nor does the last half spacing of the tongue, whose particle centres are not its edge.
    """
    from ..kernels import get_kernel

    w = get_kernel(cfg.kernel).w
    nf, dx, h = cfg.n_fluid, cfg.dx, cfg.h
    x0, y0, L = cfg.extra("x0"), cfg.extra("y0"), cfg.extra("L")
    probes_x = np.arange(x0, x0 + cfg.extra("tank_width"), 0.25 * dx)
    y_probe = y0 + dx
    rho0 = float(params.fluid.eos.rho0)  # particle mass is ρ0 dx^d (scenes/_tank.py)
    T = np.asarray(frames["time"]) / time_scale(cfg)
    Z = np.empty(len(T))
    for f in range(len(T)):
        pos = np.asarray(frames["position"][f, :nf], dtype=np.float64)
        vol = rho0 * dx ** cfg.dim / np.asarray(frames["density"][f, :nf], dtype=np.float64)  # m_b/ρ_b
        near = np.abs(pos[:, 1] - y_probe) < 2 * h
        r2 = (probes_x[:, None] - pos[near, 0][None]) ** 2 + (y_probe - pos[near, 1][None]) ** 2
        c = np.sum(np.asarray(w(r2, h, cfg.dim)) * vol[near][None], axis=1)
        wet = np.nonzero(c >= level)[0]
        Z[f] = (probes_x[wet[-1]] - x0) / L if len(wet) else 0.0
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


def martin_moyce_spread():
    """Largest relative difference between the two Martin & Moyce column sizes over 1 <= T <= 3
    (each size's points against the other size interpolated): part of the front tolerance."""
    sizes = list(reference("martin_moyce").values())
    spread = 0.0
    for (ta, za), (tb, zb) in ((sizes[0], sizes[1]), (sizes[1], sizes[0])):
        sel = (ta >= 1.0) & (ta <= 3.0) & (ta >= tb.min()) & (ta <= tb.max())
        spread = max(spread, float(np.max(np.abs(za[sel] - np.interp(ta[sel], tb, zb)) / za[sel])))
    return spread


# Mean |ΔZ| over the 8 Koshizuka & Oka points (T <= 3.1) scored by established CPU codes at
# dx = 0.02 L (issue #2): 0.22–0.27. We must do at least as well as the best of them.
KO_ESTABLISHED_BEST = 0.22
# Impact pressures in weakly compressible SPH scale with the water-hammer pressure ρ0 c0 v of the
# artificial sound speed c0, with v the Ritter front speed 2 sqrt(2 g L). A stable run stays
# within a few times that; an unstable one grows without bound.
WALL_PRESSURE_BOUND = 5.0  # max dummy-particle pressure / (ρ0 c0 2 sqrt(2 g L))


def validate(size="ci"):
    """Metrics for `jaxsph validate dam_break`: front vs both experiments (T <= 3) and the
    stability run through the far-wall impact and the plunging wave to T = 8."""
    from ._validate import metric

    from .. import driver

    cfg, params, state = build(dx=0.02 if size == "ci" else 0.01)
    n_frames, spf = run_plan(cfg, params)
    res = driver.run(cfg, params, state, n_frames=n_frames, steps_per_frame=spf, save_fn=make_save(cfg),
                     progress=False)  # raises SimulationError on NaN or escape
    # Front as the c = 0.5 colour-function interface along the bed (front_colour); the furthest
    # particle centre (front), which established codes report, is given beside it.
    mm, ko = front_errors(*front_colour(cfg, params, res.frames))
    mm_particle, ko_particle = front_errors(*front(cfg, res.frames))
    mm_tol = 0.10 + martin_moyce_spread()
    p_scale = float(params.fluid.eos.rho0) * float(params.fluid.eos.c0) * 2 * math.sqrt(2 * G * cfg.extra("L"))
    wall_p = float(np.max(res.frames["wall_p_max"])) / p_scale
    x0, y0, L = cfg.extra("x0"), cfg.extra("y0"), cfg.extra("L")
    pos = res.frames["position"][:, :cfg.n_fluid]
    outside = int(np.sum((pos[..., 0] < x0) | (pos[..., 0] > x0 + cfg.extra("tank_width"))
                         | (pos[..., 1] < y0) | (pos[..., 1] > y0 + cfg.extra("wall_height"))))
    common = dict(particles=cfg.n_fluid, steps=n_frames * spf, wall_s=res.wall_s + res.compile_s)
    return [
        metric("dam_break", "martin_moyce_front_max_rel_error_T1_3", mm, 0.0, mm_tol, rel_error=mm, **common,
               furthest_particle_value=mm_particle,
               source="Martin & Moyce 1952, n^2 = 2, both column sizes, 1 <= T <= 3; tolerance 10% + the "
                      "spread of the two sizes; front = colour-function interface c = 0.5 on the bed"),
        metric("dam_break", "koshizuka_oka_front_mean_abs_dZ_T3.1", ko, 0.0, KO_ESTABLISHED_BEST, rel_error=ko,
               **common, furthest_particle_value=ko_particle,
               source="Koshizuka & Oka 1996, 8 points T <= 3.1; established codes 0.22-0.27; front = "
                      "colour-function interface c = 0.5 on the bed"),
        metric("dam_break", "fluid_particles_outside_tank_to_T8", outside, 0, 0, **common,
               source="tank faces; run to T = 8 through impact and plunging wave without NaN"),
        metric("dam_break", "max_wall_pressure_over_water_hammer", wall_p, 0.0, WALL_PRESSURE_BOUND,
               passed=bool(np.isfinite(wall_p) and wall_p < WALL_PRESSURE_BOUND), rel_error=wall_p, **common,
               source="bounded impact pressure: scale rho0 c0 v, v = Ritter front speed 2 sqrt(2 g L)"),
    ]
