"""One rigid steel abrasive (d = 0.24 mm, 7800 kg/m³; the paper's Table 5) hitting the OFHC copper
block of the paper's jet case (8.04 mm wide, 2.40 mm high, dx = d_ini = 0.06 mm) normally at
170 m/s, without water, with either abrasive model of the paper (sec. 4.3):

* ``abrasive="dem"`` (Type 1): one DEM disk in the penalty contact of eq. 23 with the solid
  particles within R + d_ini of its centre;
* ``abrasive="rigid"`` (Type 2): a rigid body of SPH particles on concentric rings (``rigid.py``),
  each in the same eq. 23 contact with the solid particles within d_ini of it.

Both carry the disk's mass ρ π R² and inertia ½ M R², so they hit with the same momentum and energy.

Copper: Mie–Grüneisen eq. 13 (Table 2) with e = 0, G = 46.3 GPa, Johnson–Cook eq. 12 (isothermal)
with radial return. The base is held by ``base_layers`` rows of support particles (prescribed zero
velocity).

The defaults are chosen so that the energy the abrasive loses is accounted for by the physics
(target kinetic, elastic and contact-spring energy, plastic work, eq. 23's frictional heating) and
not by numerical terms; each choice was measured (Type 1, float32, 4 µs; the balance without /
with the artificial-viscosity heat, all physical terms counted):

* ``gradient_correction=False``: eq. 10's plain SPH gradient, the paper's. The stress rate then
  uses the velocity gradient that is work-conjugate to eq. 10's stress term, so elastic energy and
  plastic work match the work of the internal forces. With the Bonet–Lok corrected gradient they
  do not at the free surface under the abrasive, and energy was created (total 1.09 at α = 0.1).
* ``alpha = beta = 0.01`` with ``av_reconstruction=True`` (Π on the limited, reconstructed velocity
  jump, ``solid.reconstructed_approach``): Monaghan's Π with α = β = 1 took 54 % of the lost energy
  (so half the plastic work and half the crater depth were missing); α = β = 0.05: 8 %,
  0.02: 5 %, 0.01: 3.4 % (0.972 / 1.006). With α = 0 the total is 1.007: the conservative core
  neither gains nor loses energy, the small Π only damps particle-scale noise.
* ``artificial_stress=False``: the Gray–Monaghan–Swift term does work that no energy accounts for
  (total 1.10 with it at α = 0.01); without it the closest two copper particles stay 0.66 Δp apart
  and 0.07 % are closer than 0.7 Δp (no tensile clumping in this compressive impact).
* ``penetration=0.999`` (eq. 23's χ): a softer penalty (k = 0.002 m_a/Δt²) whose contact particles
  do not ring: χ = 0.9 at α = 0 gave 1.057. Solid particles keep ≥ 0.39 R (Type 1) / 0.06 R
  (Type 2) from the abrasive's surface.

Gradients: with α = β = 0.01 the particle-scale motion under the abrasive is chaotic, so a rollout
is a rough function of the parameters (jax.grad is the exact local derivative, central differences
with steps ≥ 1e-4 disagree with it). For calibration through the impact pass ``alpha=beta=0.1`` or
more (AD and differences agree to 2e-4 at 0.1, 5e-5 at 1; the AV then takes 11 % / 44 % of the
energy).
"""
from __future__ import annotations

import math

import jax.numpy as jnp
import numpy as np

from .. import params as P
from .. import dem, diagnostics, rigid, solid
from ..config import DemModel, Physics, RigidModel, SceneConfig, SolidModel
from ..state import make_dem_state, make_solid_state, make_state
from ._geometry import lattice
from . import _checks as C
from ._overrides import merge_overrides
from ._solid import time_plan

ABRASIVES = ("dem", "rigid")
DEFAULTS = dict(abrasive="dem", dx=0.06e-3, width=8.04e-3, height=2.40e-3, base_layers=3, diameter=0.24e-3, rho_abrasive=7800.0,
                speed=170.0, h_factor=1.25, alpha=0.01, beta=0.01, as_epsilon=0.3, artificial_stress=False,
                plastic=True, gradient_correction=False, av_reconstruction=True, penetration=0.999, friction=0.3, friction_cap=True, contact_point="particle",
                dtype="float32", dt=None, safety=1.0, t_end=4.0e-6, n_frames=40)


RULES = dict(C.SOLID_RULES, abrasive=("choice", ""), dx=("> 0", "particle spacing [m]"),
             width=("> 0", "copper block width [m]"), height=("> 0", "copper block height [m]"),
             base_layers=("int >= 1", "rows of support particles holding the block"),
             diameter=("> 0", "abrasive diameter [m]"), rho_abrasive=("> 0", "abrasive density [kg/m^3]"),
             speed=("finite", "impact speed [m/s]"), plastic=("bool", ""), av_reconstruction=("bool", ""),
             penetration=("[0, 1)", "penetration index χ of eq. 23"),
             friction=(">= 0", "Coulomb friction coefficient μ of eq. 23's cap"), friction_cap=("bool", ""),
             contact_point=("choice", ""), t_end=("> 0", "end time of the run [s]"),
             n_frames=("int >= 1", "number of output frames"))


def _merge(overrides):
    o = C.check("abrasive_impact", merge_overrides("abrasive_impact", overrides, DEFAULTS), RULES)
    for key in ("width", "height"):
        C.at_least(key, o[key], o["dx"], "copper block width / height [m]", lo_text=f"dx = {o['dx']!r}")
    return o


def build(**overrides):
    o = _merge(overrides)
    if o["abrasive"] not in ABRASIVES:
        raise ValueError(f"abrasive = {o['abrasive']!r}: must be one of {ABRASIVES} (Type 1 DEM disk, Type 2 rigid "
                         "SPH body)")
    type2 = o["abrasive"] == "rigid"
    dx, r = o["dx"], 0.5 * o["diameter"]
    nx, ny = int(round(o["width"] / dx)), int(round(o["height"] / dx))
    x0 = 4 * dx
    y0 = (o["base_layers"] + 4) * dx
    block = lattice(x0, y0, nx, ny, dx)
    base = lattice(x0, y0 - o["base_layers"] * dx, nx, o["base_layers"], dx)
    y_top = y0 + ny * dx - 0.5 * dx  # centre of the top row
    centre = (x0 + 0.5 * nx * dx, y_top + r + 1.5 * dx)  # just outside the contact range R + d_ini
    box = (2 * x0 + nx * dx, y_top + 12 * r)
    dtype = o["dtype"]
    model = SolidModel(eos="mie_gruneisen", plasticity="johnson_cook" if o["plastic"] else None,
                       artificial_stress=bool(o["artificial_stress"]),
                       gradient_correction=bool(o["gradient_correction"]),
                       av_reconstruction=bool(o["av_reconstruction"]))
    # t_end, n_frames (checked by _merge) are the run plan, not the config: see run_plan
    extras = (("y_top", y_top), ("radius", r), ("abrasive", o["abrasive"]))
    sp = P.copper_params(alpha=o["alpha"], beta=o["beta"], as_epsilon=o["as_epsilon"], plastic=bool(o["plastic"]),
                         dtype=dtype)
    pos = np.concatenate([block, base])
    rho0 = float(sp.eos.rho0)
    n_sol = len(pos)
    mass = np.full(n_sol, rho0 * dx * dx)
    density = np.full(n_sol, rho0)
    velocity = np.zeros((n_sol, 2))
    common = dict(name="abrasive_impact", n_fluid=0, n_wall=0, n_solid=len(block), n_support=len(base), dx=dx,
                  h=o["h_factor"] * dx, box=box, dtype=dtype, extras=extras)
    params = P.Params(fluid=None, gravity=jnp.zeros(2, dtype), dt=jnp.asarray(1.0, dtype), solid=sp)
    v0 = (0.0, -o["speed"])
    if type2:
        # no water here: the rigid particles' SPH mass and density (fluid-facing) take no part
        body, area_j = rigid.make_rigid_disk(centre, r, dx, o["rho_abrasive"], velocity=v0, dtype=dtype)
        x_j, v_j = (np.asarray(a) for a in rigid.particle_kinematics(body))
        cfg = SceneConfig(**common, n_rigid=len(x_j), n_bodies=1,
                          physics=Physics(fluid=None, walls=None, gravity=False, solid=model,
                                          rigid=RigidModel(solid_friction_cap=bool(o["friction_cap"]))))
        params = params._replace(rigid=P.rigid_params(o["penetration"], o["friction"], dtype=dtype))
        state = make_state(np.concatenate([pos, x_j]), np.concatenate([velocity, v_j]),
                           np.concatenate([density, np.full(len(x_j), o["rho_abrasive"])]),
                           np.concatenate([mass, np.full(len(x_j), o["rho_abrasive"] * area_j)]), dtype=dtype,
                           solid=make_solid_state(n_sol, dtype), rigid=body)
    else:
        h_c = 0.5 * (r + dx) * 1.05  # 2 h_c >= R + d_ini: the SPH-to-disk search supplies the eq. 23 candidates
        dem_model = DemModel(walls=(), friction=False, solid_contact=True, solid_contact_point=o["contact_point"],
                             solid_friction_cap=bool(o["friction_cap"]))
        cfg = SceneConfig(**common, h_c=h_c, n_points=1,
                          physics=Physics(fluid=None, walls=None, gravity=False, solid=model, dem=dem_model))
        params = params._replace(dem=P.dem_params(k_n=1.0, penetration=o["penetration"], friction=o["friction"],
                                                  dtype=dtype))
        disk = make_dem_state(np.asarray(centre), r, o["rho_abrasive"], velocity=v0, dtype=dtype)
        state = make_state(pos, velocity, density, mass, dtype=dtype, dem=disk, solid=make_solid_state(n_sol, dtype))
    return cfg, C.finish(cfg, params, state, o["dt"], o["safety"]), state


def run_plan(cfg, params, t_end=None, n_frames=None):
    """(n_frames, steps_per_frame) covering ``t_end`` [s] (defaults: DEFAULTS "t_end", "n_frames")."""
    return time_plan(DEFAULTS, params, t_end, n_frames)


_SAVES = {}


def abrasive_motion(state):
    """(centre [2], velocity [2], kinetic energy incl. rotation) of the abrasive, either model."""
    if state.rigid is not None:
        rs = state.rigid
        return rs.position[0], rs.velocity[0], rigid.kinetic_energy(rs)
    d = state.dem
    ke = jnp.sum(0.5 * d.mass * jnp.sum(d.velocity ** 2, axis=1) + 0.5 * d.inertia * d.omega ** 2)
    return d.position[0], d.velocity[0], ke


def make_save(cfg):
    s0, s1 = cfg.solid_range

    def save(params, state):
        m = state.mass[s0:s1]
        so = state.solid
        centre, v_abr, ke_abrasive = abrasive_motion(state)
        e = diagnostics.target_energy(cfg, params, state)
        ke_target, elastic, plastic, heat, friction = (e[k] for k in ("kinetic", "elastic", "plastic_work",
                                                                     "av_heat", "friction_heat"))
        if state.rigid is not None:
            r0, r1 = cfg.phases["rigid"]
            springs = dem.penalty_energy(params.dt, params.rigid.penetration, cfg.dx, state.position[r0:r1], 0.0,
                                         state.position[s0:s1], m)
        else:
            springs = dem.penalty_energy(params.dt, params.dem.penetration, cfg.dx, state.dem.position,
                                         state.dem.radius, state.position[s0:s1], m)
        gap = jnp.min(jnp.linalg.norm(state.position[s0:s1] - centre, axis=1)) - cfg.extra("radius")
        return {"position": state.position, "velocity": state.velocity, "density": state.density,
                "plastic_strain": so.plastic_strain,
                "abrasive_position": centre, "abrasive_velocity": v_abr,
                "ke_abrasive": ke_abrasive, "ke_target": ke_target, "elastic_energy": elastic,
                "plastic_work": plastic, "av_heat": heat, "friction_heat": friction, "contact_energy": springs,
                "external_work": e["external_work"],
                "min_gap": gap}

    return _SAVES.setdefault(cfg, save)


def impact_metrics(cfg, params, state0, frames):
    """Energy balance, penetration, crater depth and maximum plastic strain of a run."""
    ke0 = float(abrasive_motion(state0)[2])
    lost = ke0 - frames["ke_abrasive"]
    # what the physics stores or dissipates: the target's kinetic and elastic energy (with eq. 23's
    # springs, which stand in for the contact's elastic compliance), its plastic work and the
    # frictional heating of eq. 23's tangential force; the artificial viscosity's heat is numerical
    stored = (frames["ke_target"] + frames["elastic_energy"] + frames["contact_energy"] + frames["plastic_work"]
              + frames["friction_heat"])
    with_heat = stored + frames["av_heat"]
    k = int(np.argmax(lost))  # the moment of largest transfer
    s0, _ = cfg.solid_range
    pos0 = np.asarray(state0.position)
    top = np.nonzero(np.abs(pos0[s0:s0 + cfg.n_solid, 1] - cfg.extra("y_top")) < 0.25 * cfg.dx)[0]
    y_end = frames["position"][-1][s0 + top, 1]
    crater = float(cfg.extra("y_top") - y_end.min())
    r = cfg.extra("radius")
    jc = params.solid.johnson_cook
    eps_max = float(frames["plastic_strain"][-1].max())
    # the target's own first law: its energies' change against what eq. 23 delivered to it (the
    # reaction's work at its velocity plus the friction heat; SolidState.external_work)
    gained_end = float(frames["ke_target"][-1] + frames["elastic_energy"][-1] + frames["plastic_work"][-1]
                       + frames["friction_heat"][-1] + frames["av_heat"][-1])
    return dict(ke0=ke0, lost_end=float(lost[-1]), stored_end=float(stored[-1]),
                target_first_law_end=gained_end / float(frames["external_work"][-1]),
                balance_end=float(stored[-1] / lost[-1]), balance_peak=float(stored[k] / lost[k]),
                balance_with_heat_end=float(with_heat[-1] / lost[-1]), av_heat_end=float(frames["av_heat"][-1]),
                friction_heat_end=float(frames["friction_heat"][-1]), plastic_work_end=float(frames["plastic_work"][-1]),
                contact_energy_end=float(frames["contact_energy"][-1]),
                min_gap_over_R=float(frames["min_gap"].min() / r), crater_depth=crater,
                max_plastic_strain=eps_max,
                rebound_speed=float(np.linalg.norm(frames["abrasive_velocity"][-1])),
                flow_stress=(float(solid.johnson_cook_yield(0.5 * eps_max, 0.0, jc)) if jc is not None else float("nan")))


def crater_estimate(ke, flow_stress, radius):
    """Order-of-magnitude crater depth δ [m] of a rigid cylinder (2D): plastic work ≈ kinetic energy
    ≈ σ_flow × displaced area, with the area of a circular segment of depth δ ≈ (4/3) sqrt(2Rδ) δ."""
    area = ke / flow_stress
    return (3.0 * area / (4.0 * math.sqrt(2.0 * radius))) ** (2.0 / 3.0)


def validate(size="ci", dtype="float32"):
    """Metrics for `jaxsph validate abrasive_impact`, both abrasive models (CI = the paper's dx)."""
    from .. import driver
    from ._validate import metric

    out, summary = [], {}
    for model in ABRASIVES:
        case = f"abrasive_impact[{model}]"
        cfg, params, state = build(abrasive=model, dtype=dtype, dx=0.06e-3 if size == "ci" else 0.03e-3)
        n_frames, spf = run_plan(cfg, params)
        res = driver.run(cfg, params, state, n_frames=n_frames, steps_per_frame=spf, save_fn=make_save(cfg),
                         progress=False)
        m = summary[model] = impact_metrics(cfg, params, state, res.frames)
        common = dict(particles=cfg.n_sph, steps=n_frames * spf, wall_s=res.wall_s + res.compile_s)
        est = crater_estimate(m["lost_end"], m["flow_stress"], cfg.extra("radius"))
        out += [
            metric(case, "energy_balance_with_av_heat", m["balance_with_heat_end"], 1.0, 0.05, **common,
                   source="energy conservation: abrasive KE lost = target KE + elastic (incl. eq. 23 springs) + "
                          "plastic work + eq. 23 friction heat + artificial-viscosity heat"),
            metric(case, "energy_stored_over_abrasive_energy_lost", m["balance_end"], 1.0, 0.05, **common,
                   source="the issue's balance: abrasive KE lost = target KE + elastic + plastic work, with eq. 23's "
                          "springs and frictional heat counted, the numerical AV heat not",
                   av_heat_over_lost=m["av_heat_end"] / m["lost_end"],
                   friction_heat_over_lost=m["friction_heat_end"] / m["lost_end"],
                   plastic_work_over_lost=m["plastic_work_end"] / m["lost_end"]),
            metric(case, "min_gap_particle_to_abrasive_surface_over_R", m["min_gap_over_R"], 0.0, 0.0,
                   passed=bool(m["min_gap_over_R"] > 0.0), rel_error=max(-m["min_gap_over_R"], 0.0), **common,
                   source="eq. 23: no solid particle inside the abrasive"),
            metric(case, "crater_depth_m", m["crater_depth"], est, 1.0, **common,
                   source="order of magnitude: KE ≈ σ_flow × displaced area of a circular segment",
                   max_plastic_strain=m["max_plastic_strain"], rebound_speed=m["rebound_speed"]),
        ]
    a, b = summary["dem"], summary["rigid"]
    for key in ("crater_depth", "max_plastic_strain"):
        out.append(metric("abrasive_impact[rigid vs dem]", f"{key}_type2_over_type1", b[key] / a[key], 1.0, 0.3,
                          particles=0, steps=0, wall_s=0.0,
                          source="the paper, sec. 4.3: both abrasive models give basically the same plastic strain"))
    return out
