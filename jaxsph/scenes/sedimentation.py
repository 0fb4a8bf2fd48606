"""Single-particle sedimentation (the paper's case 1, Table 3).

A DEM disk (d = 2.5 mm, ρ_p = 1250 kg/m³) released from rest 0.04 m above the bed of a
0.04 × 0.06 m water tank (μ_f = 0.01 Pa s) falls under gravity, buoyancy (eq. 25) and drag
(eqs. 27–28), and comes to rest on the DEM line wall at the bottom. Fluid: dx = 1 mm,
h = 1.25 dx, h_c = 2.5 d, three layers of dynamic dummy particles; DEM line walls on the three
faces of the water area (sec. 4.1).

Sound speed (``sound``):

* ``"physical"``: the paper's setting, Mie–Grüneisen water (eq. 8, Table 1) with c0 = 1480 m/s
  and Δt = 2.5e-7 s (3.2 million steps to t = 0.8 s).
* ``"low_mach"`` (default): linear EOS with an artificial c0 (default 20 m/s, ≈ 26 sqrt(g H) and
  ≈ 400 × the terminal velocity, so density varies by gH/c0² ≈ 0.15 % and the flow Mach number
  is ~0.003). Δt then follows the CFL bound (~1e-5 s at dx = 1 mm): 2 orders of magnitude fewer
  steps. What it costs in accuracy is measured by scripts/sedimentation_speed_vs_error.py.

Artificial viscosity is off (α = 0) by default: its equivalent kinematic viscosity
ν_AV ≈ α h c0 / 8 (2D) with c0 = 1480 m/s and α = 0.01 is 2.3e-3 m²/s, 230 × the physical
ν = 1e-5 m²/s (and still 3 × at c0 = 20 m/s). The laminar (Lo & Shao) viscosity with the real
μ_f and a Molteni δ-term on density keep the run stable instead; ``validate`` reports ν_AV/ν.

Contact constants (the paper gives none): k_n = 1e5 N/m² (per unit depth), e = 0.5 (realised by
the clipped contact, dem.clipped_damping_ratio), k_t = k_n/3 with the normal contact's damping
ratio, μ = 0.3: the contact time 6.7e-4 s is ≥ 10 Δt for every setting here and the overlap at
the 0.05 m/s impact is ~1 % of R. The disk's density is ``params.dem.density`` (the step's mass
m = ρ_p π R²), so a run's metrics, gradients and fits all see the same ρ_p.

Reference ("oracle"): Newton's law for the disk with gravity, buoyancy ρ_f V g and the same drag
law (``coupling.drag_model``: eq. 28's dilute branch with C_d of ``coupling.drag_law``, or
Beetstra et al. 2007) in quiescent fluid,
m dv/dt = −(m − ρ_f V) g + f_d(−v, ε), integrated by RK4 (:func:`reference_velocity`) — the
single-particle solution unresolved SPH–DEM/CFD–DEM models are validated against
(Robinson, Ramaioli & Luding 2014). ε is the porosity the disk sees in the run (≈ 0.97).
"""
from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np

from .. import coupling, driver, params as P
from ..config import CouplingModel, DemModel
from ..kernels import get_kernel
from ..state import make_dem_state, make_state
from . import _checks as C, _tank as T
from ._overrides import merge_overrides
from ._plan import frames_plan

G = 9.81

DEFAULTS = dict(dx=1.0e-3, width=0.04, depth=0.06, release_height=0.04, release_x=0.02, diameter=2.5e-3,
                rho_p=1250.0, rho_f=1000.0, mu=0.01, h_factor=1.25, hc_factor=2.5, sound="low_mach", c0=20.0,
                alpha=0.0, delta=0.1, k_n=1.0e5, restitution=0.5, friction=0.3, drag_law="dallavalle",
                porosity_exponent="wen_yu", drag_model="eq28", cd=1.0, layers=3, dtype="float32", dt=None, t_end=1.3,
                frame_dt=0.005)

SOUND = ("low_mach", "physical")


RULES = dict(
    C.FLUID_RULES, dx=("> 0", "particle spacing [m]"), width=("> 0", "tank width [m]"), depth=("> 0", "water depth [m]"),
    release_height=("> 0", "height of the disk centre above the bed [m]"),
    release_x=("> 0", "x of the disk centre from the left wall [m]"), diameter=("> 0", "disk diameter [m]"),
    rho_p=("> 0", "disk density [kg/m^3]"), rho_f=("> 0", "fluid density [kg/m^3]"),
    mu=("> 0", "fluid dynamic viscosity [Pa s]; the drag law's Reynolds number divides by it"),
    hc_factor=("> 0", "h_c = hc_factor d"), sound=("choice", ""), c0=("> 0", "artificial sound speed [m/s]"),
    k_n=("dem", ""), restitution=("dem", ""), friction=("dem", ""),
    drag_law=("choice", ""), porosity_exponent=("choice", ""), drag_model=("choice", ""), cd=(">= 0", "drag coefficient of drag_law='constant'"),
    t_end=("> 0", "end time of the run [s]"), frame_dt=("> 0", "time between frames [s]"))
del RULES["beta"], RULES["eos"], RULES["density_diffusion"], RULES["negative_pressure"], RULES["viscosity"]


def _merge(overrides):
    o = merge_overrides("sedimentation", overrides, DEFAULTS)
    if o["sound"] not in SOUND:
        raise ValueError(f"sound: unknown value {o['sound']!r}; valid: {list(SOUND)}")
    o = C.check("sedimentation", o, RULES)
    for key in ("width", "depth"):
        C.at_least(key, o[key], o["dx"], "tank width / water depth [m]", lo_text=f"dx = {o['dx']!r}")
    return o


def build(**overrides):
    """(cfg, params, state). ``sound="physical"`` uses Mie–Grüneisen water with c0 = 1480 m/s and
    the paper's Δt = 2.5e-7 s (unless ``dt`` is given); ``"low_mach"`` a linear EOS with ``c0``."""
    o = _merge(overrides)
    dx, dtype = float(o["dx"]), o["dtype"]
    d = float(o["diameter"])
    h_c = o["hc_factor"] * d
    width, depth = float(o["width"]), float(o["depth"])
    # the shared tank (scenes/_tank.py), its box margin wide enough for the coupling kernel (h_c)
    tank = T.tank_geometry(water_width=width, water_height=depth, tank_width=width, wall_height=depth + 0.25 * width,
                           dx=dx, h_factor=o["h_factor"], layers=o["layers"], reach=h_c)
    x0, y0 = tank.x0, tank.y0

    physical = o["sound"] == "physical"
    eos = "mie_gruneisen" if physical else "linear"
    rho0 = float(o["rho_f"])
    c0 = 1480.0 if physical else float(o["c0"])
    walls_dem = (((x0, y0), (0.0, 1.0)), ((x0, y0), (1.0, 0.0)), ((x0 + width, y0), (-1.0, 0.0)))
    physics = T.water_physics(
        eos=eos, viscosity="lo_shao", alpha=o["alpha"], beta=0.0,
        density_diffusion="molteni" if o["delta"] > 0 else None, negative_pressure="keep", layers=tank.layers,
        dem=DemModel(walls=walls_dem, damping="restitution", clip_attraction=True, friction=True),
        coupling=CouplingModel(drag_law=o["drag_law"], porosity_exponent=o["porosity_exponent"],
                               drag_model=o["drag_model"]))
    cfg = T.tank_config(tank, name="sedimentation", physics=physics, dtype=dtype, h_c=float(h_c), n_points=1,
                        extras=(("x0", x0), ("y0", y0), ("width", width), ("depth", depth), ("sound", o["sound"]),
                                ("diameter", d), ("release_height", float(o["release_height"]))))
    prm = T.water_params(eos=eos, rho0=rho0, c0=c0, mu=o["mu"], alpha=o["alpha"], beta=0.0, delta=o["delta"],
                         dtype=dtype, g=G,
                         dem=P.dem_params(k_n=o["k_n"], restitution=o["restitution"], friction=o["friction"],
                                          density=o["rho_p"], dtype=dtype),
                         coupling=P.coupling_params(cd=o["cd"], dtype=dtype))

    disk = make_dem_state([[x0 + o["release_x"], y0 + o["release_height"]]], 0.5 * d, o["rho_p"],
                          n_walls=len(walls_dem), dtype=dtype)
    # Locally averaged density ρ̄ = ε ρ (eq. 4) with ρ carrying the hydrostatic pressure (the side
    # walls stay at ρ0, the bed under the water carries the column).
    rho_f, rho_w = T.hydrostatic_start(tank, eos, rho0, c0, G, left_wall=False)
    fluid_pos, wall_pos = tank.fluid_pos, tank.wall_pos
    kernel = get_kernel("cubic_spline")
    r2 = np.sum((fluid_pos - np.asarray(disk.position)) ** 2, axis=1)
    eps = 1.0 - np.asarray(kernel.w(jnp.asarray(r2), h_c, 2)) * math.pi * (0.5 * d) ** 2
    # Fluid mass m_a = ε_a ρ0 dx²: each particle's volume m_a/ρ̄_a is then its lattice cell, so the
    # SPH sums are consistent from the start (with a uniform mass the P/ρ̄² terms would see a
    # spurious ∇ε force proportional to the absolute pressure).
    mass = np.concatenate([eps * rho0 * dx ** 2, np.full(len(wall_pos), rho0 * dx ** 2)])
    state = make_state(np.concatenate([fluid_pos, wall_pos]), 0.0, np.concatenate([eps * rho_f, rho_w]),
                       mass, dtype, dem=disk)
    dt = o["dt"] if o["dt"] is not None else (2.5e-7 if physical else None)  # Table 3; None: stable Δt
    return cfg, C.finish(cfg, prm, state, dt), state


def run_plan(cfg, params, t_end=None, frame_dt=None):
    """(n_frames, steps_per_frame) covering t_end with a frame every frame_dt [s]
    (:func:`_plan.frames_plan`). Default t_end (:func:`default_t_end`):
    DEFAULTS["t_end"] (1.3 s), or 1.35 × the estimated time to reach the bed where that is later (a
    lighter or smaller disk), so the run covers the fall and the rest on the bed whatever the disk.
    Estimate: (fall height to gap 0.1 R)/v_t + v_t/g' with v_t = :func:`terminal_velocity` at ε = 1
    and g' = g (1 − ρ_f/ρ_p), the lag of the exponential approach to v_t (0.913 s for the defaults,
    :func:`reference_arrival` 0.912 s)."""
    t_end = C.plan_time("t_end", default_t_end(cfg, params) if t_end is None else t_end)
    frame_dt = C.plan_time("frame_dt", DEFAULTS["frame_dt"] if frame_dt is None else frame_dt,
                           "time between frames [s]")
    return frames_plan(params, t_end=t_end, frame_dt=frame_dt)


def default_t_end(cfg, params):
    """:func:`run_plan`'s default end time [s]: max(DEFAULTS["t_end"], 1.35 × the estimated fall)."""
    rho_p, d, g = disk_properties(cfg, params)
    v_t = terminal_velocity(cfg, params)
    g_eff = g * (1.0 - float(params.fluid.eos.rho0) / rho_p)
    fall = (float(cfg.extra("release_height")) - 0.55 * d) / v_t + v_t / g_eff
    return max(DEFAULTS["t_end"], 1.35 * fall)


def save_disk(params, state):
    """Per-frame output of the disk only (what validation and calibration need)."""
    d = state.dem
    return {"dem_position": d.position, "dem_velocity": d.velocity, "dem_omega": d.omega, "dem_radius": d.radius,
            "dem_fluid_force": d.fluid_force, "dem_porosity": d.porosity, "dem_fluid_velocity": d.fluid_velocity}


def make_save(cfg):
    """Per-frame output: SPH fields and the disk."""

    def save(params, state):
        out = {"position": state.position, "velocity": state.velocity, "density": state.density}
        out.update(save_disk(params, state))
        return out

    return save


# ---- the single-particle reference ----------------------------------------------------------

def _drag_model(cfg):
    return cfg.physics.coupling


_DRAG_Y = {}


def _drag_y(model):
    """Jitted y-drag f_d,y(v_y) [N/m] of one disk at rest fluid, ``f(cp, porosity, v_y, d, ρ_f, μ_f)``
    (the model's own :func:`jaxsph.coupling.drag_force`): one compile per drag model and dtype, then
    ~10 µs a call for the host-side RK4 and bisection below (eagerly, one call took ~5 ms)."""
    f = _DRAG_Y.get(model)
    if f is None:
        def one(cp, porosity, vy, d, rho_f, mu):
            u = jnp.stack([jnp.zeros_like(vy), vy])[None]
            return coupling.drag_force(model, cp, porosity[None], u, d[None], rho_f, mu)[0, 1]

        f = _DRAG_Y[model] = jax.jit(one)
    return f


def disk_properties(cfg, params, rho_p=None, diameter=None):
    """(ρ_p [kg/m³], d [m], g [m/s²]) of the run: ρ_p = ``params.dem.density`` (what the step's
    mass m = ρ_p π R² follows), d = the build's diameter (``cfg.extra("diameter")``; fall_metrics
    passes the run's 2 state.dem.radius), g = −params.gravity_y. Given values win."""
    if rho_p is None:
        if params.dem is None or params.dem.density is None:
            raise ValueError("params.dem.density is None: pass rho_p (the disk density, kg/m³)")
        rho_p = float(np.asarray(params.dem.density).reshape(-1)[0])
    if diameter is None:
        diameter = float(cfg.extra("diameter"))
    return float(rho_p), float(diameter), -float(np.asarray(params.gravity)[1])


def reference_velocity(cfg, params, t, porosity=1.0, rho_p=None, diameter=None):
    """v_y(t) [len(t)] of the disk in quiescent, unbounded fluid: m dv/dt = −(m − ρ_f V) g + f_d,
    f_d by :func:`jaxsph.coupling.drag_force` (the model's own law) at ``porosity``; RK4 on a
    step 1/50 of the particle relaxation time (host side, float64). ρ_p, d and g are the run's
    (:func:`disk_properties`), ρ_f, μ_f and the drag constants its params'."""
    o_rho_p, d, g = disk_properties(cfg, params, rho_p, diameter)
    rho_f, mu = float(params.fluid.eos.rho0), float(params.fluid.mu)
    cp = params.coupling
    vol = 0.25 * math.pi * d * d
    m = o_rho_p * vol
    drag = _drag_y(_drag_model(cfg))

    def accel(v):
        f = float(drag(cp, porosity, -v, d, rho_f, mu))  # slip u = u_f − v = −v
        return float(-(m - rho_f * vol) * g / m + f / m)

    t = np.asarray(t, np.float64)
    tau = m / (3 * math.pi * mu) if mu > 0 else 0.01
    dt = min(tau / 50.0, 1e-3)
    n = int(math.ceil(t.max() / dt)) + 1
    ts = np.arange(n + 1) * dt
    vs = np.zeros(n + 1)
    v = 0.0
    for k in range(n):
        a1 = accel(v)
        a2 = accel(v + 0.5 * dt * a1)
        a3 = accel(v + 0.5 * dt * a2)
        a4 = accel(v + dt * a3)
        v = v + dt * (a1 + 2 * a2 + 2 * a3 + a4) / 6.0
        vs[k + 1] = v
    return np.interp(t, ts, vs)


def terminal_velocity(cfg, params, porosity=1.0, rho_p=None, diameter=None):
    """|v_t| solving (m − ρ_f V) g = |f_d(v_t, ε)| by bisection (host side; ρ_p, d, g: the run's,
    :func:`disk_properties`)."""
    rho_p, d, g = disk_properties(cfg, params, rho_p, diameter)
    rho_f, mu = float(params.fluid.eos.rho0), float(params.fluid.mu)
    cp = params.coupling
    vol = 0.25 * math.pi * d * d
    weight = (rho_p - rho_f) * vol * g
    drag_y = _drag_y(_drag_model(cfg))

    def drag(v):
        return float(drag_y(cp, porosity, v, d, rho_f, mu))

    lo, hi = 0.0, 10.0
    for _ in range(80):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if drag(mid) < weight else (lo, mid)
    return 0.5 * (lo + hi)


def _arrival(t, y, radius):
    """First time the gap y − R to the bed falls below 0.1 R (nan if never)."""
    below = np.nonzero(y - radius < 0.1 * radius)[0]
    return float(t[below[0]]) if len(below) else float("nan")


def reference_arrival(cfg, params, porosity=1.0, rho_p=None, diameter=None, t0=0.0, y0=None, t_max=None):
    """Time [s] at which the reference disk (:func:`reference_velocity`, released from rest at
    t = 0) reaches gap < 0.1 R, starting from height ``y0`` above the bed at ``t0`` (default: the
    build's release height at t = 0); searched up to ``t_max`` (default: twice the fall at v_t + 0.2 s)."""
    _, d, _ = disk_properties(cfg, params, rho_p, diameter)
    y0 = float(cfg.extra("release_height")) if y0 is None else y0
    if t_max is None:
        t_max = t0 + 2.0 * y0 / terminal_velocity(cfg, params, porosity, rho_p, d) + 0.2
    t_fine = np.linspace(t0, t_max, 20001)
    v_fine = reference_velocity(cfg, params, t_fine, porosity=porosity, rho_p=rho_p, diameter=d)
    y_fine = y0 + np.concatenate([[0.0], np.cumsum(0.5 * (v_fine[1:] + v_fine[:-1]) * np.diff(t_fine))])
    return _arrival(t_fine, y_fine, 0.5 * d)


SMOOTH_S = 0.02  # [s] moving-average window for velocity histories (≈ half the drag relaxation time)


def _smooth(t, v, window=SMOOTH_S):
    """Centred moving average over ``window`` seconds (frames equally spaced)."""
    if len(t) < 2:
        return v
    k = max(1, int(round(window / float(t[1] - t[0]))))
    if k <= 1:
        return v
    kernel = np.ones(k) / k
    pad = np.pad(v, (k // 2, k - 1 - k // 2), mode="edge")
    return np.convolve(pad, kernel, mode="valid")


def fall_metrics(cfg, params, frames):
    """Terminal velocity, history error and arrival time of a run against the reference (host side).

    Two velocities are compared with the single-particle reference v_ref(t):

    * the slip velocity u_f − v (u_f: the Shepard fluid velocity at the disk), the argument of the
      drag law — what "the terminal velocity for the drag law used" constrains;
    * the disk velocity v against the tank. It is lower than the slip velocity by the upward
      counter-flow of the fluid the disk displaces through its own smoothing region (u_f ≈ +0.02 v_t
      here), a property of the unresolved model with h_c = 2.5 d.

    fall window: from release until the gap to the bed is below h_c (the bed then slows the disk
    through the fluid, which the unbounded reference cannot know; the paper's "second place",
    0.60–0.74 s). terminal: mean over the fall window after v_ref reaches 95 % of v_t.
    history: max |v̂ − v̂_ref| / v_t over the fall window, v̂ = a 0.02 s moving average (the disk
    velocity carries the acoustic noise of the weakly compressible fluid, ±5 % frame to frame at
    the CI size; the window is shorter than the drag relaxation time ≈ 0.045 s, so it does not
    hide a wrong acceleration phase). arrival: first frame with gap < 0.1 R (reference: the same
    on the integrated v_ref). ε: mean porosity at the disk over the fall (the reference uses it).
    """
    t = np.asarray(frames["time"], np.float64)
    y = np.asarray(frames["dem_position"][:, 0, 1], np.float64) - cfg.extra("y0")
    vy = np.asarray(frames["dem_velocity"][:, 0, 1], np.float64)
    uf = np.asarray(frames["dem_fluid_velocity"][:, 0, 1], np.float64)
    eps = np.asarray(frames["dem_porosity"][:, 0], np.float64)
    # the run's disk: R from the frames (state.dem.radius), ρ_p from params.dem.density, g from params
    R = float(np.asarray(frames["dem_radius"])[0, 0]) if "dem_radius" in frames else 0.5 * cfg.extra("diameter")
    disk = dict(rho_p=disk_properties(cfg, params)[0], diameter=2.0 * R)
    gap = y - R
    t_arrival = _arrival(t, y, R)
    fall = gap > cfg.h_c
    if math.isfinite(t_arrival):
        fall &= t < t_arrival
    eps_fall = float(eps[fall].mean())
    v_t = terminal_velocity(cfg, params, porosity=eps_fall, **disk)
    v_ref = reference_velocity(cfg, params, t, porosity=eps_fall, **disk)
    steady = fall & (-v_ref >= 0.95 * v_t)
    slip = uf - vy

    def mean(v):
        return float(np.mean(v[steady])) if steady.any() else float("nan")

    def history(v):
        return float(np.max(np.abs(_smooth(t, v) - _smooth(t, -v_ref))[fall]) / v_t)

    # the reference from the first frame's height and time (the frames start one frame after release)
    t_ref_arrival = reference_arrival(cfg, params, porosity=eps_fall, t0=float(t[0]), y0=float(y[0]),
                                      t_max=float(t.max()), **disk)
    return dict(terminal_slip=mean(slip), terminal=mean(-vy), fluid_velocity_at_disk=mean(uf), terminal_ref=v_t,
                terminal_ref_eps1=terminal_velocity(cfg, params, porosity=1.0, **disk), porosity=eps_fall,
                history_slip=history(slip), history=history(-vy),
                t_arrival=t_arrival, t_arrival_ref=t_ref_arrival, min_gap_over_R=float(np.min(gap)) / R,
                final_gap_over_R=float(gap[-1] / R), final_speed=float(abs(vy[-1])))


def artificial_viscosity_ratio(cfg, params):
    """ν_AV/ν with ν_AV = α h c0 / 8 (2D) — must stay well below 1 in this case."""
    fp = params.fluid
    nu = float(fp.mu) / float(fp.eos.rho0)
    return float(fp.alpha) * cfg.h * float(fp.eos.c0) / 8.0 / nu


def validate(size="ci", dtype="float32", wide_kernel=True):
    """Metrics for `jaxsph validate sedimentation` (CI: dx = 2 mm, low-Mach; "full": dx = 1 mm);
    ``wide_kernel``: also the run at h_c = 4 d (its two metrics; a second scene and compile)."""
    from ._validate import metric

    dx = 2.0e-3 if size == "ci" else 1.0e-3

    def run(**overrides):
        cfg, params, state = build(dx=dx, dtype=dtype, **overrides)
        n_frames, spf = run_plan(cfg, params)
        res = driver.run(cfg, params, state, n_frames=n_frames, steps_per_frame=spf, save_fn=save_disk,
                         progress=False)
        common = dict(particles=cfg.n_fluid, steps=n_frames * spf, wall_s=res.wall_s + res.compile_s)
        return cfg, params, fall_metrics(cfg, params, res.frames), common

    cfg, params, m, common = run()
    # The same case with a wider coupling kernel, h_c = 4 d: the disk's self-porosity and the
    # drag reaction it feels back through eq. 25 shrink with (d/h_c)², and the disk velocity
    # approaches the single-particle solution (h_c/d = 2.5, 3, 4, 5: −4.6, −3.3, −2.2, −1.6 %).
    wide = []
    if wide_kernel:
        _, _, m4, common4 = run(hc_factor=4.0)
    src = ("single disk in quiescent fluid: gravity, buoyancy and the model's drag law (eq. 28 dilute branch, "
           f"{cfg.physics.coupling.drag_law} C_d) at the run's porosity {m['porosity']:.4f}; RK4")
    if wide_kernel:
        src4 = src.replace(f"{m['porosity']:.4f}", f"{m4['porosity']:.4f}")
        wide = [
            metric("sedimentation", "terminal_disk_velocity_hc_4d", m4["terminal"], m4["terminal_ref"], 0.03,
                   **common4, source=src4 + "; h_c = 4 d instead of Table 3's 2.5 d; disk velocity in the tank frame",
                   porosity=m4["porosity"]),
            metric("sedimentation", "disk_velocity_history_max_error_over_v_t_hc_4d", m4["history"], 0.0, 0.05,
                   rel_error=m4["history"], **common4,
                   source=src4 + "; h_c = 4 d; disk velocity, 0.02 s moving average, fall until gap < h_c"),
        ]
    nu_ratio = artificial_viscosity_ratio(cfg, params)
    return wide + [
        metric("sedimentation", "terminal_slip_velocity", m["terminal_slip"], m["terminal_ref"], 0.03, **common,
               source=src + "; slip = Shepard fluid velocity at the disk minus disk velocity"),
        metric("sedimentation", "slip_velocity_history_max_error_over_v_t", m["history_slip"], 0.0, 0.05,
               rel_error=m["history_slip"], **common, source=src + "; 0.02 s moving average, fall until gap < h_c"),
        metric("sedimentation", "terminal_disk_velocity", m["terminal"], m["terminal_ref"], 0.06, **common,
               source=src + "; disk velocity in the tank frame: below the slip by the counter-flow of the "
                            "displaced fluid (model property, see fall_metrics)",
               fluid_velocity_at_disk=m["fluid_velocity_at_disk"]),
        metric("sedimentation", "arrival_time", m["t_arrival"], m["t_arrival_ref"], 0.06, **common,
               source=src + "; gap < 0.1 R; includes the slow-down near the bed the reference lacks"),
        metric("sedimentation", "min_gap_to_bed_over_R", m["min_gap_over_R"], 0.0, 0.05,
               passed=bool(m["min_gap_over_R"] > -0.05), rel_error=max(0.0, -m["min_gap_over_R"]), **common,
               source="DEM line wall: overlap below 5 % of R (no penetration)"),
        metric("sedimentation", "final_speed_over_v_t", m["final_speed"] / m["terminal_ref"], 0.0, 0.02,
               rel_error=m["final_speed"] / m["terminal_ref"], **common, source="at rest on the bed at t_end"),
        metric("sedimentation", "artificial_over_physical_viscosity", nu_ratio, 0.0, 0.1, rel_error=nu_ratio,
               **common, source="nu_AV = alpha h c0 / 8 (2D) must not dominate mu/rho"),
    ]
