"""The paper's case 1 (Table 3) at the CI size (dx = 2 mm, low-Mach c0 = 20 m/s), float64.

Reference: Newton's law for a single disk in quiescent fluid with gravity, buoyancy and the
model's drag law (Dallavalle C_d, eq. 28) — the single-particle solution unresolved SPH–DEM
models are validated against (Robinson, Ramaioli & Luding 2014; shared/reference/README.md).
"""
import math

import pytest

from jaxsph import integrate
from jaxsph.scenes import sedimentation


@pytest.fixture(scope="module")
def metrics():
    # Table 3's h_c = 2.5 d; the h_c = 4 d run (a second scene and compile, ~57 s) is -m slow below
    before = integrate.trace_count()
    out = {m["metric"]: m for m in sedimentation.validate("ci", dtype="float64", wide_kernel=False)}
    out["_traces"] = integrate.trace_count() - before
    return out


@pytest.fixture(scope="module")
def wide_metrics():
    return {m["metric"]: m for m in sedimentation.validate("ci", dtype="float64")}


def test_terminal_slip_velocity_within_3_percent(metrics):
    m = metrics["terminal_slip_velocity"]
    assert m["rel_error"] <= 0.03, m


def test_slip_velocity_history_within_5_percent(metrics):
    m = metrics["slip_velocity_history_max_error_over_v_t"]
    assert m["value"] <= 0.05, m


def test_disk_velocity_in_tank_frame(metrics):
    # below the slip velocity by the displaced fluid's counter-flow (model property): 6 %
    m = metrics["terminal_disk_velocity"]
    assert m["value"] < m["reference"] and m["rel_error"] <= 0.06, m
    assert m["fluid_velocity_at_disk"] > 0  # the displaced fluid moves up


@pytest.mark.slow
def test_disk_velocity_converges_with_a_wider_coupling_kernel(wide_metrics):
    # h_c = 4 d: the disk itself (not only the slip) within 3 % at terminal and 5 % over the fall
    metrics = wide_metrics
    assert metrics["terminal_disk_velocity_hc_4d"]["rel_error"] <= 0.03, metrics["terminal_disk_velocity_hc_4d"]
    m = metrics["disk_velocity_history_max_error_over_v_t_hc_4d"]
    assert m["value"] <= 0.05, m


def test_arrival_and_rest_without_penetration(metrics):
    assert metrics["arrival_time"]["rel_error"] <= 0.06, metrics["arrival_time"]
    assert metrics["min_gap_to_bed_over_R"]["pass"], metrics["min_gap_to_bed_over_R"]
    assert metrics["final_speed_over_v_t"]["pass"], metrics["final_speed_over_v_t"]


def test_artificial_viscosity_does_not_dominate(metrics):
    assert metrics["artificial_over_physical_viscosity"]["value"] <= 0.1


def test_one_compile_per_scene(metrics):
    # one scene (h_c = 2.5 d): 1 trace, or 0 when an earlier test (test_coupling's neutral disk:
    # same cfg, same save_fn, same chunk length) already compiled it — never one per chunk.
    assert metrics["_traces"] <= 1


def disk_vy(frames):
    return frames["dem_velocity"][:, 0, 1]


# slow (35 s of CI): the drag constants' derivatives stay fast on the jet (tests/test_awj_calibrate.py,
# cd_a and cd_b of eq. 28 against central differences) and reverse mode through a DEM rollout in
# tests/test_calibrate.py
@pytest.mark.slow
def test_drag_coefficient_gradient_matches_central_difference():
    # d(loss)/d(log C_d) through a 500-step coupled rollout (float64, checkpointed) against a
    # central difference of the same loss: 1e-3 relative (issue #3; measured ~1e-8 over 1 000 steps;
    # scripts/calibrate_sedimentation.py checks 3 663 and 10 323 steps)
    import numpy as np

    from jaxsph import calibrate

    cfg, params, state = sedimentation.build(dx=2.0e-3, dtype="float64", drag_law="constant", cd=3.0)
    n_frames, spf = 10, 50
    state0, nbrs = integrate.prepare(cfg, params, state)
    t = (np.arange(n_frames) + 1) * spf * float(params.dt)
    target = sedimentation.reference_velocity(cfg, params, t, porosity=float(state0.dem.porosity[0]))
    names = ("coupling.cd",)
    loss = calibrate.make_loss(cfg, state0, nbrs, n_frames, spf, sedimentation.save_disk, disk_vy, target, names)
    theta = calibrate.to_theta(params, names)
    import jax

    g = float(jax.grad(loss)(theta, params)["coupling.cd"])
    h = 1e-4
    fd = float((loss({"coupling.cd": theta["coupling.cd"] + h}, params)
                - loss({"coupling.cd": theta["coupling.cd"] - h}, params)) / (2 * h))
    assert g != 0.0
    assert abs(g - fd) <= 1e-3 * abs(fd), (g, fd)


def _dallavalle_terminal(rho_p, rho_f, mu, d, g, eps):
    """v_t of (ρ_p − ρ_f) V g = 0.75 C_d ε^-1.65 ρ_f v² V/d, C_d = (0.63 + 4.8/sqrt(Re))², Re = ε ρ_f v d/μ
    (eq. 28's dilute branch, Wen–Yu exponent), by bisection — independent of jaxsph.coupling."""
    lo, hi = 0.0, 10.0
    for _ in range(200):
        v = 0.5 * (lo + hi)
        cd = (0.63 + 4.8 / math.sqrt(eps * rho_f * v * d / mu)) ** 2
        lo, hi = (v, hi) if 0.75 * cd * eps ** -1.65 * rho_f * v * v / d < (rho_p - rho_f) * g else (lo, v)
    return 0.5 * (lo + hi)


def test_fall_metrics_score_the_run_not_the_defaults():
    """Issue #13: the reference of fall_metrics takes ρ_p from params.dem.density, d from the frames'
    radius and g from params.gravity. Synthetic frames = the exact single-particle solution of a
    disk with ρ_p = 2000 kg/m³, d = 3 mm under g = 7 m/s² (all off the defaults) must score ~0
    (before: every run was scored against ρ_p = 1250, d = 2.5 mm, g = 9.81 — a 175 % history error
    and a 0.96 s bed time for a ρ_p = 2000 run that lands at 0.36 s)."""
    import numpy as np

    from jaxsph import params as P

    rho_p, d, g, eps = 2000.0, 3.0e-3, 7.0, 0.97
    cfg, params, state = sedimentation.build(dx=2.0e-3, dtype="float64", rho_p=rho_p, diameter=d)
    params = params._replace(gravity=params.gravity.at[1].set(-g))
    assert float(P.get(params, "dem.density")) == rho_p
    R = float(state.dem.radius[0])
    assert R == 0.5 * d and float(state.dem.mass[0]) == pytest.approx(rho_p * math.pi * R * R, rel=1e-15)

    v_t = sedimentation.terminal_velocity(cfg, params, porosity=eps)
    assert v_t == pytest.approx(_dallavalle_terminal(rho_p, 1000.0, 0.01, d, g, eps), rel=1e-9)

    # the exact reference fall from the release height, frames every 5 ms, at rest on the bed after
    y_rel = float(state.dem.position[0, 1]) - cfg.extra("y0")
    t_fine = np.linspace(0.0, 1.0, 100001)
    v_fine = sedimentation.reference_velocity(cfg, params, t_fine, porosity=eps)
    y_fine = y_rel + np.concatenate([[0.0], np.cumsum(0.5 * (v_fine[1:] + v_fine[:-1]) * np.diff(t_fine))])
    landed = y_fine <= R
    y_fine, v_fine = np.where(landed, R, y_fine), np.where(landed, 0.0, v_fine)
    t = 0.005 * np.arange(1, 201)
    y, vy = np.interp(t, t_fine, y_fine), np.interp(t, t_fine, v_fine)
    zeros = np.zeros((len(t), 1, 2))
    frames = {"time": t, "dem_position": zeros + np.stack([0 * y, y + cfg.extra("y0")], -1)[:, None],
              "dem_velocity": zeros + np.stack([0 * vy, vy], -1)[:, None], "dem_fluid_velocity": zeros,
              "dem_porosity": np.full((len(t), 1), eps), "dem_radius": np.full((len(t), 1), R)}
    m = sedimentation.fall_metrics(cfg, params, frames)
    print({k: m[k] for k in ("terminal", "terminal_ref", "history", "t_arrival", "t_arrival_ref")})
    assert m["porosity"] == pytest.approx(eps, rel=1e-12)
    assert m["terminal_ref"] == pytest.approx(v_t, rel=1e-9)
    # the mean from 95 % of v_t on: 0.5 % below v_t for the exact solution itself
    assert m["terminal"] == pytest.approx(v_t, rel=1e-2)
    assert m["history"] < 1e-3 and m["history_slip"] < 1e-3
    assert abs(m["t_arrival"] - m["t_arrival_ref"]) <= 0.005  # within one frame
    assert m["t_arrival"] < 0.5

    # the run plan covers a slow disk's fall: 1.35 × its reference arrival
    cfg_l, params_l, _ = sedimentation.build(dx=2.0e-3, dtype="float64", rho_p=1050.0)
    n_frames, spf = sedimentation.run_plan(cfg_l, params_l)
    assert n_frames * spf * float(params_l.dt) >= 1.3 * sedimentation.reference_arrival(cfg_l, params_l)
