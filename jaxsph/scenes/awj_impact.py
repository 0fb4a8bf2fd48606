"""The paper's abrasive water-jet case (sec. 4.3, Table 5, Fig. 6): a 200 m/s water jet of width
d_jet = 1.02 mm carrying one steel abrasive (d = 0.24 mm, 7 800 kg/m³) normally onto OFHC copper
(8.04 mm wide × 2.40 mm deep), dx = d_ini = 0.06 mm, h = 1.25 dx, h_c = 2 d, to 120 µs.

Everything the paper pairs is in one scene:

* water: Mie–Grüneisen eq. 8 (Table 1, ``eos_set="paper"``, or the LS-DYNA set), Lo & Shao laminar
  viscosity (μ = 1e-3 Pa s) and Monaghan's artificial viscosity; no walls, no gravity (120 µs);
* copper: eqs. 9–13 as in ``abrasive_impact`` (Johnson–Cook, Mie–Grüneisen eq. 13), its base held
  by ``base_layers`` rows of support particles; the fluid–solid interface of stage ``interface``;
* the abrasive, ``abrasive="dem"`` (Type 1: one DEM disk, porosity coupling eqs. 24–30 at h_c = 2 d,
  penalty contact eq. 23 on the copper), ``"rigid"`` (Type 2: a rigid body of SPH particles in the
  water and, by eq. 23, on the copper) or ``"none"`` (the jet alone, for the force check).

**The jet** (``config.InletModel``, ``boundaries.pool_step``): the fluid phase is a fixed pool of
slots. At t = 0 a column of width b already fills the domain from the inlet plane down to 3 dx
above the copper (beyond the kernel support, so nothing acts before the front arrives), moving at
V; above the plane a buffer of ``buffer_rows`` lattice rows moves at V and crosses into the domain
row by row; the reserve waits parked on a lattice below the copper's base. Water leaves through
the outlets: the two side planes 2 h beyond the copper's edges and the inlet plane crossed
upstream (splash). A slot that leaves is parked (mass 0); the buffer is refilled from the parked
slots every ``refill_rows`` rows (one forced neighbour rebuild per refill). An abrasive whose centre
crosses an outlet is parked at rest at ``inlet.body_parking``, past the left outlet by its
interaction range (2 h_c for the disk, R + 2h for the rigid body) plus dx, and counted
(``state.pool.bodies_out``, ``body_exit_time``); the margin beyond the copper grows if that site
would not fit (it does at the defaults).

**The abrasive's start** (``release_height=None``): centre on the jet axis (+ ``offset`` across
it) at y_top + R + d_ini + V × 30 µs, i.e. where a body moving with the jet reaches eq. 23's
contact range at the paper's t = 30 µs; the water's stagnation zone slows it over its last
millimetre, so contact comes a little later. It starts at the jet speed (the paper: 200 m/s).
Type 1: the fluid slots keep the lattice through the disk, with density and mass ε ρ0 (eq. 4,
ε of eq. 5 at t = 0, as the sedimentation scene); Type 2: the fluid slots within R + dx/2 of the
centre are parked (the body's particles take their place).

The time step follows the jet: the fluid's acoustic CFL with c0 + V (stability.stable_dt reads the
buffer's speed V from the state); the copper's acoustic CFL is the tighter bound at these speeds.
"""
from __future__ import annotations

import dataclasses
import math

import jax.numpy as jnp
import numpy as np

from .. import params as P
from .. import boundaries, diagnostics, rigid
from ..config import CouplingModel, DemModel, FluidModel, InletModel, Physics, RigidModel, SceneConfig, SolidModel
from ..kernels import SUPPORT, get_kernel
from ..state import BUFFER, FREE, PARKED, make_dem_state, make_pool_state, make_solid_state, make_state
from . import _checks as C
from ._geometry import lattice
from .awj_outputs import top_row
from ._overrides import merge_overrides
from ._solid import time_plan

ABRASIVES = ("dem", "rigid", "none")
CONTACT_TIME = 30.0e-6  # the paper's time of first contact [s] (sec. 4.3)
PAPER_H = 1.25 * 0.06e-3  # the paper's smoothing length, 1.25 d_ini (Table 5) [m]
DEFAULTS = dict(abrasive="dem", dx=0.06e-3, width=8.04e-3, height=2.40e-3, base_layers=3,
                jet_width=1.02e-3, jet_speed=200.0, diameter=0.24e-3, rho_abrasive=7800.0,
                offset=0.0, release_height=None, h_factor=1.25, h_c_factor=2.0, eos_set="paper",
                alpha_water=1.0, beta_water=0.0, delta_water=0.0, mu=1.0e-3,
                alpha=0.01, beta=0.01, as_epsilon=0.3, artificial_stress=False, av_reconstruction=True, plastic=True,
                penetration=0.999, friction=0.3,
                jet_front="round", buffer_rows=8, refill_rows=4, reserve=None, dtype="float32", dt=None, safety=0.7,
                t_end=120.0e-6, n_frames=24)

RULES = dict(C.SOLID_RULES, abrasive=("choice", ""), dx=("> 0", "particle spacing [m]"),
             width=("> 0", "copper width [m]"), height=("> 0", "copper depth [m]"),
             base_layers=("int >= 1", "rows of support particles"), jet_width=("> 0", "jet width b [m]"),
             jet_speed=("> 0", "jet speed V [m/s]"), diameter=("> 0", "abrasive diameter d [m]"),
             rho_abrasive=("> 0", "abrasive density [kg/m^3]"), offset=("finite", "abrasive offset across the jet [m]"),
             h_c_factor=("> 0", "h_c / d"), eos_set=("choice", ""), alpha_water=(">= 0", "water AV α"),
             beta_water=(">= 0", "water AV β"),
             delta_water=(">= 0", "water δ-SPH density diffusion δ (Molteni & Colagrossi; 0: off)"),
             mu=(">= 0", "water viscosity [Pa s]"), plastic=("bool", ""),
             av_reconstruction=("bool", ""),
             penetration=("[0, 1)", "penetration index χ of eq. 23"), friction=(">= 0", "μ of eq. 23's cap"),
             jet_front=("choice", ""), buffer_rows=("int >= 1", "rows of the inlet buffer"), refill_rows=("int >= 1", "rows per refill"),
             t_end=("> 0", "end time [s]"), n_frames=("int >= 1", "output frames"))


def _merge(overrides):
    o = merge_overrides("awj_impact", overrides, DEFAULTS)
    rh, res = o.pop("release_height"), o.pop("reserve")  # None or a number, checked below
    o = C.check("awj_impact", o, RULES)
    o["release_height"], o["reserve"] = rh, res
    if o["abrasive"] not in ABRASIVES:
        raise ValueError(f"abrasive = {o['abrasive']!r}: must be one of {ABRASIVES}")
    if o["jet_front"] not in ("flat", "round"):
        raise ValueError(f"jet_front = {o['jet_front']!r}: must be 'flat' or 'round'")
    if o["eos_set"] not in P.WATER_MIE_GRUNEISEN:
        raise ValueError(f"eos_set = {o['eos_set']!r}: must be one of {sorted(P.WATER_MIE_GRUNEISEN)}")
    if rh is not None:
        C.positive("release_height", rh, "abrasive centre above the copper [m]")
    if res is not None:  # its lower bound (the pool keeps the column and the buffer) is checked by build
        o["reserve"] = C.integer("reserve", res, -(2 ** 31), "parked slots beyond the start-up estimate")
    C.at_least("width", o["width"], 4 * o["jet_width"], "copper width [m]", lo_text="4 jet widths")
    b = round(o["jet_width"] / o["dx"]) * o["dx"]  # the jet the lattice builds: round(b/dx) columns
    if abs(o["offset"]) + 0.5 * o["diameter"] > 0.5 * b + 1e-9 * o["dx"]:
        raise ValueError(f"offset = {o['offset']!r}: the abrasive (R = {0.5 * o['diameter']}) must lie inside the "
                         f"jet (|offset| + R <= b/2 = {0.5 * b:.6g} m, b = {round(b / o['dx'])} columns of dx)")
    return o


def build(**overrides):
    o = _merge(overrides)
    dx, dtype = o["dx"], o["dtype"]
    h = o["h_factor"] * dx
    kind = o["abrasive"]
    r = 0.5 * o["diameter"]
    cols = int(round(o["jet_width"] / dx))
    b = cols * dx
    V = o["jet_speed"]
    cut = 2 * h + 0.25 * h

    # copper block [x_c0, x_c0 + W] x [y_c0, y_top] on its base; the parking lot below, apart by a cutoff
    nx, ny = int(round(o["width"] / dx)), int(round(o["height"] / dx))
    margin = 12 * dx + 4 * cut  # beyond the copper's edges: the outlets, then room for ballistic parked slots
    # an abrasive that leaves is parked past the left outlet, beyond its reach of the live water: 2 h_c
    # (the coupling's kernel support, which covers eq. 23's R + dx) for the disk, R + 2h for the rigid body
    body_reach = {"dem": SUPPORT * o["h_c_factor"] * o["diameter"], "rigid": r + SUPPORT * h, "none": 0.0}[kind]
    if kind != "none":
        margin = max(margin, SUPPORT * h + body_reach + r + 2 * dx)  # the site dx inside the box's edge
    x_c0 = margin
    box_w = 2 * margin + nx * dx
    release = (r + dx + V * CONTACT_TIME) if o["release_height"] is None else o["release_height"]
    # pool size: what is in the domain at t = 0 + buffer + the start-up inflow (the film needs ~W/2 / V
    # to reach the outlets) + a reserve
    standoff = release + r + 4 * dx
    col_rows = int(round((standoff - 3 * dx) / dx))
    n_col = col_rows * cols
    n_buf = o["buffer_rows"] * cols
    fill = int(math.ceil((0.5 * o["width"] + 2 * margin) / dx)) * cols
    # a negative reserve takes slots off the start-up estimate: the pool runs dry early and driver.run
    # grows it (tests/test_pool_growth.py)
    # The default reserve is two full buffers. The start-up estimate alone is generous: with the former
    # default max(2 n_buf, fill / 2) the fewest parked slots over 120 µs of Type 1 were 439 of 1456
    # (CI size) and 968 of 4845 (the paper's dx), slots that cost pair work in every step; with two
    # buffers ~220 stay parked at both sizes, and a shortfall grows the pool (one recompile).
    reserve = 2 * n_buf if o["reserve"] is None else o["reserve"]
    if reserve < -fill:
        raise ValueError(f"reserve = {reserve}: must be >= -{fill} (the start-up inflow estimate of {fill} slots; "
                         "the pool holds at least the column in the domain and the buffer)")
    n_pool = n_col + n_buf + fill + reserve
    per_row = int((box_w - 2 * dx) // dx)
    lot_rows = int(math.ceil(n_pool / per_row))
    y_lot = dx
    y_base = y_lot + lot_rows * dx + 2 * cut
    y_c0 = y_base + o["base_layers"] * dx
    block = lattice(x_c0, y_c0, nx, ny, dx)
    base = lattice(x_c0, y_base, nx, o["base_layers"], dx)
    y_top = y_c0 + ny * dx - 0.5 * dx  # centre of the top copper row
    x_axis = x_c0 + 0.5 * nx * dx
    y_in = y_top + standoff  # the inlet plane
    box_h = y_in + (o["buffer_rows"] + 1) * dx + 2 * cut
    # the searches need a box of >= 3 cutoffs per side (SceneConfig): the SPH-to-disk one at 2 h_c
    reach = 2.0 * o["h_c_factor"] * o["diameter"] * 1.125 if kind == "dem" else cut
    box = (max(box_w, 3.05 * reach), max(box_h, 3.05 * reach))
    x_out = (x_c0 - 2 * h, x_c0 + nx * dx + 2 * h)
    inlet = InletModel(centre=(x_axis, y_in), direction=(0.0, -1.0), width=b, columns=cols,
                       buffer_rows=o["buffer_rows"], refill_rows=o["refill_rows"],
                       outlets=(((x_out[0], 0.0), (-1.0, 0.0)), ((x_out[1], 0.0), (1.0, 0.0)),
                                ((x_axis, y_in), (0.0, 1.0))),
                       parking=((dx, y_lot), per_row),
                       body_parking=() if kind == "none" else
                       ((x_out[0] - body_reach - dx, 0.5 * (y_c0 + y_top)),))

    # the pool: column (free), buffer, reserve (parked at their sites)
    column = boundaries.buffer_lattice(inlet, dx, rows=col_rows)
    column[:, 1] -= col_rows * dx  # the rows below the plane: s = -(k + 1/2) dx
    buf = boundaries.buffer_lattice(inlet, dx)
    lot = boundaries.parking_sites(inlet, dx, n_pool)
    fluid_pos = np.concatenate([column, buf, lot[n_col + n_buf:]])
    role = np.concatenate([np.full(n_col, FREE), np.full(n_buf, BUFFER), np.full(n_pool - n_col - n_buf, PARKED)])
    centre = np.array([x_axis + o["offset"], y_top + release])
    # free slots taken out of the column go to their parking sites: outside a semicircular head of
    # radius b/2 (instead of a flat front), and inside a Type 2 body (its particles take their place)
    park = np.zeros(n_pool, bool)
    if o["jet_front"] == "round":
        head = np.array([x_axis, column[:, 1].min() - 0.5 * dx + 0.5 * b])
        park |= (fluid_pos[:, 1] < head[1]) & (np.hypot(*(fluid_pos - head).T) > 0.5 * b)
    if kind == "rigid":
        park |= np.sum((fluid_pos - centre) ** 2, axis=1) < (r + 0.5 * dx) ** 2
    park &= role == FREE
    role = np.where(park, PARKED, role)
    fluid_pos = np.where(park[:, None], lot, fluid_pos)
    rho_f = 1000.0
    slot_mass = rho_f * dx * dx
    fluid_mass = np.where(role == PARKED, 0.0, slot_mass)
    fluid_rho = np.full(n_pool, rho_f)
    fluid_vel = np.where((role == PARKED)[:, None], 0.0, np.array([0.0, -V]))

    v0 = (0.0, -V)
    eos_p = P.water_mie_gruneisen(o["eos_set"], dtype=dtype)
    fluid_model = FluidModel(eos="mie_gruneisen", viscosity="lo_shao" if o["mu"] > 0 else None, negative_pressure="clamp",
                             artificial_viscosity=o["alpha_water"] > 0 or o["beta_water"] > 0,
                             density_diffusion="molteni" if o["delta_water"] > 0 else None)
    solid_model = SolidModel(eos="mie_gruneisen", plasticity="johnson_cook" if o["plastic"] else None,
                             artificial_stress=bool(o["artificial_stress"]), gradient_correction=False,
                             av_reconstruction=bool(o["av_reconstruction"]))
    sp = P.copper_params(alpha=o["alpha"], beta=o["beta"], as_epsilon=o["as_epsilon"], plastic=bool(o["plastic"]),
                         dtype=dtype)
    params = P.Params(fluid=P.fluid_params(eos_p, mu=o["mu"], alpha=o["alpha_water"], beta=o["beta_water"],
                                           delta=o["delta_water"], dtype=dtype),
                      gravity=jnp.zeros(2, dtype), dt=jnp.asarray(1.0, dtype), solid=sp,
                      inlet=P.InletParams(speed=jnp.asarray(V, dtype)))
    rho_cu = float(sp.eos.rho0)
    sol_pos = np.concatenate([block, base])
    n_sol = len(sol_pos)
    extras = (("y_top", y_top), ("radius", r), ("abrasive", kind), ("x_axis", x_axis), ("y_inlet", y_in),
              ("x_outlets", x_out))
    common = dict(name="awj_impact", n_wall=0, n_solid=len(block), n_support=len(base), dx=dx, h=h, box=box,
                  dtype=dtype, extras=extras, nbr_capacity=_impact_capacity(cut, dx, V, eos_p))
    physics = dict(fluid=fluid_model, walls=None, gravity=False, solid=solid_model, inlet=inlet)
    dem_state = rigid_state = None
    rigid_pos = np.zeros((0, 2))
    rigid_vel = np.zeros((0, 2))
    rigid_rho = rigid_mass = np.zeros(0)
    if kind == "dem":
        h_c = o["h_c_factor"] * o["diameter"]
        kernel = get_kernel("cubic_spline")
        r2 = np.sum((fluid_pos - centre) ** 2, axis=1)
        eps = 1.0 - np.asarray(kernel.w(jnp.asarray(r2), h_c, 2)) * math.pi * r ** 2
        eps = np.where(role == PARKED, 1.0, eps)
        fluid_rho, fluid_mass = eps * rho_f, np.where(role == PARKED, 0.0, eps * slot_mass)
        # the disk's 2 h_c support holds at most ~π (2 h_c/dx)² particles at the lattice's density
        # (water above, copper below): sized for it from the start, the SPH-to-disk list does not
        # overflow (and recompile the chunk) when the disk reaches the copper
        point_capacity = int(math.ceil(1.1 * math.pi * (2.0 * h_c / dx) ** 2)) + 2
        cfg = SceneConfig(**common, n_fluid=n_pool, h_c=h_c, n_points=1, point_capacity=point_capacity,
                          physics=Physics(**physics, dem=DemModel(walls=(), friction=False, solid_contact=True,
                                                                  solid_friction_cap=True),
                                          coupling=CouplingModel()))
        params = params._replace(dem=P.dem_params(k_n=1.0, penetration=o["penetration"], friction=o["friction"],
                                                  dtype=dtype),
                                 coupling=P.coupling_params(dtype=dtype))
        dem_state = make_dem_state(centre, r, o["rho_abrasive"], velocity=v0, dtype=dtype)
    elif kind == "rigid":
        rigid_state, area_j = rigid.make_rigid_disk(centre, r, dx, o["rho_abrasive"], velocity=v0, dtype=dtype)
        rigid_pos, rigid_vel = (np.asarray(a) for a in rigid.particle_kinematics(rigid_state))
        rigid_rho = np.full(len(rigid_pos), rho_f)  # fluid-facing SPH density and mass (test_rigid's convention)
        rigid_mass = np.full(len(rigid_pos), rho_f * area_j)
        cfg = SceneConfig(**common, n_fluid=n_pool, n_rigid=len(rigid_pos), n_bodies=1,
                          physics=Physics(**physics, rigid=RigidModel(solid_friction_cap=True)))
        params = params._replace(rigid=P.rigid_params(o["penetration"], o["friction"], dtype=dtype))
    else:
        cfg = SceneConfig(**common, n_fluid=n_pool, physics=Physics(**physics))
    state = make_state(np.concatenate([fluid_pos, sol_pos, rigid_pos]),
                       np.concatenate([fluid_vel, np.zeros((n_sol, 2)), rigid_vel]),
                       np.concatenate([fluid_rho, np.full(n_sol, rho_cu), rigid_rho]),
                       np.concatenate([fluid_mass, np.full(n_sol, rho_cu * dx * dx), rigid_mass]),
                       dtype=dtype, dem=dem_state, solid=make_solid_state(n_sol, dtype), rigid=rigid_state,
                       pool=make_pool_state(role, slot_mass, dtype, n_bodies=0 if kind == "none" else 1))
    return cfg, C.finish(cfg, params, state, o["dt"], o["safety"]), state


def _impact_capacity(cutoff, dx, speed, eos_p) -> int:
    """SPH–SPH row capacity K for the jet's first impact: the water hammer compresses the water by
    1/(1 − V/U_s), U_s = c0 + s1 V (Mie–Grüneisen's shock speed, eq. 8; ≈ 11 % at 200 m/s), so a
    row holds that many more neighbours than at the lattice's spacing; with the list's usual
    headroom on top (neighbors.capacity). Sized so from the start, the list does not overflow and
    recompile the first chunk of every run (it did: 27 needed against the default K = 24)."""
    from ..neighbors.capacity import SPH_HEADROOM, _round_up

    r = cutoff / dx
    k = np.arange(-math.ceil(r), math.ceil(r) + 1)
    lattice_occupancy = int(np.sum(k[:, None] ** 2 + k[None, :] ** 2 < r * r)) - 1
    compression = 1.0 / (1.0 - speed / (float(eos_p.c0) + float(eos_p.s1) * speed))
    return _round_up(math.ceil(SPH_HEADROOM * compression * lattice_occupancy) + 2)


def run_plan(cfg, params, t_end=None, n_frames=None):
    """(n_frames, steps_per_frame) covering ``t_end`` [s] (defaults: DEFAULTS "t_end", "n_frames")."""
    return time_plan(DEFAULTS, params, t_end, n_frames)


# ---- outputs and metrics ------------------------------------------------------------------------

_SAVES = {}


def abrasive_state(state):
    """(centre [2], velocity [2]) of the abrasive (either type), or None without one."""
    if state.rigid is not None:
        return state.rigid.position[0], state.rigid.velocity[0]
    if state.dem is not None:
        return state.dem.position[0], state.dem.velocity[0]
    return None


def make_save(cfg, fields: bool = True):
    """``save(params, state)`` of the jet: with ``fields`` the per-particle position, velocity,
    density, pool role and plastic strain ([N] each, for the HDF5 and the figures); always the
    scalars the metrics read: the pool's accounting (boundaries.pool_counts), the water's momentum in
    the domain, the abrasive's centre and velocity and its distance to the nearest copper particle,
    the copper's largest plastic strain and its energies (``target_*``, diagnostics.target_energy)."""
    key = (cfg, fields)
    if key in _SAVES:
        return _SAVES[key]
    f0, f1 = cfg.phases["fluid"]
    s0, s1 = cfg.solid_range
    n = cfg.n_sph

    def save(params, state):
        from ..boundaries import pool_counts
        from ..state import FREE

        so = state.solid
        m_f = state.mass[f0:f1]
        free = state.pool.role == FREE
        out = dict(pool_counts(state.pool, m_f))
        out["domain_momentum"] = jnp.sum(jnp.where(free[:, None], m_f[:, None] * state.velocity[f0:f1], 0.0), axis=0)
        out["max_plastic_strain"] = jnp.max(so.plastic_strain)
        # the target's first law (diagnostics.target_energy): its kinetic, elastic, plastic and heat
        # energies against what the water and the abrasive delivered to it
        out.update({f"target_{k}": e for k, e in diagnostics.target_energy(cfg, params, state).items()})
        ab = abrasive_state(state)
        if ab is not None:
            centre, v = ab
            out["abrasive_position"], out["abrasive_velocity"] = centre, v
            out["abrasive_distance"] = jnp.min(jnp.linalg.norm(state.position[s0:s1] - centre, axis=1))
        if fields:
            out.update(position=state.position, velocity=state.velocity, density=state.density,
                       role=jnp.full((n,), -1, jnp.int32).at[f0:f1].set(state.pool.role),
                       plastic_strain=jnp.zeros((n,), so.plastic_strain.dtype).at[s0:s1].set(so.plastic_strain))
        return out

    return _SAVES.setdefault(key, save)


def figure(cfg, frames: dict, series: dict, title: str = ""):
    """The figure ``jaxsph run awj_impact`` writes: Fig. 7's snapshots (awj_outputs.figure_snapshots)
    at those of 30/60/90/120 µs that the run's frames cover (the last frame if none)."""
    from .awj_outputs import DEFAULT_TIMES_US, figure_snapshots

    t = np.asarray(frames["time"], float) * 1e6
    step = float(np.min(np.diff(t))) if len(t) > 1 else float(t[0])
    times = [x for x in DEFAULT_TIMES_US if t[0] - step <= x <= t[-1] + 1e-9 * step] or [float(t[-1])]
    return figure_snapshots(cfg, frames, times, title=title or None)


def contact_range(cfg) -> float:
    """Centre-to-copper-particle distance at which eq. 23 starts to act [m]: R + d_ini for the DEM
    disk, R − dx/2 + d_ini for the rigid body (its outer ring is at R − dx/2)."""
    r = cfg.extra("radius")
    return r + cfg.dx if cfg.extra("abrasive") == "dem" else r + 0.5 * cfg.dx


# Field, Lesser & Dear (1985, Proc. R. Soc. Lond. A 401, 225-249, after Lesser 1981): while a liquid
# mass's contact edge outruns the shock it drives, the pressure at the edge exceeds the central water
# hammer ρ0 C U and approaches about 3 ρ0 C U when the shock detaches (2D wedges and drops alike).
EDGE_PRESSURE_BOUND = 3.0


def water_hammer_pressure(cfg, params) -> float:
    """The one-dimensional water hammer of the jet on the copper [Pa], from the run's own constants.

    The water (its EOS at e = 0, as the run evaluates it; ρ0; speed V = params.inlet.speed) meets the
    copper at rest: a shock into the water with the jump conditions p = ρ0 U_s u, ρ0 U_s = ρ (U_s − u),
    i.e. u² = p (1/ρ0 − 1/ρ), and an acoustic wave into the copper, p = Z (V − u) with Z = ρ_c c_L,
    c_L² = (K + 4G/3)/ρ_c, K = ρ_c c0² of its EOS. Solved for ρ by bisection (p − Z (V − u) grows with ρ)."""
    from ..eos import get_eos
    from ..solid import longitudinal_speed

    fm = cfg.physics.fluid
    eos, w = get_eos(fm.eos), params.fluid.eos
    kw = dict(s3_power=fm.mg_s3_power) if fm.eos == "mie_gruneisen" else {}
    rho0, v = float(w.rho0), float(params.inlet.speed)
    z = float(params.solid.eos.rho0) * longitudinal_speed(params.solid)

    def pressure(rho):
        return float(eos.pressure(jnp.asarray(rho, w.rho0.dtype), 0.0, w, **kw))

    def excess(rho):
        p = pressure(rho)
        return p - z * (v - math.sqrt(max(p, 0.0) * (1.0 / rho0 - 1.0 / rho)))

    lo, hi = rho0, 2.0 * rho0
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if excess(mid) < 0.0 else (lo, mid)
    return pressure(0.5 * (lo + hi))


def first_impact_pressure(size="ci", dtype="float32", t_end=3.0e-6, frames=300) -> dict:
    """The jet's first impact on the copper without an abrasive: the water's largest pressure
    (free slots, the run's EOS at e = 0 and P >= 0) in frames every t_end / frames (10 ns: a frame
    is 2-5 steps, the water hammer's rise takes ~dx / c0 = 40-80 ns), its time and its place
    (x from the jet's axis, in dx), against :func:`water_hammer_pressure`."""
    from ..stages.common import make_pressure

    def make(c):
        f0, f1 = c.phases["fluid"]
        pressure = make_pressure(c)

        def save(params, state):
            p = jnp.where(state.pool.role == FREE, pressure(params, state.density)[f0:f1], -1.0)
            i = jnp.argmax(p)
            return dict(max_water_pressure=p[i], max_water_pressure_x=state.position[f0 + i, 0])
        return save

    cfg, params, _, res = run_case("none", size, dtype, frames=frames, t_end=t_end, make_save=make)
    f = res.frames
    k = int(np.argmax(f["max_water_pressure"]))
    p_wh = water_hammer_pressure(cfg, params)
    return dict(peak_pa=float(f["max_water_pressure"][k]), water_hammer_pa=p_wh,
                ratio=float(f["max_water_pressure"][k]) / p_wh, at_us=float(f["time"][k]) * 1e6,
                at_x_over_dx=float((f["max_water_pressure_x"][k] - cfg.extra("x_axis")) / cfg.dx),
                frame_us=float(f["time"][1] - f["time"][0]) * 1e6, particles=cfg.n_sph, steps=res.timed_steps,
                wall_s=res.wall_s + res.compile_s)


def jet_force(frames, t0: float) -> float:
    """Time-averaged force of the water on the target along the jet [N/m] from frame time ``t0`` on,
    by a control-volume balance of the water's momentum: F_water = [ΔP_domain − ΔP_in + ΔP_out] / Δt
    (no walls, no gravity: the copper is the only other body), and the target feels −F_water.
    Returns the component along −y (positive: pushed into the target)."""
    t = np.asarray(frames["time"])
    k = int(np.searchsorted(t, t0))
    if k >= len(t) - 1:
        raise ValueError(f"jet_force: t0 = {t0} s leaves fewer than two frames (last at {t[-1]} s)")
    dp = (frames["domain_momentum"][-1] - frames["domain_momentum"][k]
          - (frames["inflow_momentum"][-1] - frames["inflow_momentum"][k])
          + (frames["outflow_momentum"][-1] - frames["outflow_momentum"][k]))
    return float(dp[1] / (t[-1] - t[k]))  # F_water,y > 0 when the copper pushes the water up


def first_contact(cfg, frames):
    """(time [s], speed [m/s]) of the abrasive's first contact: the time when its distance to the
    copper first drops to :func:`contact_range`, linearly interpolated between the two frames around
    it; the speed its approach speed at the last frame before (eq. 23 stops the disk within
    ~0.3 µs, about a frame, so the speed interpolated across the contact would mix the approach
    with the rebound; the water slows it by a few m/s per frame before). (nan, nan) without
    contact."""
    hit = _crossing(frames, contact_range(cfg))
    if hit is None:
        return float("nan"), float("nan")
    k, _, t_c, speed = hit
    return t_c, float(speed[max(k - 1, 0)])


def speed_at_distance(frames, distance: float):
    """(time [s], speed [m/s]) when the abrasive's distance to the nearest copper particle first
    drops to ``distance`` [m] (linear between frames); (nan, nan) if it never does."""
    hit = _crossing(frames, distance)
    if hit is None:
        return float("nan"), float("nan")
    k, w, t_c, speed = hit
    return t_c, float(speed[0] if k == 0 else speed[k - 1] + w * (speed[k] - speed[k - 1]))


def _crossing(frames, distance: float):
    """``(k, w, time [s], speeds [F])`` of the first frame k whose abrasive distance is <=
    ``distance`` [m]: w the weight of frame k in the linear interpolation between frames k − 1 and k
    where the distance crosses ``distance``, the time so interpolated (frame 0's time and w = 0 if
    k = 0); None if no frame reaches it."""
    d = np.asarray(frames["abrasive_distance"])
    hit = np.nonzero(d <= distance)[0]
    if len(hit) == 0:
        return None
    t = np.asarray(frames["time"])
    speed = np.linalg.norm(np.asarray(frames["abrasive_velocity"]), axis=1)
    k = int(hit[0])
    if k == 0:
        return 0, 0.0, float(t[0]), speed
    w = (d[k - 1] - distance) / (d[k - 1] - d[k])
    return k, w, float(t[k - 1] + w * (t[k] - t[k - 1])), speed


def target_first_law(cfg, params, state0, frames) -> dict:
    """The target's energy balance at the last frame [J/m]: ``gained`` (the change of its kinetic +
    elastic energy + plastic work + AV heat + friction heat since ``state0``), ``delivered`` (the
    work of the water's and the abrasive's forces on it plus the heat they leave in it,
    SolidState.external_work), their ratio and the parts of ``gained``."""
    e0 = {k: float(v) for k, v in diagnostics.target_energy(cfg, params, state0).items()}
    parts = {k: float(frames[f"target_{k}"][-1]) - e0[k]
             for k in ("kinetic", "elastic", "plastic_work", "av_heat", "friction_heat")}
    gained = sum(parts.values())
    delivered = float(frames["target_external_work"][-1]) - e0["external_work"]
    return dict(gained=gained, delivered=delivered, ratio=gained / delivered if delivered else float("nan"), **parts)


def plastic_strain_zones(cfg, frames, state, reach: float = 3.0) -> dict:
    """Where the copper's plastic strain at ``state`` lies: its maximum within ``reach`` × R of the
    abrasive's centre at its closest approach (the frame of least ``abrasive_distance`` in
    ``frames``) and outside it (the jet's water hammer and film), the maximum's place (x from
    the jet's axis, depth below the initial top row, in dx), and the maximum of the field read at
    the paper's h and at 2 h (:func:`jaxsph.diagnostics.kernel_average`)."""
    if not (math.isfinite(reach) and reach > 0):
        raise ValueError(f"reach = {reach!r}: must be a finite number > 0 (the zone's radius in abrasive radii R)")
    s0, s1 = cfg.solid_range
    eps = np.asarray(state.solid.plastic_strain)
    pos = np.asarray(state.position)[s0:s1]
    k = int(np.argmin(np.asarray(frames["abrasive_distance"])))
    near = np.linalg.norm(pos - np.asarray(frames["abrasive_position"])[k], axis=1) < reach * cfg.extra("radius")
    i = int(np.argmax(eps))
    # the field read at fixed physical lengths, the paper's h and twice it (the particle maximum sits
    # in the contact's surface row and grows as dx halves; scripts/plastic_strain_convergence.py)
    at = {f"max_plastic_strain_at_{f:g}_paper_h": float(np.nanmax(
        diagnostics.solid_field_at_length(cfg, state, eps, f * PAPER_H))) for f in (1.0, 2.0)}
    return dict(abrasive_zone_max_plastic_strain=float(eps[near].max(initial=0.0)),
                outside_abrasive_zone_max_plastic_strain=float(eps[~near].max(initial=0.0)),
                max_at_x_over_dx=float((pos[i, 0] - cfg.extra("x_axis")) / cfg.dx),
                max_at_depth_over_dx=float((cfg.extra("y_top") - pos[i, 1]) / cfg.dx), **at)


PAPER_MAX_PLASTIC_STRAIN = 0.13  # the paper, Fig. 8: "maximum plastic strain is about 0.13"
# The copper's artificial viscosity of the attribution's variant: Monaghan's Π with α = β = 1 on the
# plain velocity jump, the common choice of SPH impact codes (the paper does not state its own)
MONAGHAN_AV = dict(alpha=1.0, beta=1.0, av_reconstruction=False)


def off_paper_plastic_strain(value) -> float:
    """|value / 0.13 − 1|: a maximum plastic strain's relative distance from the paper's."""
    return abs(value / PAPER_MAX_PLASTIC_STRAIN - 1.0)


def explains(run_max, variant_max, tolerance=0.30) -> bool:
    """True when a variant's maximum plastic strain is within ``tolerance`` of the paper's 0.13 and
    the run's own choice is not: the choice varied accounts for the difference."""
    return bool(off_paper_plastic_strain(run_max) > tolerance and off_paper_plastic_strain(variant_max) <= tolerance)


def plastic_strain_attribution(cfg, params, size="ci", t_end=120e-6) -> dict:
    """Which model choice moves the maximum plastic strain (issue 12: "where it differs by more than
    30 %, show by measurement which model choice moves it"), measured like with like: the run
    ``cfg, params`` of :func:`validate` (``run_case`` at ``size``) again, to ``t_end`` [s], with one
    choice changed, the copper's artificial viscosity, to Monaghan's plain Π at α = β = 1
    (MONAGHAN_AV; the usual setting of SPH impact codes, the paper states none). Returns the
    variant's maximum at ``t_end`` and its split (:func:`plastic_strain_zones`), crater depth [m],
    plastic work and AV heat [J/m]. The variant is checked to differ from the run in that choice
    only (ValueError otherwise). The dry impact's own numbers (the mechanism: the AV turns 38 % of
    the abrasive's energy into heat at the paper's dx) are in scripts/plastic_strain_choices.py.
    About 1.5 min at the CI size on 2 cores."""
    kind = cfg.extra("abrasive")
    base_model, base_solid = cfg.physics.solid, params.solid
    c, p, state0, res = run_case(kind, size, cfg.dtype, t_end=t_end, **MONAGHAN_AV)
    expect = dataclasses.replace(cfg, physics=dataclasses.replace(
        cfg.physics, solid=dataclasses.replace(base_model, av_reconstruction=MONAGHAN_AV["av_reconstruction"])))
    if dataclasses.replace(c, n_fluid=cfg.n_fluid) != dataclasses.replace(expect, n_fluid=cfg.n_fluid):
        raise ValueError("plastic_strain_attribution: the variant's config differs from the run's in more than the "
                         "copper's AV (pass the cfg, params of run_case at this size)")
    want = P.to_numpy(P.replace(P.replace(params, "solid.alpha", MONAGHAN_AV["alpha"]), "solid.beta",
                                MONAGHAN_AV["beta"]))
    got = P.to_numpy(p)
    differ = sorted(k for k in set(want) | set(got) if k not in want or k not in got
                    or not np.array_equal(want[k], got[k]))
    if differ:
        raise ValueError("plastic_strain_attribution: the variant's params differ from the run's in more than the "
                         f"copper's α, β: {differ}")
    grown = res.cfg
    start = boundaries.grow_pool(c, p, state0, grown.n_fluid)[1]
    f = res.frames
    return dict(choice="the copper's artificial viscosity", variant=dict(MONAGHAN_AV),
                run_choice=dict(alpha=float(base_solid.alpha), beta=float(base_solid.beta),
                                av_reconstruction=bool(base_model.av_reconstruction)),
                max_plastic_strain=float(f["max_plastic_strain"][-1]), t_end_us=float(f["time"][-1]) * 1e6,
                crater_depth_m=crater_depth(grown, start, res.state),
                plastic_work_J_per_m=float(f["target_plastic_work"][-1]),
                av_heat_J_per_m=float(f["target_av_heat"][-1]), **plastic_strain_zones(grown, f, res.state))


def crater_depth(cfg, state0, state) -> float:
    """Largest downward displacement of the copper's initial top row (awj_outputs.top_row) [m]."""
    return float(cfg.extra("y_top") - np.asarray(state.position)[top_row(cfg, state0), 1].min())


CI = dict(dx=0.12e-3)  # the CI size of `jaxsph validate awj_impact`: twice the paper's spacing


def run_case(abrasive, size="ci", dtype="float32", frames=240, t_end=None, make_save=None, **kw):
    """(cfg, params, state0, RunResult) of one validation run; ``make_save`` (config -> save_fn;
    default: the scalar frames of :func:`make_save`), ``kw``: build overrides."""
    from .. import driver

    o = dict(CI if size == "ci" else {}, **kw)
    cfg, params, state = build(abrasive=abrasive, dtype=dtype, **o)
    n_frames, spf = run_plan(cfg, params, t_end=t_end, n_frames=frames)
    res = driver.run(cfg, params, state, n_frames=n_frames, steps_per_frame=spf, frames_per_chunk=frames // 4,
                     make_save=make_save or _scalar_save, progress=False)
    return cfg, params, state, res


def _scalar_save(cfg):
    return make_save(cfg, fields=False)


def _continue(cfg, params, res, n_frames, spf):
    """(RunResult or None, message): ``res`` continued by ``n_frames`` frames; None and the
    driver's message if the run stops (e.g. a copper particle leaving the box)."""
    from .. import driver

    try:
        return driver.run(res.cfg, params, res.state, nbrs=res.nbrs, n_frames=n_frames, steps_per_frame=spf,
                          frames_per_chunk=max(1, n_frames // 4), make_save=_scalar_save, progress=False), ""
    except driver.SimulationError as e:
        return None, str(e)


def validate(size="ci", dtype="float32"):
    """Metrics for `jaxsph validate awj_impact` (size "ci": dx = 0.12 mm; "full": the paper's 0.06 mm).

    Each run goes in two legs, to 60 µs (the jet force from 30 µs on; the abrasive's first contact
    near 30 µs) and on to 120 µs (plastic strain, crater); a leg that stops is reported as a failed
    "reaches_120us" metric with the driver's message, and the metrics of the first leg stand."""
    from ._validate import metric

    out = []
    half = 60e-6
    cfg, params, state, res = run_case("none", size, dtype, t_end=half, frames=120)
    f = res.frames
    b = cfg.physics.inlet.width
    v = float(params.inlet.speed)
    rho = float(params.fluid.eos.rho0)
    flux = rho * v * v * b
    t0 = 30e-6  # after the start-up: the film has reached the outlets (W/2 / V ≈ 20 µs)
    force = jet_force(f, t0)
    common = dict(particles=cfg.n_sph, steps=res.timed_steps, wall_s=res.wall_s + res.compile_s)
    m0 = float(f["domain_mass"][0] - f["inflow_mass"][0] + f["outflow_mass"][0])
    balance = np.abs(f["inflow_mass"] - f["outflow_mass"] - (f["domain_mass"] - m0))
    rel = float(np.max(balance)) / float(f["inflow_mass"][-1])
    jet_alone_eps = float(f["max_plastic_strain"][-1])  # the water hammer's and the film's, at 60 µs
    out += [
        metric("awj_impact[none]", "jet_force_over_momentum_flux", force / flux, 1.0, 0.05, **common,
               source="momentum theorem: a jet turned parallel to a plate pushes it with ρ V² b "
                      f"({flux:.4g} N/m at V = {v:g} m/s, b = {b * 1e3:.4g} mm); control-volume average "
                      f"{t0 * 1e6:g}–{half * 1e6:g} µs", force_N_per_m=force),
        metric("awj_impact[none]", "mass_balance_over_inflow", rel, 0.0, 0.0, passed=bool(rel <= 1e-5), rel_error=rel,
               **common, source="conservation of mass: inflow − outflow − Δ(in-domain) = 0 (float32 bound 1e-5)"),
    ]
    hit = first_impact_pressure(size, dtype)
    out.append(metric("awj_impact[none]", "first_impact_peak_water_pressure_over_water_hammer", hit["ratio"], 1.0,
                      EDGE_PRESSURE_BOUND, passed=bool(np.isfinite(hit["ratio"]) and hit["ratio"] <= EDGE_PRESSURE_BOUND),
                      particles=hit["particles"], steps=hit["steps"], wall_s=hit["wall_s"],
                      source="bounded wall pressure through the jet's first impact: the 1D water hammer of the "
                             "run's EOS on the copper's impedance (water_hammer_pressure), and at most ~3 times it "
                             "at the contact's edge (Field, Lesser & Dear 1985)",
                      **{k: v for k, v in hit.items() if k not in ("ratio", "particles", "steps", "wall_s")}))
    summary = {}
    for kind in ("dem", "rigid"):
        # frames every 0.1 µs: eq. 23 stops the disk within ~0.3 µs of its arrival, so coarser
        # frames can miss the first crossing of the contact range (0.5 µs frames at the CI size saw
        # it only at 38.7 µs, after the rebound)
        cfg, params, state, res = run_case(kind, size, dtype, t_end=half, frames=600)
        f = res.frames
        t_c, v_c = first_contact(cfg, f)
        case = f"awj_impact[{kind}]"
        common = dict(particles=cfg.n_sph, steps=res.timed_steps, wall_s=res.wall_s + res.compile_s)
        out += [
            metric(case, "speed_at_first_contact_m_per_s", v_c, 170.0, 0.10, **common,
                   source="the paper, sec. 4.3: the abrasive hits the copper at 170 m/s at t = 30 µs",
                   contact_time_us=t_c * 1e6,
                   closest_over_contact_range=float(np.min(f["abrasive_distance"])) / contact_range(cfg),
                   speed_one_diameter_before_contact=speed_at_distance(f, contact_range(cfg) + 2 * cfg.extra("radius"))[1]),
            metric(case, "time_of_first_contact_us", t_c * 1e6, 30.0, 0.10, **common,
                   source="the paper, sec. 4.3 (the start is placed for 30 µs at the jet's speed)"),
        ]
        n2, spf = run_plan(cfg, params, t_end=half, n_frames=120)
        res2, message = _continue(cfg, params, res, n2, spf)
        out.append(metric(case, "reaches_120us", 1.0 if res2 is not None else 0.0, 1.0, 0.0, **common,
                          passed=res2 is not None, source="stability: no NaN, no particle escaping, to 120 µs",
                          message=message[:400]))
        if res2 is None:
            continue
        grown = res2.cfg  # the run's config: the pool may have grown (more fluid rows, the solid's shifted)
        state0 = boundaries.grow_pool(cfg, params, state, grown.n_fluid)[1]  # its rows as res2's
        summary[kind] = dict(crater=crater_depth(grown, state0, res2.state),
                             eps=float(res2.frames["max_plastic_strain"][-1]))
        zone = plastic_strain_zones(grown, res.frames, res2.state)
        law = target_first_law(grown, params, state0, res2.frames)
        out.append(metric(case, "target_energy_over_work_done_at_120us", law["ratio"], 1.0, 0.05, **common,
                          source="the first law for the copper: ΔKE + elastic energy + plastic work + AV and "
                                 "friction heat = the work of the water's and the abrasive's forces on it "
                                 "plus the heat they leave in it",
                          **{f"{k}_J_per_m": v for k, v in law.items() if k != "ratio"}))
        # the issue asks to report it and, beyond 30 %, to show by measurement which model choice
        # moves it: outside the tolerance the row passes only if the same run with the copper's AV
        # changed (plastic_strain_attribution) comes within it (explains)
        eps_max = summary[kind]["eps"]
        within = off_paper_plastic_strain(eps_max) <= 0.30
        why = {}
        if not within:
            variant = plastic_strain_attribution(cfg, params, size)
            why = dict(attribution=dict(variant, explains=explains(eps_max, variant["max_plastic_strain"])))
        out.append(metric(case, "max_plastic_strain_at_120us", eps_max, PAPER_MAX_PLASTIC_STRAIN, 0.30, **common,
                          passed=bool(within or why["attribution"]["explains"]),
                          judged_by="tolerance" if within else "attribution", **why,
                          source="the paper, Fig. 8: maximum plastic strain ≈ 0.13 (at its dx = 0.06 mm; the "
                                 "particle maximum does not converge as dx halves, "
                                 "scripts/plastic_strain_convergence.py); beyond 30 %, judged by the same run "
                                 "with the copper's AV as Monaghan's α = β = 1",
                          t_end_us=float(res2.frames["time"][-1]) * 1e6,
                          crater_depth_m=summary[kind]["crater"], jet_alone_max_plastic_strain_60us=jet_alone_eps,
                          plastic_work_J_per_m=float(res2.frames["target_plastic_work"][-1]), **zone))
    if len(summary) == 2:
        a, b2 = summary["dem"], summary["rigid"]
        out.append(metric("awj_impact[rigid vs dem]", "crater_depth_type2_over_type1", b2["crater"] / a["crater"], 1.0,
                          0.10, particles=0, steps=0, wall_s=0.0,
                          source="the paper, sec. 4.3: both abrasive models give basically the same crater"))
    return out
