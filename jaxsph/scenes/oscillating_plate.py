"""Oscillating cantilever plate (Gray, Monaghan & Swift 2001, sec. 6.1).

A plate of free length L and thickness H, clamped at x = 0 (the clamp: ``clamp_layers`` columns
of support particles with zero prescribed velocity to the left of x = 0), starts straight with
the velocity of its first bending mode, v_y(x) = V_f c_s f(x)/f(L),

    f(x) = (cos kx − cosh kx) − Q (sin kx − sinh kx),  Q = (cos kL + cosh kL)/(sin kL + sinh kL),

kL = 1.875, c_s = sqrt(K/ρ0) the bulk sound speed of the linear EOS. Thin-plate theory in plane
strain: ω² = E H² k⁴ / (12 ρ0 (1 − ν²)), T = 2π/ω = 0.2541 s for the reference parameters.
"""
from __future__ import annotations

import math

import numpy as np

from .. import diagnostics
from .. import params as P
from ..config import SolidModel
from ._geometry import lattice
from . import _checks as C
from ._overrides import merge_overrides
from ._plan import ceil as plan_ceil, frames_plan
from ._solid import build_solid

KL = 1.875104068711961  # first root of cos(kL) cosh(kL) = −1

DEFAULTS = dict(n_thick=8, length=0.2, thickness=0.02, E=2.0e6, nu=0.3975, rho=1000.0, vf=0.01,
                clamp_layers=4, margin=0.8, h_factor=1.3, alpha=1.0, beta=0.0, as_epsilon=0.3, artificial_stress=True,
                gradient_correction=True, corrected_momentum=True, dtype="float32", dt=None, safety=1.0, periods=2.2, frames_per_period=40)


RULES = dict(C.SOLID_RULES, n_thick=("int >= 1", "particles across the thickness"),
             length=("> 0", "free plate length [m]"), thickness=("> 0", "plate thickness [m]"),
             E=("> 0", "Young's modulus [Pa]"), nu=("(-1, 0.5)", "Poisson's ratio"), rho=("> 0", "density [kg/m^3]"),
             vf=("finite", "tip speed in units of the bulk sound speed"),
             clamp_layers=("int >= 1", "columns of clamp particles"), margin=("> 0", "room for the swing, x length"),
             corrected_momentum=("bool", ""), periods=("> 0", "run length in theory periods"),
             frames_per_period=("> 0", "output frames per theory period"))


def _merge(overrides):
    o = C.check("oscillating_plate", merge_overrides("oscillating_plate", overrides, DEFAULTS), RULES)
    C.at_least("length", o["length"], o["thickness"] / o["n_thick"], "free plate length [m]",
               lo_text=f"dx = thickness/n_thick = {o['thickness'] / o['n_thick']!r}")
    return o


def mode_shape(x, length):
    k = KL / length
    q = (math.cos(KL) + math.cosh(KL)) / (math.sin(KL) + math.sinh(KL))
    return (np.cos(k * x) - np.cosh(k * x)) - q * (np.sin(k * x) - np.sinh(k * x))


def theory_period(E, nu, rho, thickness, length):
    """Thin-plate (Euler–Bernoulli, plane strain E/(1−ν²)) first-mode period [s]."""
    k = KL / length
    omega = math.sqrt(E * thickness ** 2 * k ** 4 / (12.0 * rho * (1.0 - nu ** 2)))
    return 2.0 * math.pi / omega


def build(**overrides):
    o = _merge(overrides)
    dx = o["thickness"] / o["n_thick"]
    nx = int(round(o["length"] / dx))
    margin = o["margin"] * o["length"]  # room for the swing (tip amplitude ~ V_f c_s/ω)
    x0 = (o["clamp_layers"] + 4) * dx
    y0 = margin + 4 * dx
    plate = lattice(x0, y0, nx, o["n_thick"], dx)
    clamp = lattice(x0 - o["clamp_layers"] * dx, y0, o["clamp_layers"], o["n_thick"], dx)
    sp = P.elastic_solid_params(E=o["E"], nu=o["nu"], rho0=o["rho"], alpha=o["alpha"], beta=o["beta"],
                                as_epsilon=o["as_epsilon"], dtype=o["dtype"])
    c_s = float(sp.eos.c0)  # bulk sound speed sqrt(K/ρ0) of the linear EOS
    vy = o["vf"] * c_s * mode_shape(plate[:, 0] - x0, o["length"]) / mode_shape(o["length"], o["length"])
    vel = np.stack([np.zeros_like(vy), vy], axis=1)
    box = (x0 + o["length"] + 8 * dx, 2 * y0 + o["thickness"])
    tip = int(np.argmin(np.hypot(plate[:, 0] - (x0 + o["length"]), plate[:, 1] - (y0 + 0.5 * o["thickness"]))))
    model = SolidModel(eos="linear", artificial_stress=bool(o["artificial_stress"]),
                       gradient_correction=bool(o["gradient_correction"]),
                       corrected_momentum=bool(o["corrected_momentum"]))
    # periods, frames_per_period (checked by _merge) are the run plan, not the config: see run_plan
    extras = (("x0", x0), ("y0", y0), ("tip", tip), ("c_s", c_s),
              ("period", theory_period(o["E"], o["nu"], o["rho"], o["thickness"], o["length"])))
    return build_solid("oscillating_plate", free=plate, support=clamp, velocity=vel, dx=dx, h_factor=o["h_factor"],
                       box=box, model=model, solid_params=sp, dt=o["dt"], safety=o["safety"], dtype=o["dtype"],
                       extras=extras)


def run_plan(cfg, params, periods=None, frames_per_period=None):
    """(n_frames, steps_per_frame) covering ``periods`` theory periods with ``frames_per_period``
    frames each (defaults: DEFAULTS "periods", "frames_per_period"): ceil(periods × frames_per_period)
    frames of at least a period / frames_per_period (:func:`_plan.frames_plan`)."""
    periods = C.plan_time("periods", DEFAULTS["periods"] if periods is None else periods,
                          "run length in theory periods")
    fpp = C.plan_time("frames_per_period", DEFAULTS["frames_per_period"] if frames_per_period is None
                      else frames_per_period, "output frames per theory period")
    return frames_plan(params, frame_dt=cfg.extra("period") / fpp, n_frames=plan_ceil(periods * fpp))


_SAVES = {}


def make_save(cfg):
    tip = cfg.extra("tip")
    a, b = cfg.phases["solid"]

    def save(params, state):
        return {"position": state.position, "velocity": state.velocity, "density": state.density,
                "tip_y": state.position[a + tip, 1], "kinetic_energy": diagnostics.kinetic_energy(state, slice(a, b))}

    return _SAVES.setdefault(cfg, save)


def oscillation(times, tip_y, y_rest):
    """(period [s], successive peak amplitudes [m]) of the tip's vertical displacement: the period
    from linearly interpolated zero crossings of the same direction."""
    y = np.asarray(tip_y) - y_rest
    t = np.asarray(times)
    s = np.sign(y)
    idx = np.nonzero(s[:-1] * s[1:] < 0)[0]
    tz = t[idx] - y[idx] * (t[idx + 1] - t[idx]) / (y[idx + 1] - y[idx])
    periods = tz[2:] - tz[:-2]  # crossing k to k+2: one full period
    peaks = []
    for lo, hi in zip(idx[:-1], idx[1:]):
        seg = np.abs(y[lo + 1:hi + 1])
        if seg.size:
            peaks.append(float(seg.max()))
    return (float(np.mean(periods)) if len(periods) else float("nan")), np.array(peaks)


CI_N_THICK = 16  # particles across H at CI size (at 8 the period is +10.8 %, see validate)


def validate(size="ci", dtype="float32"):
    """Metrics for `jaxsph validate oscillating_plate`: CI size 16 particles across H ("full": 24),
    over 1.9 periods (three zero crossings of the tip).

    Why 16 and not 8: bending is where the updated-Lagrangian SPH solid is soft at coarse
    resolution. At 8 across the period is +10.8 % (a free–free beam 8 % slow even with the corrected
    momentum), at 16 +4.3 %; the tolerance of 5 % is met from 16 on. tests/test_solid.py keeps the
    8-across plate as a regression check."""

    cfg, params, state = build(n_thick=CI_N_THICK if size == "ci" else 24, dtype=dtype)
    return validate_run(cfg, params, state, periods=1.9)


def validate_run(cfg, params, state, periods=None):
    """The metrics of :func:`validate` for a built plate, run over ``periods`` theory periods
    (default: DEFAULTS "periods")."""
    from .. import driver
    from ._validate import metric

    n_frames, spf = run_plan(cfg, params, periods=periods)
    res = driver.run(cfg, params, state, n_frames=n_frames, steps_per_frame=spf, save_fn=make_save(cfg),
                     progress=False)
    y_rest = float(state.position[cfg.phases["solid"][0] + cfg.extra("tip"), 1])
    period, peaks = oscillation(res.frames["time"], res.frames["tip_y"], y_rest)
    t_ref = cfg.extra("period")
    growth = float(peaks[-1] / peaks[0]) if len(peaks) >= 2 else float("nan")
    common = dict(particles=cfg.n_sph, steps=n_frames * spf, wall_s=res.wall_s + res.compile_s)
    src = "thin-plate theory, plane strain: ω² = E H² k⁴/(12 ρ (1−ν²)), kL = 1.875 (Gray et al. 2001)"
    return [
        metric("oscillating_plate", "first_mode_period", period, t_ref, 0.05, **common, source=src,
               amplitude_over_length=float(peaks[0] / 0.2) if len(peaks) else None),
        metric("oscillating_plate", "last_over_first_half_swing_amplitude", growth, 1.0, 0.0,
               passed=bool(growth <= 1.0 + 1e-3), rel_error=max(growth - 1.0, 0.0), **common,
               source="no energy source in the model: the amplitude must not grow", half_swings=len(peaks)),
    ]
