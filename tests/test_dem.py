"""Validation of the DEM (sec. 3.2, eqs. 14–22): 2D disks, linear spring–dashpot, Coulomb friction.

References (shared/reference/README.md, "DEM, linear spring–dashpot" and "Friction"):

* linear spring–dashpot: ζ = −ln e / sqrt(π² + ln² e), d_n = 2 ζ sqrt(k_n m*), contact time
  t_c = π / (ω_n sqrt(1 − ζ²)), ω_n = sqrt(k_n / m*), restitution e = exp(−π ζ / sqrt(1 − ζ²)) —
  exact for the unclipped force (the damped oscillator's half period); with the force clipped at
  zero Schwager & Pöschel 2007 (Granular Matter 9:465) give the realised e in closed form
  (:func:`schwager_poschel`), and dem.py inverts it so that the clipped contact realises the
  requested e;
* oblique impact of a disk (I = ½ m R²) on a wall with Coulomb friction μ (rigid-body impulse
  theory, e.g. Chung & Ooi 2011, Granular Matter 13:643, tests 6–7): sliding throughout when
  v_t >= 3 μ (1 + e) v_n, then v_t' = v_t − μ (1 + e) v_n and ω' R = −2 μ (1 + e) v_n; otherwise the
  rigid-body limit is rolling, v_t' = v_t (1 − 1/(1 + m R²/I)) = 2/3 v_t, ω' R = −2/3 v_t. An elastic
  tangential spring does not reach that limit: the contact point's slip reverses (Maw, Barber &
  Fawcett 1976, Wear 38:101; 1981, J. Lubr. Technol. 103:74);
* a 2D disk on an incline rolls without slipping iff tan θ <= 3 μ, with a = (2/3) g sin θ;
  otherwise it slides with a = g (sin θ − μ cos θ) (kinetic friction μ N);
* an isolated pair conserves linear momentum Σ m v and angular momentum Σ (I ω + m x × v).

DEM-only scenes (no SPH particles), float64 (conftest.py). The rollout is jitted with the config
static, so every physical number that a case varies (e, μ, dt, the initial state) lives in the
traced params/state and each config below compiles once.
"""
import math

import jax.numpy as jnp
import numpy as np
import pytest

from jaxsph import config as C
from jaxsph import dem, integrate
from jaxsph import params as P
from jaxsph.state import make_dem_state, make_state

G = 9.81
R = 0.01  # disk radius [m]
RHO = 2500.0  # disk density [kg/m³]; m = ρ π R² = 0.785 kg/m per unit depth
MASS = RHO * math.pi * R * R


def dem_scene(name, walls=(), n_points=1, clip_attraction=False, gravity=True, pair_cutoff=None):
    """DEM-only config in a 1 m box (DEM walls only, friction on)."""
    dm = C.DemModel(walls=walls, damping="restitution", clip_attraction=clip_attraction, friction=True,
                    pair_cutoff=pair_cutoff)
    return C.SceneConfig(name=name, n_fluid=0, n_wall=0, dx=0.01, h=0.01, box=(1.0, 1.0), n_points=n_points,
                         physics=C.Physics(fluid=None, walls=None, dem=dm, gravity=gravity), dtype="float64")


def dem_only_state(position, radius, density, **kw):
    d = make_dem_state(position, radius, density, dtype="float64", **kw)
    return make_state(np.zeros((0, 2)), 0.0, np.zeros(0), np.zeros(0), dtype="float64", dem=d)


def make_params(gravity=(0.0, 0.0), dt=1.0, **dem_kw):
    return P.Params(fluid=None, gravity=jnp.asarray(gravity, jnp.float64), dt=jnp.asarray(dt, jnp.float64),
                    dem=P.dem_params(dtype="float64", **dem_kw))


def simulate(cfg, params, state, n_frames, steps_per_frame):
    """The checks integrate.run does, then prepare + rollout (default per-frame output)."""
    integrate.check_state(cfg, state)
    integrate.check_dt(cfg, params, state=state)
    state, nbrs = integrate.prepare(cfg, params, state)
    _, _, frames = integrate.rollout(cfg, params, state, nbrs, n_frames, steps_per_frame)
    return {k: np.asarray(v) for k, v in frames.items()}


# ---- 1. normal impact on a wall: restitution and contact time ------------------------------------

FLOOR_Y = 0.1
FLOOR = (((0.0, FLOOR_Y), (0.0, 1.0)),)
IMPACT_UNCLIPPED = dem_scene("impact_unclipped", FLOOR, clip_attraction=False, gravity=False)
IMPACT_CLIPPED = dem_scene("impact_clipped", FLOOR, clip_attraction=True, gravity=False)
IMPACT_K_N = 1.0e5  # N/m²: t_c ≈ 9–10 ms, peak overlap v0/ω_n ≈ 0.28 R at v0 = 1 m/s
IMPACT_V0 = 1.0
IMPACT_GAP = 1.0e-4  # initial gap [m]
# Δt = 0.0125 × the contact bound ≈ t_c/800–1150. The contact switches on and off between steps, and the
# unclipped force jumps by d_n v_n at both ends: that costs a first-order error in e of up to ~2ζ ω_n Δt
# (measured over the phase of the step at which contact starts, e = 0.2: up to 8 % at the default
# stable_dt, safety 0.6 ≈ t_c/20; 1.8 % at safety 0.1 ≈ t_c/125; 0.6 % at t_c/500).
IMPACT_SAFETY = 0.0125
IMPACT_FRAMES = 2500  # one step per frame: approach, contact and fly-out for every e below (e = 0.1 clipped: ~2 000)
RESTITUTIONS = (0.2, 0.3, 0.5, 0.7, 0.9)


def impact(cfg, e):
    """Head-on impact of one disk on the floor. Returns (realised e, overlap-time / t_c, t_c/Δt)."""
    state = dem_only_state([[0.5, FLOOR_Y + R + IMPACT_GAP]], R, RHO, velocity=[[0.0, -IMPACT_V0]], n_walls=1)
    params = make_params(k_n=IMPACT_K_N, restitution=e)
    dt = integrate.stable_dt(cfg, params, state=state, safety=IMPACT_SAFETY)
    params = params._replace(dt=jnp.asarray(dt))
    fr = simulate(cfg, params, state, IMPACT_FRAMES, 1)
    t = np.concatenate([[0.0], fr["time"]])
    y = np.concatenate([[FLOOR_Y + R + IMPACT_GAP], fr["dem_position"][:, 0, 1]])
    overlap = R - (y - FLOOR_Y)
    inside = np.nonzero(overlap > 0)[0]
    i0, i1 = inside[0], inside[-1]
    assert i1 + 1 < len(t) and np.all(overlap[i0:i1 + 1] > 0), "the disk must make one contact and leave it"
    # overlap crossings of zero, linearly interpolated between the steps around them
    t_in = t[i0 - 1] + (t[i0] - t[i0 - 1]) * overlap[i0 - 1] / (overlap[i0 - 1] - overlap[i0])
    t_out = t[i1] + (t[i1 + 1] - t[i1]) * overlap[i1] / (overlap[i1] - overlap[i1 + 1])
    v_out = fr["dem_velocity"][-1, 0]
    assert abs(v_out[0]) < 1e-12 and abs(fr["dem_omega"][-1, 0]) < 1e-9  # a normal impact stays normal
    if cfg.physics.dem.clip_attraction:
        # the force vanishes at t* with overlap δ* = (d_n/k_n) e v0 left, flown out in d_n/k_n = 2ζ/ω_n
        zeta = float(dem.clipped_damping_ratio(e))
        t_c = float(dem.clipped_contact_time(IMPACT_K_N, MASS, zeta)) + 2 * zeta / math.sqrt(IMPACT_K_N / MASS)
    else:
        zeta = float(dem.damping_ratio(e))
        t_c = float(dem.contact_time(IMPACT_K_N, MASS, zeta))
    return v_out[1] / IMPACT_V0, (t_out - t_in) / t_c, t_c / dt


def schwager_poschel(zeta):
    """Realised restitution of the linear spring–dashpot at damping ratio ζ < 1 with the force
    clipped at zero (Schwager & Pöschel 2007): the contact force k δ + d δ' first vanishes at
    ω_d t* = π − φ, tan φ = 2ζ sqrt(1−ζ²)/(1 − 2ζ²); after it the disk flies off at
    e* = exp(−ζ(π − φ)/sqrt(1−ζ²)) (cos φ + ζ sin φ / sqrt(1−ζ²)) (the dashpot's pull on the way out
    is what brings the unclipped e down). Written independently of dem.py's form."""
    s = math.sqrt(1.0 - zeta * zeta)
    phi = math.atan2(2.0 * zeta * s, 1.0 - 2.0 * zeta * zeta)
    return math.exp(-zeta * (math.pi - phi) / s) * (math.cos(phi) + zeta / s * math.sin(phi))


@pytest.mark.parametrize("e", RESTITUTIONS)
def test_unclipped_restitution_and_contact_time(e):
    """Unclipped spring–dashpot (clip_attraction=False), gravity off: the realised restitution
    (rebound / approach normal speed) is e and the time with overlap > 0 is t_c = π/(ω_n sqrt(1−ζ²)),
    each to 1 % (shared/reference/README.md, "DEM, linear spring–dashpot"). Measured at Δt ≈ t_c/800–1150
    (the tangential spring–dashpot's bound, k_t = k_n/3): e within 2.6e-4, contact time within 2e-6 of t_c."""
    e_real, tc_ratio, steps_per_contact = impact(IMPACT_UNCLIPPED, e)
    print(f"e = {e}: realised {e_real:.6f} ({e_real - e:+.2e}), t/t_c {tc_ratio:.6f}, {steps_per_contact:.0f} steps")
    assert steps_per_contact > 800
    assert e_real == pytest.approx(e, rel=0.01), f"e = {e}: realised {e_real:.5f}"
    assert tc_ratio == pytest.approx(1.0, abs=0.01), f"e = {e}: contact time / t_c = {tc_ratio:.5f}"


def test_clipped_restitution_closed_form_and_its_inverse():
    """dem.clipped_restitution(ζ) is Schwager & Pöschel's closed form (to 1e-13, ζ < 1; beyond,
    its analytic continuation, e* = e^-2 at ζ = 1); clipped_damping_ratio inverts it to 1e-11 for
    e in [1e-4, 1] and its derivative (through the Newton iterations) equals a central difference
    to 1e-7. The classical ζ under the clip gives the old realised e (0.2 → 0.3249, 0.5 → 0.5505 by the
    closed form; the runs gave 0.3252 and 0.5506)."""
    import jax

    for zeta in (0.01, 0.1, 0.3, 0.5, 0.7071, 0.9, 0.999):
        assert float(dem.clipped_restitution(zeta)) == pytest.approx(schwager_poschel(zeta), rel=1e-13, abs=1e-15)
    assert float(dem.clipped_restitution(1.0)) == pytest.approx(math.exp(-2.0), rel=1e-13)
    assert float(dem.clipped_restitution(0.0)) == 1.0
    z = np.array([1.0 - 1e-4, 1.0 + 1e-4, 2.0, 10.0])  # across ζ = 1 and overdamped: continuous, decreasing
    e_z = np.asarray(dem.clipped_restitution(z))
    assert abs(e_z[0] - e_z[1]) < 1e-4 and np.all(np.diff(e_z) < 0)
    es = jnp.asarray([1e-4, 0.01, 0.1, 0.135, 0.2, 0.5, 0.9, 0.999, 1.0])
    zeta_of = jax.jit(dem.clipped_damping_ratio)
    np.testing.assert_allclose(np.asarray(dem.clipped_restitution(zeta_of(es))), np.asarray(es), rtol=1e-11)
    grad = jax.jit(jax.vmap(jax.grad(dem.clipped_damping_ratio)))
    es, h = jnp.asarray([0.1, 0.5, 0.9]), 1e-6
    np.testing.assert_allclose(np.asarray(grad(es)), np.asarray(zeta_of(es + h) - zeta_of(es - h)) / (2 * h), rtol=1e-7)
    # the closed form at the classical ζ is what the clipped runs realised before (within their 1.1e-3)
    assert schwager_poschel(float(dem.damping_ratio(0.2))) == pytest.approx(0.3252, abs=1.1e-3)
    assert schwager_poschel(float(dem.damping_ratio(0.5))) == pytest.approx(0.5506, abs=1.1e-3)


@pytest.mark.parametrize("e", (0.1, 0.2, 0.3, 0.5, 0.7, 0.9, 0.95))
def test_clipped_restitution_is_the_requested_one(e):
    """Clipped normal force (clip_attraction=True, no pull on separation): the restitution
    parameter is the realised one — d_n follows from the inverse of Schwager & Pöschel's closed form
    (overdamped for e < e^-2 = 0.135) — to 1e-3 at Δt ≈ t*/800; the time with overlap > 0 is the
    closed form's t* plus the fly-out 2ζ/ω_n, to 1 %. Measured (Δt = t*/800 to t*/1900):
    |e_real − e| <= 3.8e-4 (largest at
    e = 0.2: 0.19962); before (the unclipped ζ) e = 0.2 realised 0.3252 and 0.5 realised 0.5506."""
    e_real, t_ratio, steps_per_contact = impact(IMPACT_CLIPPED, e)
    print(f"e = {e}: realised {e_real:.6f} ({e_real - e:+.2e}), t/t_expected {t_ratio:.6f}, "
          f"{steps_per_contact:.0f} steps")
    assert steps_per_contact > 500
    assert e_real == pytest.approx(e, abs=1.0e-3), f"e = {e}: realised {e_real:.5f}"
    assert t_ratio == pytest.approx(1.0, abs=0.01), f"e = {e}: overlap time / expected = {t_ratio:.5f}"


# ---- 2. disk on an incline: rolling vs sliding ---------------------------------------------------

INCLINE_K_N = 1.0e6  # static overlap m g cos θ / k_n <= 7e-6 m = 7e-4 R
INCLINE_ORIGIN = (0.05, 0.2)
INCLINE_FRAMES, INCLINE_SPF = 100, 25  # 2500 steps ≈ 0.28 s at Δt = 0.5 × the contact bound
INCLINE_T0 = 0.05  # s: fit window start, after the tangential spring has loaded
INCLINE_SCENES = {}


def incline_scene(theta_deg):
    """A line wall through INCLINE_ORIGIN with inward normal (−sin θ, cos θ), gravity on."""
    if theta_deg not in INCLINE_SCENES:
        th = math.radians(theta_deg)
        wall = (INCLINE_ORIGIN, (-math.sin(th), math.cos(th)))
        INCLINE_SCENES[theta_deg] = dem_scene(f"incline_{theta_deg:g}", (wall,))
    return INCLINE_SCENES[theta_deg]


# (θ in degrees, μ): rolling iff tan θ <= 3 μ. The cases next to the threshold (30°: 3μ = 0.63 and
# 0.54 against tan θ = 0.577) tell the two regimes apart: their accelerations differ by 3 %.
INCLINE_CASES = [(30.0, 0.5), (30.0, 0.21), (30.0, 0.18), (30.0, 0.1), (45.0, 0.4), (45.0, 0.25)]


@pytest.mark.parametrize("theta_deg, mu", INCLINE_CASES)
def test_disk_on_incline_rolls_or_slides(theta_deg, mu):
    """Disk released from rest touching an incline (zero overlap), gravity on
    (shared/reference/README.md, "Friction"): tan θ <= 3 μ → rolls without slipping, a = (2/3) g sin θ
    and ω R = −v·t; tan θ > 3 μ → slides, a = g (sin θ − μ cos θ) and the friction μ N spins it up at
    dω/dt = μ N R / I = 2 μ g cos θ / R. a is the slope of a line fitted to the downhill speed for
    t > 0.05 s; each to 1 % (ω R = −v·t to 0.1 %). Measured: rolling a within 2.2e-4 (the contact
    point at R − δ/2 of dem.py makes it (2/3) g sin θ (1 − δ/3R)), ω R = −v·t within 3.4e-4 (= δ/2R);
    sliding a within 1e-10, dω/dt within 3.4e-4."""
    cfg = incline_scene(theta_deg)
    th = math.radians(theta_deg)
    normal = np.array([-math.sin(th), math.cos(th)])
    uphill = np.array([math.cos(th), math.sin(th)])  # = the contact tangent t of dem.py's convention
    # touching with zero overlap (check_state refuses any overlap at the start, even the static one):
    # the disk settles into its static overlap m g cos θ / k_n within a few t_c ≈ 2.8 ms
    x0 = np.asarray(INCLINE_ORIGIN) + 0.8 * uphill + (R + 1e-12) * normal
    state = dem_only_state([x0], R, RHO, n_walls=1)
    k_t = 0.5 * INCLINE_K_N
    # the tangential dashpot has the normal contact's damping ratio (ζ = 0.255 at e = 0.5), so that
    # the oscillation started when the static friction loads from zero at t = 0 dies out before the
    # fit window (before: d_t given, ζ_t = 0.3)
    params = make_params(gravity=(0.0, -G), k_n=INCLINE_K_N, k_t=k_t, restitution=0.5, friction=mu)
    params = params._replace(dt=jnp.asarray(integrate.stable_dt(cfg, params, state=state, safety=0.5)))
    fr = simulate(cfg, params, state, INCLINE_FRAMES, INCLINE_SPF)
    t, v, w = fr["time"], fr["dem_velocity"][:, 0], fr["dem_omega"][:, 0]
    v_up = v @ uphill
    window = t > INCLINE_T0
    assert np.max(np.abs(v[window] @ normal)) < 1e-6 * np.max(np.abs(v_up)), "the disk must stay on the slope"
    accel = -np.polyfit(t[window], v_up[window], 1)[0]
    if math.tan(th) <= 3 * mu:
        expected = 2.0 / 3.0 * G * math.sin(th)
        np.testing.assert_allclose(w[window] * R, -v_up[window], rtol=1e-3)  # no slip: ω R = −v·t
    else:
        expected = G * (math.sin(th) - mu * math.cos(th))
        alpha = np.polyfit(t[window], w[window], 1)[0]
        assert alpha == pytest.approx(2 * mu * G * math.cos(th) / R, rel=0.01)
        slip = v_up[window] + R * w[window]
        assert np.all(slip < -0.01 * np.abs(v_up[window])), "a sliding disk keeps slipping"
    assert accel == pytest.approx(expected, rel=0.01), f"θ = {theta_deg}°, μ = {mu}: a = {accel:.6g}"


# ---- 3. two-disk collision: momentum and angular momentum ---------------------------------------

PAIR = dem_scene("pair", walls=(), n_points=2, gravity=False, pair_cutoff=0.025)
PAIR_R = np.array([0.01, 0.015])
PAIR_RHO = np.array([2500.0, 7800.0])  # masses 0.785 and 5.51 kg/m
PAIR_K_N = 1.0e6  # peak overlap ≈ 0.1 R
PAIR_FRAMES, PAIR_SPF = 60, 10


def angular_momentum(mass, inertia, x, v, w, origin):
    """Σ (I ω + m (x − origin) × v) and the sum of the magnitudes of its terms (the scale)."""
    orbit = mass * ((x[..., 0] - origin[0]) * v[..., 1] - (x[..., 1] - origin[1]) * v[..., 0])
    spin = inertia * w
    return np.sum(orbit + spin, axis=-1), np.sum(np.abs(orbit) + np.abs(spin), axis=-1)


# (offset of the impact line as a fraction of R1 + R2, μ): head-on, oblique sticking, oblique sliding
@pytest.mark.parametrize("b, mu", [(0.0, 0.3), (0.5, 0.5), (0.5, 0.05)], ids=["head-on", "oblique", "oblique-slip"])
def test_pair_collision_conserves_momentum(b, mu):
    """Two disks of different radius and mass, spinning, collide (friction on, no walls, gravity off):
    Σ m v conserved to 1e-12 relative and Σ (I ω + m x × v) (about the initial centre of mass) to
    1e-10 relative over the collision — the contact forces are equal and opposite and the torques
    balance the moment of the force pair (dem.py's contact point), so the kick–drift–kick scheme
    conserves both to round-off. Measured: <= 1.2e-15 and <= 1.2e-12. With eq. 22's lever arm R taken
    literally (the contact point of each disk at its own R) the angular momentum drifted by 0.16–0.6 %."""
    cfg = PAIR
    x = np.array([[0.4, 0.5], [0.4 + PAIR_R.sum() + 0.002, 0.5 + b * PAIR_R.sum()]])
    v = np.array([[1.0, 0.1], [-0.5, 0.0]])
    w = np.array([50.0, -30.0])  # rad/s: surface speeds 0.5 and 0.45 m/s
    state = dem_only_state(x, PAIR_R, PAIR_RHO, velocity=v, omega=w)
    params = make_params(k_n=PAIR_K_N, restitution=0.6, friction=mu)
    params = params._replace(dt=jnp.asarray(integrate.stable_dt(cfg, params, state=state, safety=0.5)))
    fr = simulate(cfg, params, state, PAIR_FRAMES, PAIR_SPF)
    X, V, W = fr["dem_position"], fr["dem_velocity"], fr["dem_omega"]
    mass, inertia = np.asarray(state.dem.mass), np.asarray(state.dem.inertia)
    gap = np.linalg.norm(X[:, 1] - X[:, 0], axis=1) - PAIR_R.sum()
    assert gap.min() < -0.05 * PAIR_R[0] and gap[-1] > 0, "the disks must collide and separate"
    assert np.max(np.abs(W[-1] - w)) > 1.0, "friction must have changed the spins"

    p0 = mass @ v
    p = np.einsum("i,fik->fk", mass, V)
    assert np.max(np.linalg.norm(p - p0, axis=1)) <= 1e-12 * np.linalg.norm(p0)

    com = mass @ x / mass.sum()
    L0, scale = angular_momentum(mass, inertia, x, v, w, com)
    L, _ = angular_momentum(mass, inertia, X, V, W, com)
    assert np.max(np.abs(L - L0)) <= 1e-10 * scale

    # dissipative contact (e < 1, friction): the kinetic energy can only drop
    ke = lambda v_, w_: 0.5 * np.sum(mass * np.sum(v_ * v_, axis=-1) + inertia * w_ * w_, axis=-1)  # noqa: E731
    assert ke(V[-1], W[-1]) < ke(v, w)


# ---- 4. oblique impact on a wall: friction against the rigid-body impulse solution ---------------

OBLIQUE_K_N = 1.0e7  # peak overlap ≈ v_n/ω_n <= 2.8e-4 m = 0.028 R at v0 = 1 m/s
OBLIQUE_MU = 0.3
OBLIQUE_GAP = 1.0e-5


def oblique_impact(theta_deg, e):
    """Disk (ω = 0) hitting the floor at speed 1 m/s, θ from the normal, with the default tangential
    model (k_t = k_n/3, the normal contact's damping ratio). Returns (v_t'/v_t, v_n'/v_n, ω'R/v_t)."""
    th = math.radians(theta_deg)
    v = np.array([math.sin(th), -math.cos(th)])
    state = dem_only_state([[0.5, FLOOR_Y + R + OBLIQUE_GAP]], R, RHO, velocity=[v], n_walls=1)
    params = make_params(k_n=OBLIQUE_K_N, restitution=e, friction=OBLIQUE_MU)
    # Δt = t*/400 (the contact's entry and exit between steps cost ~1e-3 in e at t*/100)
    params = params._replace(dt=jnp.asarray(integrate.stable_dt(IMPACT_CLIPPED, params, state=state, safety=0.025)))
    fr = simulate(IMPACT_CLIPPED, params, state, 120, 10)
    assert fr["dem_position"][-1, 0, 1] - FLOOR_Y > R + OBLIQUE_GAP, "the disk must have left the wall"
    vt, vn, w = fr["dem_velocity"][-1, 0, 0], fr["dem_velocity"][-1, 0, 1], fr["dem_omega"][-1, 0]
    return vt / v[0], -vn / v[1], w * R / v[0]


def rigid_body_oblique(theta_deg, e, mu):
    """Rigid-body impulse solution for a disk (I = ½ m R², no initial spin) on a wall:
    (regime, v_t'/v_t, ω'R/v_t). Sliding throughout iff v_t >= 3 μ (1 + e) v_n (the friction impulse
    μ(1+e) m v_n cannot stop the slip, whose effective mass is m/3); otherwise the slip stops: rolling,
    v_t' = v_t (1 − 1/(1 + m R²/I)) = 2/3 v_t, ω'R = −2/3 v_t."""
    th = math.radians(theta_deg)
    vt, vn = math.sin(th), math.cos(th)
    if vt >= 3 * mu * (1 + e) * vn:
        return "sliding", (vt - mu * (1 + e) * vn) / vt, -2 * mu * (1 + e) * vn / vt
    return "sticking", 2.0 / 3.0, -2.0 / 3.0


@pytest.mark.parametrize("theta_deg, e", [(60.0, 0.5), (70.0, 0.5), (80.0, 0.5), (75.0, 0.9)])
def test_oblique_sliding_impact_matches_rigid_body(theta_deg, e):
    """Sliding regime (tan θ >= 3 μ (1 + e): θ >= 53.5° at e = 0.5, 59.7° at e = 0.9, μ = 0.3): the
    rebound tangential velocity v_t' = v_t − μ (1 + e) v_n to 1e-3 v_t, the spin ω'R = −2 μ (1 + e) v_n
    to 1 % (the lever arm R − δ/2 < R of the contact point gives it ~δ/2R less: peak δ ≈ 0.01–0.03 R
    here), and the normal rebound v_n' = e v_n to 1e-3. Measured: v_t' within 1.2e-4 v_t, ω'R within
    0.4 % (before, k_t = k_n/2, d_t = 0, the same within 3e-4 and 0.5 %: a sliding contact never
    engages the spring)."""
    regime, vt_ref, w_ref = rigid_body_oblique(theta_deg, e, OBLIQUE_MU)
    assert regime == "sliding"
    vt, vn, w = oblique_impact(theta_deg, e)
    print(f"θ = {theta_deg}°, e = {e}: v_t'/v_t {vt:.5f} (rigid {vt_ref:.5f}), ω'R/v_t {w:.5f} (rigid {w_ref:.5f}), "
          f"v_n'/v_n {vn:.5f}")
    assert vt == pytest.approx(vt_ref, abs=1e-3)
    assert w == pytest.approx(w_ref, rel=0.01)
    assert vn == pytest.approx(e, abs=1e-3)


@pytest.mark.parametrize("theta_deg", [10.0, 30.0, 45.0])
def test_oblique_sticking_impact_reverses_the_contact_slip(theta_deg):
    """Sticking regime (tan θ < 3 μ (1 + e), e = 0.5): the rigid-body limit is rolling,
    v_t' = 2/3 v_t, ω'R = −2/3 v_t (contact slip u' = v_t' + ω'R = 0). A tangential spring stores the
    slip and gives it back: the contact point leaves with its slip reversed, as for elastic bodies with
    tangential compliance (Maw, Barber & Fawcett 1976/1981: negative reflection angles at small
    incidence, their size set by the ratio of the tangential period to the impact duration). With
    k_t = k_n/3 the tangential and normal periods agree and the tangential dashpot has the normal
    ζ, so the slip comes back with about the normal restitution. Measured (k_n = 1e7): v_t'/v_t =
    0.495, 0.496, 0.550 and ω'R/v_t = −1.002, −1.002, −0.895 at 10°, 30°, 45° (u'/u = −0.507, −0.506,
    −0.345; rebound angle 9.9°, 29.8°, 47.7° against the rigid-body 13.2°, 37.6°, 53.1°). Before
    (k_t = k_n/2, d_t = 0): u'/u = −1.10 at 10°, −0.77 at 30°, −0.20 at 45° (k_n = 1e5): the undamped
    spring returned all its energy at small angles. Asserted: the normal rebound is e, the slip
    reverses by at most about e (−(e + 0.02) < u'/u < 0), and no kinetic energy is made."""
    e = 0.5
    regime, vt_ref, w_ref = rigid_body_oblique(theta_deg, e, OBLIQUE_MU)
    assert regime == "sticking"
    vt, vn, w = oblique_impact(theta_deg, e)
    slip = vt + w  # u'/u (u = v_t before: no spin)
    ang = math.degrees(math.atan(vt * math.tan(math.radians(theta_deg)) / vn))
    ang_ref = math.degrees(math.atan(vt_ref * math.tan(math.radians(theta_deg)) / e))
    print(f"θ = {theta_deg}°: v_t'/v_t {vt:.4f} (rigid {vt_ref:.4f}), ω'R/v_t {w:.4f} (rigid {w_ref:.4f}), "
          f"u'/u {slip:.3f}, rebound angle {ang:.1f}° (rigid {ang_ref:.1f}°)")
    assert vn == pytest.approx(e, abs=1e-3)
    assert -(e + 0.02) < slip < 0.0
    th = math.radians(theta_deg)
    ke0 = 0.5 * MASS
    ke1 = 0.5 * MASS * ((vt * math.sin(th)) ** 2 + (vn * math.cos(th)) ** 2) + 0.25 * MASS * (w * math.sin(th)) ** 2
    assert ke1 < ke0


# ---- 5. bad input ------------------------------------------------------------------------------

def test_bad_dem_input_raises():
    """ValueErrors that name the field: Δt above the DEM contact bound, a disk overlapping a DEM wall or
    outside the box at the start, restitution outside (0, 1], DEM in a 3D scene."""
    cfg = IMPACT_UNCLIPPED
    ok = dem_only_state([[0.5, 0.5]], R, RHO, n_walls=1)
    params = make_params(k_n=IMPACT_K_N, restitution=0.5)
    dt = integrate.stable_dt(cfg, params, state=ok)
    integrate.check_dt(cfg, params._replace(dt=jnp.asarray(dt)), state=ok)  # the default dt passes
    with pytest.raises(ValueError, match="DEM contact"):
        integrate.check_dt(cfg, params._replace(dt=jnp.asarray(10 * dt)), state=ok)

    integrate.check_state(cfg, ok)
    touching = dem_only_state([[0.5, FLOOR_Y + 0.5 * R]], R, RHO, n_walls=1)
    with pytest.raises(ValueError, match=r"state\.dem\.position\[0\].*overlaps DEM wall 0"):
        integrate.check_state(cfg, touching)
    outside = dem_only_state([[1.2, 0.5]], R, RHO, n_walls=1)
    with pytest.raises(ValueError, match=r"state\.dem\.position\[0\].*outside the box"):
        integrate.check_state(cfg, outside)

    for e in (0.0, -0.5, 1.5, float("nan")):
        bad = make_params(k_n=IMPACT_K_N, restitution=e, dt=dt)
        with pytest.raises(ValueError, match=r"params\.dem\.restitution"):
            integrate.stability_bounds(cfg, bad, state=ok)
    integrate.stability_bounds(cfg, make_params(k_n=IMPACT_K_N, restitution=1.0), state=ok)  # e = 1 is allowed

    with pytest.raises(ValueError, match=r"dim = 3"):
        C.SceneConfig(name="dem3d", n_fluid=0, n_wall=0, dx=0.01, h=0.01, box=(1.0, 1.0, 1.0), n_points=1, dim=3,
                      physics=C.Physics(fluid=None, walls=None, dem=C.DemModel()), dtype="float64")


# ---- 6. many disks: the DEM–DEM neighbour list and its spring history --------------------------

def test_dem_list_equals_brute_force_pairs():
    # every pair closer than the list radius (pair_cutoff + skin) is in the list, and only those
    from jaxsph import neighbors

    cfg = dem_scene("list", n_points=60, gravity=False, pair_cutoff=0.03)
    rng = np.random.default_rng(3)
    pos = rng.uniform(0.05, 0.95, (60, 2))
    pos[:10] = 0.5 + rng.uniform(-0.02, 0.02, (10, 2))  # a dense cluster
    nb = neighbors.allocate_dem(cfg, jnp.asarray(pos))
    idx = np.asarray(nb.idx)
    got = {(i, int(j)) for i in range(60) for j in idx[i] if j < 60}
    d = np.linalg.norm(pos[:, None] - pos[None], axis=-1)
    ref = {(i, j) for i in range(60) for j in range(60) if i != j and d[i, j] < cfg.dem_cutoff}
    assert got == ref and len(ref) > 20


def test_realign_springs_follows_the_partner():
    old_idx = jnp.asarray([[3, 1, 4], [0, 4, 4], [4, 4, 4], [0, 4, 4]])
    old = jnp.asarray([[0.3, 0.1, 0.0], [0.1, 0.0, 0.0], [0.0, 0.0, 0.0], [0.3, 0.0, 0.0]])
    new_idx = jnp.asarray([[1, 2, 3, 4], [0, 4, 4, 4], [0, 4, 4, 4], [0, 4, 4, 4]])  # M = 4 pads
    new = np.asarray(dem.realign_springs(old, old_idx, new_idx))
    np.testing.assert_array_equal(new, [[0.1, 0.0, 0.3, 0.0], [0.1, 0, 0, 0], [0, 0, 0, 0], [0.3, 0, 0, 0]])


PILE_N, PILE_R = 24, 0.01
PILE = dem_scene("pile", walls=(((0.3, 0.2), (0.0, 1.0)), ((0.3, 0.2), (1.0, 0.0)), ((0.42, 0.2), (-1.0, 0.0))),
                 n_points=PILE_N, clip_attraction=True, pair_cutoff=2 * PILE_R)


def _pile():
    rng = np.random.default_rng(7)
    i, j = np.divmod(np.arange(PILE_N), 4)
    x = np.stack([0.315 + 0.03 * j + rng.uniform(-0.003, 0.003, PILE_N), 0.25 + 0.03 * i], axis=1)
    state = dem_only_state(x, PILE_R, RHO)
    params = make_params(gravity=(0.0, -G), k_n=2.0e5, restitution=0.3, friction=0.4, k_t=1.0e5)
    return state, params._replace(dt=jnp.asarray(integrate.stable_dt(PILE, params, state=state, safety=0.5)))


@pytest.fixture(scope="module")
def pile_runs():
    """24 disks poured into a 0.12 m wide box: once from a tight DEM list (it overflows as the pile
    forms and the chunk is recomputed with a larger list), once with an ample list: from the start,
    the capacities the tight run ended with (they cover every state of it; reusing them reuses the
    tight run's last compiled rollout, as conftest's dam_break_runs)."""
    from jaxsph import neighbors

    state, params = _pile()
    n_frames, spf = 30, 200  # 0.9 s
    tight = integrate.run(PILE, params, state, n_frames=n_frames, steps_per_frame=spf, frames_per_chunk=5,
                          progress=False)
    k, cells = neighbors.capacities(tight.nbrs)
    ample_nb = neighbors.SceneNeighbors(None, None, neighbors.allocate_dem(PILE, state.dem.position, capacity=k,
                                                                              cell_capacity=cells))
    s0 = integrate.evaluate_rates(PILE, params, integrate.align_springs(PILE, state, ample_nb), ample_nb)
    ample = integrate.run(PILE, params, s0, n_frames=n_frames, steps_per_frame=spf, frames_per_chunk=5,
                          progress=False, nbrs=ample_nb)
    return state, params, tight, ample


def test_pile_overflow_is_recomputed_to_the_ample_list_result(pile_runs):
    # nothing silently lost: the overflowing DEM list is grown and the chunk redone; the pile then
    # equals the run with an ample list (same pairs; only the order of the slot sums differs)
    state, params, tight, ample = pile_runs
    assert tight.recomputed_chunks >= 1 and ample.recomputed_chunks == 0
    a, b = tight.frames["dem_position"], ample.frames["dem_position"]
    assert np.max(np.abs(a - b)) < 1e-9


def test_pile_comes_to_rest_without_interpenetration(pile_runs):
    # static pile: speeds ≪ sqrt(g R); overlaps set by the weight carried: m g / k_n = 3.9e-5 m
    # = 0.0039 R per disk above, and the bottom row carries the 6 rows of the pile (0.023 R); no
    # contact, bed or pair, deeper than 1.3 × that (0.030 R). Measured: deepest pair 0.0256 R (an
    # inclined contact of the second row; 0.0108 R with the old undamped tangential spring and the
    # clipped law's e = 0.3 realising 0.40, which packed the pile differently)
    state, params, tight, _ = pile_runs
    x, v = tight.frames["dem_position"][-1], tight.frames["dem_velocity"][-1]
    assert np.max(np.linalg.norm(v, axis=1)) < 0.01 * math.sqrt(G * PILE_R)
    d = np.linalg.norm(x[:, None] - x[None], axis=-1) + np.eye(PILE_N)
    assert np.min(d) > 2 * PILE_R - 1.3 * 6 * MASS * G / 2.0e5
    assert np.min(x[:, 1]) > 0.2 + PILE_R - 1.3 * 6 * MASS * G / 2.0e5  # on the bed, not through it
    assert np.all((x[:, 0] > 0.3) & (x[:, 0] < 0.42))


def test_pair_cutoff_required_and_checked():
    with pytest.raises(ValueError, match="dem.pair_cutoff"):
        dem_scene("no-cutoff", n_points=2)
    cfg = dem_scene("short-cutoff", n_points=2, pair_cutoff=0.015)
    state = dem_only_state([[0.3, 0.3], [0.6, 0.6]], 0.01, RHO)
    with pytest.raises(ValueError, match="dem.pair_cutoff = 0.015"):
        integrate.check_state(cfg, state)
