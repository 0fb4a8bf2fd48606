"""Solid–abrasive penalty contact (eq. 23) in the abrasive_impact scene on OFHC copper (Johnson–Cook
eq. 12, Mie–Grüneisen eq. 13), float64, the paper's dx = 0.06 mm, with both abrasive models: Type 1
(one DEM disk) and Type 2 (a rigid body of SPH particles).

References: eq. 23 (no solid particle inside the abrasive); conservation of energy; the stability bounds of
integrate.stability_bounds (the solid's acoustic CFL); the paper's Δt = 2e-9 s (Table 5); plastic
strain never decreases (radial return).
"""
import numpy as np
import pytest

from jaxsph import integrate
from jaxsph.scenes import abrasive_impact as ai


MODELS = ("dem", "rigid")
PAPER_DT = 2.0e-9
# The paper's Δt runs in frames of the CFL run's 33 steps (conftest.impact_run: one compiled rollout
# per model): 23 frames = 1.52 µs, the first frame count to cover the CFL run's 1.5 µs.
PAPER_DT_FRAMES = 23


@pytest.fixture(scope="session", params=MODELS)
def abrasive(request):
    return request.param


@pytest.fixture
def impact_cfl(abrasive, impact_run):
    return impact_run(abrasive)


@pytest.fixture
def impact_paper_dt(abrasive, impact_run):
    return impact_run(abrasive, PAPER_DT_FRAMES, dt=PAPER_DT)


def test_runs_at_the_cfl_limit_and_at_the_papers_dt(impact_cfl, impact_paper_dt):
    assert impact_paper_dt[3].frames["time"][-1] >= impact_cfl[3].frames["time"][-1] - 1e-15  # both reach 1.5 µs
    for cfg, params, state, res in (impact_cfl, impact_paper_dt):
        assert np.all(np.isfinite(res.frames["position"][-1]))
        # the abrasive has been stopped and turned back by the copper
        assert res.frames["abrasive_velocity"][-1][1] > 0.0
    bound = min(integrate.stability_bounds(impact_cfl[0], impact_cfl[1], state=impact_cfl[2]).values())
    assert float(impact_cfl[1].dt) == pytest.approx(bound, rel=1e-6)
    assert float(impact_paper_dt[1].dt) == PAPER_DT < bound


def test_dt_above_the_cfl_limit_is_refused(impact_cfl):
    cfg, params, state, _ = impact_cfl
    bound = min(integrate.stability_bounds(cfg, params, state=state).values())
    with pytest.raises(ValueError, match="solid acoustic CFL 0.2"):
        integrate.check_dt(cfg, params._replace(dt=params.dt * 0 + 1.2 * bound), state=state)


def test_no_penetration_of_the_abrasive(impact_cfl, impact_paper_dt):
    # eq. 23 (χ = 0.999 in the scene) keeps every solid particle outside the abrasive's surface R: Type 1
    # acts from R + d_ini on, Type 2 from d_ini beyond its outer ring at R − d_ini/2
    for cfg, params, state, res in (impact_cfl, impact_paper_dt):
        r = cfg.extra("radius")
        assert res.frames["min_gap"].min() > 0.1 * cfg.dx, res.frames["min_gap"].min() / r


def test_energy_is_conserved_with_the_artificial_viscosity_heat(impact_cfl):
    # energy conservation: abrasive KE lost = target KE + elastic (with eq. 23's springs) + plastic
    # work + eq. 23's frictional heat + AV heat; measured 1.006–1.007 over 4 µs (float32)
    cfg, params, state, res = impact_cfl
    m = ai.impact_metrics(cfg, params, state, res.frames)
    assert abs(m["balance_with_heat_end"] - 1.0) < 0.02, m


def test_energy_balance_without_the_artificial_viscosity_heat(impact_cfl):
    # the issue's balance: abrasive KE lost = target KE + elastic + plastic work (with eq. 23's
    # springs and frictional heat, physical terms), ± 5 %; the numerical AV heat is < 5 % of it
    cfg, params, state, res = impact_cfl
    m = ai.impact_metrics(cfg, params, state, res.frames)
    assert abs(m["balance_end"] - 1.0) < 0.05, m
    assert m["av_heat_end"] < 0.05 * m["lost_end"], m
    assert m["plastic_work_end"] > 0.5 * m["lost_end"], m  # most of it goes into plastic work


def test_the_target_s_first_law(impact_cfl):
    # the copper alone: the change of its kinetic + elastic energy + plastic work + AV and friction
    # heat equals what eq. 23 delivered to it (the reaction's work at its velocity plus the friction
    # heat, SolidState.external_work); the copper starts at rest and unstressed. Measured 1.0057 (Type 1)
    # and 1.0062 (Type 2) at 1.5 µs, float64, the same as the abrasive-side balance with the AV heat
    cfg, params, state, res = impact_cfl
    m = ai.impact_metrics(cfg, params, state, res.frames)
    assert abs(m["target_first_law_end"] - 1.0) < 0.02, m


def test_type1_and_type2_agree(impact_run):
    # the two abrasive models of one abrasive (the paper, sec. 4.3: "basically the same" plastic
    # strain): crater depth and maximum plastic strain within 30 % of each other at 1.5 µs
    m = {}
    for model in MODELS:
        cfg, params, state, res = impact_run(model)
        m[model] = ai.impact_metrics(cfg, params, state, res.frames)
    for key in ("crater_depth", "max_plastic_strain"):
        a, b = m["dem"][key], m["rigid"][key]
        assert abs(b / a - 1.0) < 0.3, (key, a, b)


def test_plastic_strain_is_non_decreasing_and_bounded(impact_cfl):
    cfg, params, state, res = impact_cfl
    eps = res.frames["plastic_strain"]
    assert np.all(np.diff(eps, axis=0) >= -1e-12)
    assert 0.02 < eps[-1].max() < 1.0  # the paper reports ≈ 0.13 for its jet case


def test_contact_forces_balance(impact_run):
    # eq. 23 acts on both bodies equally and oppositely: at a state in contact (3 frames of the CFL
    # run: 0.30 µs, mid-impact), the force on the disk plus the forces on all solid particles is
    # zero to round-off
    from jaxsph import dem

    cfg, params, state, res = impact_run("dem", 3)
    s = res.state
    # the penalty removes each overlap within a step, so push the disk 0.3 d_ini deeper to have contacts
    s = s._replace(dem=s.dem._replace(position=s.dem.position - np.array([0.0, 0.3 * cfg.dx])))
    pen = dem.penalty_contacts(params.dt, params.dem.penetration, cfg.dx, s.dem.position, s.dem.velocity,
                               s.dem.omega, s.dem.radius, s.position, s.velocity, s.mass,
                               res.nbrs.points.idx, solid_range=cfg.solid_range, friction=params.dem.friction)
    assert int(pen.n_contacts[0]) >= 3
    total = np.asarray(pen.dem_force).sum(0) + np.asarray(pen.sph_force).sum(0)
    scale = max(np.abs(np.asarray(pen.dem_force)).max(), 1.0)
    assert np.abs(total).max() <= 1e-12 * scale


@pytest.mark.parametrize("block", [
    # fast: a 2.4 mm x 1.2 mm copper block (920 SPH particles instead of 5 762) at the paper's dx: the
    # same contact, plasticity and AV under the abrasive (ε_p = 0.16 at 0.6 µs), the side and base
    # waves come back sooner; AD and the central difference agreed to 2e-8 there (5 762: 1.5e-8)
    pytest.param(dict(width=2.4e-3, height=1.2e-3), id="small_block"),
    pytest.param({}, id="paper_block", marks=pytest.mark.slow)])
def test_gradient_through_the_impact_matches_finite_differences(block):
    # every parameter has a gradient: jax.grad of the abrasive's vertical velocity after 0.6 µs of
    # impact (contact, plasticity, reconstructed AV) w.r.t. Johnson–Cook's A and the shear
    # modulus G, against central differences (step 1e-4 relative). With a hard Coulomb clip in
    # eq. 23 the two differed by 1e9; with the smooth cap they agree to ~3e-5.
    import jax
    import jax.numpy as jnp

    # α = β = 1 (the scene's default is 0.01): with so little damping the particle-scale motion
    # under the abrasive is chaotic and the rollout rough on the scale of a finite difference. Over 0.9 µs at
    # α = 0.01, AD gave −1.0149e-6 against central differences of −1.0148e-6 / −7.7e-7 / +3.4e-7
    # (steps 1e-5 / 1e-4 / 1e-3 of A): exact locally, useless for descent; at α = 0.1 FD and AD
    # agree to 2e-4 (step 1e-5) and 2 % (1e-4); at α = 1 to 5e-5 for every step.
    cfg, params, state = ai.build(dtype="float64", alpha=1.0, beta=1.0, **block)
    state, nbrs = integrate.prepare(cfg, params, state)
    nf, spf = ai.run_plan(cfg, params, t_end=0.6e-6, n_frames=3)

    def save(p, s):
        return {"vy": s.dem.velocity[0, 1], "eps": jnp.max(s.solid.plastic_strain)}

    def f(a, g):
        sp = params.solid._replace(shear_modulus=g, johnson_cook=params.solid.johnson_cook._replace(a=a))
        _, _, frames = integrate.rollout(cfg, params._replace(solid=sp), state, nbrs, nf, spf, save_fn=save,
                                         checkpoint=True)
        return frames["vy"][-1], frames["eps"][-1]

    a0, g0 = params.solid.johnson_cook.a, params.solid.shear_modulus
    (_, eps), (ga, gg) = jax.value_and_grad(f, argnums=(0, 1), has_aux=True)(a0, g0)
    assert float(eps) > 0.01  # the copper has yielded
    # one central difference along (δA, δG) = 1e-4 (A, G) checks both derivatives at once
    da, dg = 1e-4 * float(a0), 1e-4 * float(g0)
    fd = (float(f(a0 + da, g0 + dg)[0]) - float(f(a0 - da, g0 - dg)[0])) / 2.0
    ad = float(ga) * da + float(gg) * dg
    assert abs(ad / fd - 1.0) < 1e-3, (ad, fd, float(ga) * da, float(gg) * dg)
