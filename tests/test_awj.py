"""The water-jet case's pairings together (scene awj_impact): water (Mie–Grüneisen eq. 8), copper
(eqs. 9–13), the fluid–solid interface, and the abrasive as Type 1 (DEM disk: porosity coupling
eqs. 24–30, penalty contact eq. 23) or Type 2 (rigid SPH body in the water and on the copper).

Reference: Newton's third law. In a free configuration (no walls, no supports, no inlet, no
gravity) every pair force is equal and opposite, so the total linear momentum Σ m v of the SPH
particles (the rigid body's particles through their body, M V) plus that of the DEM disk stays
what it was, to round-off, with every pairing acting."""
import dataclasses

import numpy as np
import pytest

from jaxsph import integrate, scenes

SMALL = dict(width=1.44e-3, height=0.36e-3, base_layers=2, jet_width=0.36e-3, dtype="float64")


def free_configuration(kind):
    """The small jet scene with the abrasive 0.5 dx outside eq. 23's range, the jet's front 3 dx
    above the copper, then made free: supports become free copper, the inlet and its pool go (the
    buffer slots become free water moving at V; the parked slots are removed)."""
    r = 0.12e-3
    cfg, params, state = scenes.build("awj_impact", abrasive=kind, release_height=r + 0.06e-3 + 0.03e-3, **SMALL)
    from jaxsph.state import PARKED

    keep = np.ones(cfg.n_sph, bool)
    keep[:cfg.n_fluid] = np.asarray(state.pool.role) != PARKED  # the parked slots go with the pool
    rows = {k: getattr(state, k)[keep] for k in ("position", "velocity", "density", "mass", "acceleration",
                                                  "density_rate")}
    free = cfg.replace(n_fluid=int(np.sum(keep[:cfg.n_fluid])), n_solid=cfg.n_solid + cfg.n_support, n_support=0,
                       physics=dataclasses.replace(cfg.physics, inlet=None))
    return free, params._replace(inlet=None), state._replace(pool=None, **rows)


def momentum(cfg, state):
    m, v = np.asarray(state.mass), np.asarray(state.velocity)
    keep = np.ones(cfg.n_sph, bool)
    p = np.zeros(2)
    if state.rigid is not None:
        r0, r1 = cfg.phases["rigid"]
        keep[r0:r1] = False
        p += np.sum(np.asarray(state.rigid.mass)[:, None] * np.asarray(state.rigid.velocity), axis=0)
    if state.dem is not None:
        p += np.sum(np.asarray(state.dem.mass)[:, None] * np.asarray(state.dem.velocity), axis=0)
    p += np.sum(m[keep, None] * v[keep], axis=0)
    scale = np.sum(m[keep] * np.linalg.norm(v[keep], axis=1))
    return p, scale


@pytest.mark.parametrize("kind", ["dem", "rigid"])
def test_free_configuration_conserves_momentum_with_every_pairing(kind):
    cfg, params, state = free_configuration(kind)
    state, nbrs = integrate.prepare(cfg, params, state)
    p0, scale = momentum(cfg, state)
    out, nbrs, frames = integrate.rollout(cfg, params, state, nbrs, 1, 300)
    assert int(out.error) == 0 and not int(nbrs.sph.overflow)
    p1, _ = momentum(cfg, out)
    # every pairing acted: the water touched the copper, the abrasive touched the water and the copper
    s0, s1 = cfg.solid_range
    assert np.max(np.abs(np.asarray(out.velocity[s0:s1]))) > 1.0
    body = out.dem if kind == "dem" else out.rigid
    assert float(body.velocity[0, 1]) > -190.0  # stopped by the copper from the jet's 200 m/s
    np.testing.assert_allclose(p1, p0, rtol=0, atol=1e-12 * scale)


def test_jet_force_is_the_control_volume_balance():
    """jet_force on frames of a steady jet: mass flux ṁ enters at −V, leaves sideways at v_y = 0 and
    the domain's momentum is constant, so the water feels ṁ V upward (the momentum theorem)."""
    from jaxsph.scenes import awj_impact as A

    t = np.linspace(0.0, 1e-5, 11)
    mdot, v = 192.0, 200.0
    frames = {"time": t, "domain_momentum": np.tile([0.0, -3.0], (11, 1)),
              "inflow_momentum": np.stack([0 * t, -mdot * v * t], axis=1),
              "outflow_momentum": np.stack([0.3 * mdot * t, 0 * t], axis=1)}
    assert A.jet_force(frames, 2e-6) == pytest.approx(mdot * v, rel=1e-12)
    frames["domain_momentum"] = np.stack([0 * t, -3.0 + 1e5 * t], axis=1)  # the domain slowing: more force
    assert A.jet_force(frames, 2e-6) == pytest.approx(mdot * v + 1e5, rel=1e-12)
    with pytest.raises(ValueError, match="t0 = 0.0001 s leaves fewer than two frames"):
        A.jet_force(frames, 1e-4)


def test_first_contact_time_interpolates_and_takes_the_approach_speed():
    from jaxsph.scenes import awj_impact as A

    cfg, _, _ = scenes.build("awj_impact", abrasive="dem", release_height=0.5e-3, **SMALL)
    reach = A.contact_range(cfg)
    assert reach == pytest.approx(0.12e-3 + 0.06e-3)
    frames = {"time": np.array([0.0, 1.0, 2.0]), "abrasive_distance": np.array([3.0, 2.0, 0.0]) * reach,
              "abrasive_velocity": np.array([[0.0, -200.0], [0.0, -190.0], [0.0, -150.0]])}
    t, v = A.first_contact(cfg, frames)
    # the time interpolated to the crossing; the speed the approach speed of the frame before it
    assert t == pytest.approx(1.5) and v == pytest.approx(190.0)
    assert A.speed_at_distance(frames, reach)[1] == pytest.approx(170.0)
    frames["abrasive_distance"] = frames["abrasive_distance"] + 5 * reach
    assert all(np.isnan(A.first_contact(cfg, frames)))


def test_plastic_strain_zones_split_at_the_abrasive():
    from jaxsph.scenes import awj_impact as A

    cfg, _, state = scenes.build("awj_impact", abrasive="dem", release_height=0.5e-3, **SMALL)
    s0, s1 = cfg.solid_range
    pos = np.asarray(state.position)[s0:s1]
    x_ax, y_top, r = cfg.extra("x_axis"), cfg.extra("y_top"), cfg.extra("radius")
    below = int(np.argmin(np.hypot(pos[:, 0] - x_ax, pos[:, 1] - y_top)))  # under the impact point
    edge = int(np.argmin(np.hypot(pos[:, 0] - x_ax - 0.45e-3, pos[:, 1] - y_top)))  # at the jet's edge
    eps = np.zeros(s1 - s0)
    eps[below], eps[edge] = 0.1, 0.2
    state = state._replace(solid=state.solid._replace(plastic_strain=np.asarray(eps, state.density.dtype)))
    frames = {"abrasive_distance": np.array([3 * r, r]),
              "abrasive_position": np.array([[x_ax, y_top + 4 * r], [x_ax, y_top + 2 * r]])}
    z = A.plastic_strain_zones(cfg, frames, state)
    # the closest approach's frame places the zone: 3 R around (x_ax, y_top + 2R) holds the
    # particle below the impact point, not the one 0.45 mm away
    assert z["abrasive_zone_max_plastic_strain"] == pytest.approx(0.1)
    assert z["outside_abrasive_zone_max_plastic_strain"] == pytest.approx(0.2)
    assert z["max_at_x_over_dx"] == pytest.approx((pos[edge, 0] - x_ax) / cfg.dx)
    assert z["max_at_depth_over_dx"] == pytest.approx((y_top - pos[edge, 1]) / cfg.dx, abs=1e-6)
    # read at the paper's h = 75 µm: the top-row spike shares its weight W(0) with the lattice
    # neighbours within 2h (eq. 3's shape, Shepard-normalised; equal volumes on the lattice)
    q = np.hypot(*(pos - pos[edge]).T) / A.PAPER_H
    w = np.where(q < 1, 2 / 3 - q ** 2 + q ** 3 / 2, np.clip(2 - q, 0, None) ** 3 / 6)
    assert z["max_plastic_strain_at_1_paper_h"] == pytest.approx(0.2 * (2 / 3) / w.sum(), rel=1e-6)
    assert 0.05 < z["max_plastic_strain_at_1_paper_h"] < 0.2 * 0.5  # diluted, not lost
    # a zone radius that is no radius is refused, naming the field
    with pytest.raises(ValueError, match="reach = 0.0: must be a finite number > 0"):
        A.plastic_strain_zones(cfg, frames, state, reach=0.0)


def test_plastic_strain_attribution_reruns_the_run_with_one_choice_changed(monkeypatch):
    """plastic_strain_attribution re-runs validate's own case (run_case at the run's size and dtype)
    with only the copper's AV changed to Monaghan's α = β = 1 and refuses a variant that differs from
    the run in anything else; ``explains`` holds only when the run is outside 30 % of the paper's 0.13
    and the variant inside. The rerun itself is replaced by a recorder here (its measured values,
    ~1.5 min at the CI size, are in validate's record and the README)."""
    from jaxsph.scenes import awj_impact as A

    assert A.explains(0.174, 0.1375) and not A.explains(0.16, 0.1325) and not A.explains(0.239, 0.2)
    assert not A.explains(0.239, 0.08)  # a variant that overshoots below 0.091 explains nothing
    small = dict(abrasive="dem", release_height=0.5e-3, **SMALL)
    cfg, params, _ = scenes.build("awj_impact", **small)
    calls = []

    def rerun(kind, size, dtype, t_end=None, **choice):
        calls.append((kind, size, dtype, t_end, choice))
        return (*scenes.build("awj_impact", **small, **choice), None)

    monkeypatch.setattr(A, "run_case", rerun)
    # past both checks (the variant is the run with the AV changed) to reading the (absent) result
    with pytest.raises(AttributeError, match="'NoneType' object has no attribute 'cfg'"):
        A.plastic_strain_attribution(cfg, params, size="ci")
    assert calls[0][:4] == ("dem", "ci", cfg.dtype, 120e-6) and calls[0][4] == A.MONAGHAN_AV
    # a run whose eq. 23 differs from what run_case rebuilds (μ = 0.1): refused, not misattributed
    cfg2, params2, _ = scenes.build("awj_impact", **small, friction=0.1)
    with pytest.raises(ValueError, match="params differ from the run's in more than the copper's"):
        A.plastic_strain_attribution(cfg2, params2, size="ci")
    cfg3, params3, _ = scenes.build("awj_impact", **small, artificial_stress=True)
    with pytest.raises(ValueError, match="config differs from the run's in more than the copper's AV"):
        A.plastic_strain_attribution(cfg3, params3, size="ci")
