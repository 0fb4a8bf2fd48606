"""Colliding rubber rings (Gray, Monaghan & Swift 2001, sec. 6.3): the standard hard case for
tensile instability in elastic SPH.

Two rings (inner radius 0.03, outer 0.04, centres ±0.041 apart from the middle) of a rubber-like
solid (E = 1e7, ν = 0.3975, ρ = 1, the original's consistent units) move towards each other at
0.059 c_s each, c_s = sqrt(K/ρ0). With the artificial stress (ε = 0.3, n = 4, Δp = dx) they
bounce back intact; without it the tension that follows the impact fragments them.
"""
from __future__ import annotations


import numpy as np

from .. import diagnostics
from .. import params as P
from ..config import SolidModel
from . import _checks as C
from ._overrides import merge_overrides
from ._solid import annulus, build_solid, fragments, time_plan

DEFAULTS = dict(dx=1.0e-3, r_in=0.03, r_out=0.04, offset=0.041, E=1.0e7, nu=0.3975, rho=1.0, speed=0.059,
                h_factor=1.3, alpha=1.0, beta=1.0, as_epsilon=0.3, artificial_stress=True,
                gradient_correction=True, corrected_momentum=False, dtype="float32", dt=None, safety=1.0, t_end=3.5e-4, n_frames=35)


RULES = dict(C.SOLID_RULES, dx=("> 0", "particle spacing [m]"), r_in=(">= 0", "inner ring radius [m]"),
             r_out=("> 0", "outer ring radius [m]"), offset=("> 0", "distance of each ring's centre from the middle [m]"),
             E=("> 0", "Young's modulus"), nu=("(-1, 0.5)", "Poisson's ratio"), rho=("> 0", "density"),
             speed=("finite", "ring speed in units of the bulk sound speed"), corrected_momentum=("bool", ""),
             t_end=("> 0", "end time of the run [s]"), n_frames=("int >= 1", "number of output frames"))


def _merge(overrides):
    o = C.check("colliding_rings", merge_overrides("colliding_rings", overrides, DEFAULTS), RULES)
    C.at_least("r_out", o["r_out"], o["r_in"] + o["dx"], "outer ring radius [m]; the ring needs a particle across",
               lo_text=f"r_in + dx = {o['r_in'] + o['dx']!r}")
    C.at_least("offset", o["offset"], o["r_out"], "half the distance of the ring centres [m]; the rings must not overlap",
               lo_text=f"r_out = {o['r_out']!r}")
    return o


def build(**overrides):
    o = _merge(overrides)
    dx = o["dx"]
    margin = 1.5 * o["r_out"]  # room for the rebound
    cx = o["offset"] + o["r_out"] + margin
    cy = o["r_out"] + 0.5 * margin
    left = annulus(cx - o["offset"], cy, o["r_in"], o["r_out"], dx)
    right = annulus(cx + o["offset"], cy, o["r_in"], o["r_out"], dx)
    sp = P.elastic_solid_params(E=o["E"], nu=o["nu"], rho0=o["rho"], alpha=o["alpha"], beta=o["beta"],
                                as_epsilon=o["as_epsilon"], dtype=o["dtype"])
    c_s = float(sp.eos.c0)  # bulk sound speed sqrt(K/ρ0) of the linear EOS
    v = o["speed"] * c_s
    vel = np.concatenate([np.tile([v, 0.0], (len(left), 1)), np.tile([-v, 0.0], (len(right), 1))])
    model = SolidModel(eos="linear", artificial_stress=bool(o["artificial_stress"]),
                       gradient_correction=bool(o["gradient_correction"]),
                       corrected_momentum=bool(o["corrected_momentum"]))
    box = (2 * cx, 2 * cy)
    # t_end, n_frames (checked by _merge) are the run plan, not the config: see run_plan
    extras = (("n_left", len(left)), ("speed", v), ("c_s", c_s))
    return build_solid("colliding_rings", free=np.concatenate([left, right]), velocity=vel, dx=dx,
                       h_factor=o["h_factor"], box=box, model=model, solid_params=sp, dt=o["dt"],
                       safety=o["safety"], dtype=o["dtype"], extras=extras)


def run_plan(cfg, params, t_end=None, n_frames=None):
    """(n_frames, steps_per_frame) covering ``t_end`` [s] (defaults: DEFAULTS "t_end", "n_frames")."""
    return time_plan(DEFAULTS, params, t_end, n_frames)


_SAVES = {}


def make_save(cfg):
    nl = cfg.extra("n_left")

    def save(params, state):
        m, v = state.mass, state.velocity
        left_vx = (m[:nl] @ v[:nl, 0]) / m[:nl].sum()
        return {"position": state.position, "velocity": state.velocity, "density": state.density,
                "left_ring_vx": left_vx, "momentum": diagnostics.linear_momentum(state),
                "kinetic_energy": diagnostics.kinetic_energy(state)}

    return _SAVES.setdefault(cfg, save)


def outcome(cfg, frames, link=1.5):
    """Pieces (connected at ``link`` × dx) in the last frame, the left ring's centre-of-mass
    velocity at the end over its initial one, and the largest |total momentum| over m|v0|."""
    pos = frames["position"][-1]
    pieces = fragments(pos, link * cfg.dx)
    vx = frames["left_ring_vx"]
    m_total = cfg.n_sph * cfg.dx ** 2 * 1.0
    mom = np.abs(frames["momentum"]).max() / (0.5 * m_total * cfg.extra("speed"))
    return dict(pieces=pieces, rebound=float(vx[-1] / cfg.extra("speed")), momentum=float(mom))


def validate(size="ci", dtype="float32"):
    """Metrics for `jaxsph validate colliding_rings`: the rings with and without artificial stress
    (CI: dx = 1 mm, 10 particles across the ring; "full": 0.5 mm)."""
    from .. import driver
    from ._validate import metric

    out = []
    for with_as in (True, False):
        cfg, params, state = build(dx=1.0e-3 if size == "ci" else 0.5e-3, dtype=dtype, artificial_stress=with_as)
        n_frames, spf = run_plan(cfg, params)
        try:
            res = driver.run(cfg, params, state, n_frames=n_frames, steps_per_frame=spf,
                             save_fn=make_save(cfg), progress=False)
            o = outcome(cfg, res.frames)
            wall = res.wall_s + res.compile_s
        except driver.SimulationError as e:  # blown apart: counts as fragmented
            o, wall = dict(pieces=cfg.n_sph, rebound=float("nan"), momentum=float("nan"), error=str(e)), 0.0
        common = dict(particles=cfg.n_sph, steps=n_frames * spf, wall_s=wall)
        tag = "with_artificial_stress" if with_as else "without_artificial_stress"
        src = "Gray, Monaghan & Swift 2001: intact with artificial stress, fragmented without"
        if with_as:
            out += [metric("colliding_rings", f"pieces_{tag}", o["pieces"], 2, 0.0, **common, source=src +
                           "; pieces = connected sets at 1.5 dx"),
                    metric("colliding_rings", "left_ring_velocity_end_over_start", o["rebound"], -1.0, 1.0,
                           passed=bool(o["rebound"] < 0), rel_error=abs(o["rebound"] + 1.0), **common,
                           source="the rings bounce back: the centre-of-mass velocity reverses"),
                    metric("colliding_rings", "max_total_momentum_over_ring_momentum", o["momentum"], 0.0, 1e-4,
                           rel_error=o["momentum"], **common, source="momentum conservation (no external force)")]
        else:
            out.append(metric("colliding_rings", f"pieces_{tag}", o["pieces"], 2, 0.0, passed=bool(o["pieces"] > 2),
                              rel_error=abs(o["pieces"] - 2) / 2, **common,
                              source=src + "; passes when the instability shows (> 2 pieces)"))
    return out
