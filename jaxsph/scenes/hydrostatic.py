"""Still water in a tank: the hydrostatic pressure test, p(y) = ρ0 g (H − y)."""
from __future__ import annotations

import numpy as np

from . import _checks as C
from ._overrides import merge_overrides
from ._plan import frames_plan
from ._tank import build_tank

DEFAULTS = dict(dx=0.02, width=1.0, depth=0.5, h_factor=1.25, c0_factor=10.0, eos="tait", mu=1.0e-3,
                alpha=0.1, beta=0.0, delta=0.1, density_diffusion=None, negative_pressure="keep",
                viscosity="lo_shao", layers=3, dtype="float32", dt=None, t_end=2.0, n_frames=20)


RULES = dict(C.FLUID_RULES, dx=("> 0", "particle spacing [m]"), width=("> 0", "tank width [m]"),
             depth=("> 0", "water depth [m]"), c0_factor=("> 0", "c0 = c0_factor sqrt(g depth)"),
             t_end=("> 0", "end time of the run [s]"), n_frames=("int >= 1", "number of output frames"))


def build(**overrides):
    """(cfg, params, state) for a tank of ``width`` filled to ``depth``, started hydrostatically."""
    o = _merge(overrides)
    C.at_least("width", o["width"], o["dx"], "tank width [m]", lo_text=f"dx = {o['dx']!r}")
    C.at_least("depth", o["depth"], o["dx"], "water depth [m]", lo_text=f"dx = {o['dx']!r}")
    return build_tank(name="hydrostatic", water_width=o["width"], water_height=o["depth"],
                      tank_width=o["width"], wall_height=1.5 * o["depth"], headroom=0.5 * o["depth"],
                      dx=o["dx"], h_factor=o["h_factor"], c0_factor=o["c0_factor"], eos=o["eos"], mu=o["mu"],
                      alpha=o["alpha"], beta=o["beta"], delta=o["delta"],
                      density_diffusion=o["density_diffusion"], negative_pressure=o["negative_pressure"],
                      viscosity=o["viscosity"], layers=o["layers"], dtype=o["dtype"], dt=o["dt"])


def _merge(overrides):
    return C.check("hydrostatic", merge_overrides("hydrostatic", overrides, DEFAULTS), RULES)


def make_save(cfg):
    """Per-frame output: positions, velocities, densities and the fluid kinetic energy."""
    from ._validate import save_with_energy

    return save_with_energy(cfg)


def run_plan(cfg, params, t_end=None, n_frames=None):
    """(n_frames, steps_per_frame) covering t_end [s] in n_frames frames (:func:`_plan.frames_plan`)."""
    t_end = C.plan_time("t_end", DEFAULTS["t_end"] if t_end is None else t_end)
    n_frames = C.plan_frames("n_frames", DEFAULTS["n_frames"] if n_frames is None else n_frames)
    return frames_plan(params, t_end=t_end, n_frames=n_frames)


def pressure_profile(cfg, params, state, n_bins=10, exclude=None):
    """Depth-binned mean fluid pressure against ρ0 g (H − y), away from walls and free surface.

    Bins span the water column from ``exclude`` (default 3 h) above the bed to ``exclude`` below
    the surface, using only particles more than ``exclude`` from the side walls.
    Returns (y_mid [n_bins], p_sph [n_bins], p_ref [n_bins]) with y measured from the bed.
    """
    from ..physics import make_pressure

    x0, y0 = cfg.extra("x0"), cfg.extra("y0")
    width, depth = cfg.extra("L"), cfg.extra("H")
    exclude = 3 * cfg.h if exclude is None else exclude
    nf = cfg.n_fluid
    pos = np.asarray(state.position[:nf])
    p = np.asarray(make_pressure(cfg)(params, state.density))[:nf]
    x, y = pos[:, 0] - x0, pos[:, 1] - y0
    rho0 = float(params.fluid.eos.rho0)
    g = -float(np.asarray(params.gravity)[-1])  # the run's gravity (was the module constant G)
    inner = (x > exclude) & (x < width - exclude)
    edges = np.linspace(exclude, depth - exclude, n_bins + 1)
    ym, ps, pr = [], [], []
    for lo, hi in zip(edges[:-1], edges[1:]):
        sel = inner & (y >= lo) & (y < hi)
        if sel.any():
            ym.append(y[sel].mean())
            ps.append(p[sel].mean())
            pr.append(rho0 * g * (depth - y[sel]).mean())
    return np.array(ym), np.array(ps), np.array(pr)


def validate(size="ci"):
    """Metrics for `jaxsph validate hydrostatic` (CI size dx = 0.02 m; "full": dx = 0.01 m)."""
    from ._validate import metric, run_scene

    cfg, params, state = build(dx=0.02 if size == "ci" else 0.01)
    n_frames, spf = run_plan(cfg, params)
    res = run_scene(cfg, params, state, n_frames, spf)
    ym, ps, pr = pressure_profile(cfg, params, res.state)
    rel = float(np.max(np.abs(ps - pr) / pr))
    nf = cfg.n_fluid
    ke = res.frames["kinetic_energy"]
    x0, y0 = cfg.extra("x0"), cfg.extra("y0")
    pos = res.frames["position"][:, :nf]
    crossed = int(np.sum((pos[..., 0] < x0) | (pos[..., 0] > x0 + cfg.extra("L")) | (pos[..., 1] < y0)))
    common = dict(particles=nf, steps=n_frames * spf, wall_s=res.wall_s + res.compile_s)
    return [
        metric("hydrostatic", "max_rel_pressure_error", rel, 0.0, 0.03, rel_error=rel, **common,
               source="p = rho0 g (H - y); depth bins 3h away from walls and free surface"),
        metric("hydrostatic", "particles_crossing_walls", crossed, 0, 0, **common,
               source="wall faces x = 0, x = W, y = 0"),
        metric("hydrostatic", "kinetic_energy_last_over_first_frame", ke[-1] / ke[0], 0.0, 1.0,
               passed=bool(ke[-1] < ke[0]), **common, source="kinetic energy decays in a still tank"),
    ]
