#!/usr/bin/env python3
"""Dam-break sensitivity study: front error and wall time per model variant, as JSON lines.

Front runs (to T = 3.2, T = t sqrt(2g/L)): every combination of
  dx in (0.04, 0.02) [+ 0.01 with --fine] × negative_pressure in (keep, clamp)
  × density_diffusion in (None, molteni),
scored by ``dam_break.front_errors``: Martin & Moyce max relative error (1 <= T <= 3) and
Koshizuka & Oka mean |dZ| (T <= 3.1), for the colour-function front (``front_colour``, as
``jaxsph validate`` scores it) and for the furthest particle (``front``).

Long runs (to T = 8, through the far-wall impact and the plunging wave), one per
negative_pressure setting at --long-dx: fluid particles outside the tank, largest wall
(dummy-particle) pressure (over rho0 g 2L and over the water-hammer scale that `jaxsph validate`
bounds) and smallest fluid EOS pressure over rho0 g 2L.

A run that goes unstable reports {"error": ...} instead of metrics. Everything else in the
scene stays at its defaults (scenes/dam_break.py DEFAULTS).

    python scripts/dam_break_study.py                     # dx 0.04 and 0.02 (minutes on a CPU)
    python scripts/dam_break_study.py --fine              # adds dx = 0.01 (long)
    python scripts/dam_break_study.py --dx 0.04 --long-dx 0.04   # smoke check
"""
from __future__ import annotations

import argparse
import dataclasses
import itertools
import json
import sys
import time

import numpy as np

from jaxsph import integrate
from jaxsph.physics import make_pressure
from jaxsph.scenes import dam_break

NEGATIVE_PRESSURE = ("keep", "clamp")
DENSITY_DIFFUSION = (None, "molteni")


def emit(record: dict) -> None:
    print(json.dumps(record, default=str), flush=True)


def _run(overrides: dict, T_end: float, frames_per_chunk: int):
    cfg, params, state = dam_break.build(**overrides)
    n_frames, spf = dam_break.run_plan(cfg, params, T_end=T_end)
    t0 = time.perf_counter()
    res = integrate.run(cfg, params, state, n_frames=n_frames, steps_per_frame=spf,
                        frames_per_chunk=frames_per_chunk, save_fn=dam_break.make_save(cfg), progress=False)
    run_info = {"particles": cfg.n_fluid, "total_particles": cfg.n_sph, "steps": n_frames * spf,
                "dt": float(params.dt), "wall_s": round(res.wall_s, 3), "compile_s": round(res.compile_s, 3),
                "elapsed_s": round(time.perf_counter() - t0, 3), "recomputed_chunks": res.recomputed_chunks,
                "K": int(res.nbrs.sph.idx.shape[1])}
    return cfg, params, res, run_info


def front_case(dx, negative_pressure, density_diffusion, T_end, frames_per_chunk) -> dict:
    overrides = dict(dx=dx, negative_pressure=negative_pressure, density_diffusion=density_diffusion)
    record = {"study": "front", **overrides, "T_end": T_end}
    try:
        cfg, params, res, info = _run(overrides, T_end, frames_per_chunk)
    except integrate.SimulationError as e:
        return {**record, "error": str(e)}
    # As `jaxsph validate`: front = the c = 0.5 colour-function interface along the bed; the
    # furthest particle's front is reported beside it.
    mm, ko = dam_break.front_errors(*dam_break.front_colour(cfg, params, res.frames))
    mm_p, ko_p = dam_break.front_errors(*dam_break.front(cfg, res.frames))
    return {**record, "martin_moyce_max_rel_error": mm, "koshizuka_oka_mean_abs_dZ": ko,
            "martin_moyce_max_rel_error_particle_front": mm_p, "koshizuka_oka_mean_abs_dZ_particle_front": ko_p,
            **info}


def _without_clamp(cfg):
    """Same config with negative_pressure="keep": the raw EOS pressure of the fluid."""
    fluid = dataclasses.replace(cfg.physics.fluid, negative_pressure="keep")
    return cfg.replace(physics=dataclasses.replace(cfg.physics, fluid=fluid))


def long_case(dx, negative_pressure, T_end, frames_per_chunk) -> dict:
    overrides = dict(dx=dx, negative_pressure=negative_pressure)
    record = {"study": "long", **overrides, "density_diffusion": dam_break.DEFAULTS["density_diffusion"],
              "T_end": T_end}
    try:
        cfg, params, res, info = _run(overrides, T_end, frames_per_chunk)
    except integrate.SimulationError as e:
        return {**record, "error": str(e)}
    nf = cfg.n_fluid
    x0, y0, L = cfg.extra("x0"), cfg.extra("y0"), cfg.extra("L")
    pos = res.frames["position"][:, :nf]
    outside = ((pos[..., 0] < x0) | (pos[..., 0] > x0 + cfg.extra("tank_width"))
               | (pos[..., 1] < y0) | (pos[..., 1] > y0 + cfg.extra("wall_height")))  # [F, nf]
    p_scale = float(params.fluid.eos.rho0) * dam_break.G * 2 * L
    eos_pressure = make_pressure(_without_clamp(cfg))
    p_min = min(float(np.min(np.asarray(eos_pressure(params, rho))[:nf])) for rho in res.frames["density"])
    return {**record,
            "fluid_particles_ever_outside_tank": int(np.sum(outside.any(axis=0))),
            "fluid_particles_outside_tank_last_frame": int(np.sum(outside[-1])),
            "particle_frames_outside_tank": int(np.sum(outside)),
            "max_wall_pressure_over_rho_g_2L": float(np.max(res.frames["wall_p_max"])) / p_scale,
            # the scale `jaxsph validate` bounds: water hammer rho0 c0 v, v = Ritter front speed 2 sqrt(2 g L)
            "max_wall_pressure_over_water_hammer": float(np.max(res.frames["wall_p_max"]))
            / (float(params.fluid.eos.rho0) * float(params.fluid.eos.c0) * 2 * np.sqrt(2 * dam_break.G * L)),
            "min_fluid_eos_pressure_over_rho_g_2L": p_min / p_scale,
            "front_Z_at_T3": float(np.interp(3.0, *dam_break.front_colour(cfg, params, res.frames))),
            **info}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--dx", default="0.04,0.02", help="comma-separated dx (units of L) for the front runs")
    ap.add_argument("--fine", action="store_true", help="add dx = 0.01 to the front runs")
    ap.add_argument("--T-end", type=float, default=3.2, help="end time of the front runs (T)")
    ap.add_argument("--long-dx", type=float, default=0.02, help="dx of the long runs")
    ap.add_argument("--long-T-end", type=float, default=8.0, help="end time of the long runs (T)")
    ap.add_argument("--no-long", action="store_true", help="skip the long runs")
    ap.add_argument("--no-front", action="store_true", help="skip the front runs")
    ap.add_argument("--frames-per-chunk", type=int, default=10,
                    help="frames per compiled chunk (a frame is frame_dT = 0.1 of T)")
    args = ap.parse_args(argv)
    dxs = [float(v) for v in args.dx.split(",") if v] + ([0.01] if args.fine else [])

    if not args.no_front:
        for dx, neg, dd in itertools.product(dxs, NEGATIVE_PRESSURE, DENSITY_DIFFUSION):
            emit(front_case(dx, neg, dd, args.T_end, args.frames_per_chunk))
    if not args.no_long:
        for neg in NEGATIVE_PRESSURE:
            emit(long_case(args.long_dx, neg, args.long_T_end, args.frames_per_chunk))
    return 0


if __name__ == "__main__":
    sys.exit(main())
