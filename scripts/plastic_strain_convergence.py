"""Does the copper's maximum plastic strain converge as dx halves? (issue 12: the paper's ≈ 0.13 at
its dx = 0.06 mm; our particle maximum at 120 µs of the jet grows 0.239 / 0.297 / 0.359 over
dx = 0.06 / 0.045 / 0.03 mm.)

The abrasive's own impact without the water, where the maximum sits (abrasive_impact: the paper's
0.24 mm steel abrasive at 170 m/s, its speed at contact in the jet, on OFHC copper), 4 µs, float32,
at each dx. Per dx one JSON line: particles, steps, wall seconds, the particle maximum of ε_p and
where it is, the maximum of ε_p read at fixed physical lengths (``diagnostics.kernel_average``: the
cubic spline at h = 75 µm, the paper's 1.25 × 0.06 mm, and at 2 × that), the crater depth and the
plastic work. A maximum that is a property of the continuum field converges at a fixed length; the
particle maximum of a contact's surface row need not.

    python scripts/plastic_strain_convergence.py [--dx-values 0.06e-3 0.045e-3 0.03e-3] [--t-end 4e-6]
        [--set gradient_correction=true friction=0 ...]
"""
from __future__ import annotations

import argparse
import json
import math
import time

def run(dx: float, t_end: float, **overrides) -> dict:
    import numpy as np

    from jaxsph import diagnostics, driver
    from jaxsph.scenes import abrasive_impact as ai
    from jaxsph.scenes.awj_impact import PAPER_H

    cfg, params, state = ai.build(dx=dx, **overrides)
    n_frames, spf = ai.run_plan(cfg, params, t_end=t_end)
    t0 = time.perf_counter()
    res = driver.run(cfg, params, state, n_frames=n_frames, steps_per_frame=spf, save_fn=ai.make_save(cfg),
                     progress=False)
    wall = time.perf_counter() - t0
    m = ai.impact_metrics(cfg, params, state, res.frames)
    eps = np.asarray(res.state.solid.plastic_strain, np.float64)
    s0, s1 = cfg.solid_range
    pos = np.asarray(res.state.position)[s0:s1]
    i = int(np.argmax(eps))
    rec = dict(case="abrasive_impact[dem]", dx=dx, **overrides, particles=cfg.n_sph, steps=n_frames * spf, wall_s=round(wall, 2),
               t_end_us=t_end * 1e6, max_plastic_strain=float(eps[i]),
               max_at_depth_over_dx=float((cfg.extra("y_top") - pos[i, 1]) / dx),
               max_at_x_over_dx=float((pos[i, 0] - float(np.asarray(state.dem.position)[0, 0])) / dx),
               crater_depth_um=m["crater_depth"] * 1e6, plastic_work_J_per_m=m["plastic_work_end"],
               av_heat_over_abrasive_loss=m["av_heat_end"] / m["lost_end"])
    for f in (1.0, 2.0):
        avg = diagnostics.solid_field_at_length(cfg, res.state, eps, f * PAPER_H)
        rec[f"max_plastic_strain_at_{f:g}_paper_h"] = float(np.nanmax(avg))
    return rec


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--dx-values", type=float, nargs="+", default=[0.06e-3, 0.045e-3, 0.03e-3])
    ap.add_argument("--t-end", type=float, default=4e-6)
    ap.add_argument("--set", nargs="*", default=[], metavar="KEY=VALUE",
                    help="abrasive_impact overrides (JSON values), e.g. gradient_correction=true friction=0")
    args = ap.parse_args(argv)
    for dx in args.dx_values:
        if not (math.isfinite(dx) and dx > 0):
            raise ValueError(f"--dx-values: {dx!r}: must be a finite number > 0 [m]")
    overrides = {}
    for item in args.set:
        key, sep, value = item.partition("=")
        if not sep:
            raise ValueError(f"--set {item!r}: must be KEY=VALUE")
        overrides[key] = json.loads(value)
    for dx in args.dx_values:
        print(json.dumps(run(dx, args.t_end, **overrides)), flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
