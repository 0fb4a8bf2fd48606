"""Which model choice moves the crater's maximum plastic strain (issue 12: the paper's ≈ 0.13 at
120 µs against our 0.236 at its dx = 0.06 mm, where the maximum sits under the abrasive).

The abrasive's own crater, without the water: abrasive_impact (the paper's 0.24 mm steel abrasive
at 170 m/s, its speed at contact in the jet, on the paper's OFHC copper at dx = 0.06 mm), 4 µs,
float32, one compiled rollout; each variant changes one traced parameter of the base case: eq. 23's
penetration index χ, the copper's artificial viscosity α = β, the tangential cap μ; one more
compiles the copper's AV as Monaghan's plain Π at α = β = 1 (``av_reconstruction=False``, the
attribution variant of ``awj_impact.plastic_strain_attribution``). One JSON line
per variant (case, particles, steps, wall seconds, max ε_p, crater depth, the energy balance with
the AV heat, and the AV heat's share of the abrasive's lost energy).

    python scripts/plastic_strain_choices.py [--dx 0.06e-3] [--t-end 4e-6]
"""
from __future__ import annotations

import argparse
import json
import time


def main(argv=None) -> int:
    from jaxsph import driver
    from jaxsph.scenes import abrasive_impact as ai

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--dx", type=float, default=0.06e-3)
    ap.add_argument("--t-end", type=float, default=4e-6)
    args = ap.parse_args(argv)
    cfg, params, state = ai.build(dx=args.dx)
    n_frames, spf = ai.run_plan(cfg, params, t_end=args.t_end)
    save = ai.make_save(cfg)

    def with_value(tree, **values):
        return tree._replace(**{k: getattr(tree, k) * 0 + v for k, v in values.items()})

    variants = [("base: chi=0.999, alpha=beta=0.01, mu=0.3", params)]
    variants += [(f"chi={chi}", params._replace(dem=with_value(params.dem, penetration=chi))) for chi in (0.99, 0.9)]
    variants += [(f"alpha=beta={a}", params._replace(solid=with_value(params.solid, alpha=a, beta=a)))
                 for a in (0.1, 1.0)]
    variants += [("mu=0", params._replace(dem=with_value(params.dem, friction=0.0)))]
    runs = [(label, cfg, p, state, save) for label, p in variants]
    plain = ai.build(dx=args.dx, alpha=1.0, beta=1.0, av_reconstruction=False)
    runs.append(("alpha=beta=1, plain Monaghan (av_reconstruction=False)", *plain, ai.make_save(plain[0])))
    for label, cfg, p, state, save in runs:
        t0 = time.perf_counter()
        res = driver.run(cfg, p, state, n_frames=n_frames, steps_per_frame=spf, save_fn=save, progress=False)
        m = ai.impact_metrics(cfg, p, state, res.frames)
        print(json.dumps(dict(case="abrasive_impact[dem]", variant=label, particles=cfg.n_sph, steps=n_frames * spf,
                              wall_s=round(time.perf_counter() - t0, 2), max_plastic_strain=m["max_plastic_strain"],
                              crater_depth_um=m["crater_depth"] * 1e6, balance_with_heat=m["balance_with_heat_end"],
                              av_heat_over_lost=m["av_heat_end"] / m["lost_end"])), flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
