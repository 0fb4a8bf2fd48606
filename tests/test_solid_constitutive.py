"""Constitutive model of the elastic–plastic SPH solid (jaxsph/solid.py): eq. 11 (Jaumann rate),
eq. 12 (Johnson–Cook, isothermal as printed, rate term floored at ε̇* = 1), radial return, Gray,
Monaghan & Swift 2001 artificial stress, plane-strain wave speeds.

Stress components are (xx, yy, xy, zz), strain rates (xx, yy, xy) tensor components, the rotation
R^{xy} = ½(∂u/∂y − ∂v/∂x). Reference values are computed here independently of the implementation
(3×3 numpy matrices, scipy.optimize.brentq, np.linalg.eigh), each named beside its test.
"""
import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402
from scipy.optimize import brentq  # noqa: E402

from jaxsph import solid  # noqa: E402

# OFHC copper, Johnson & Cook (shared/reference/README.md); G ≈ 46 GPa.
A, B, N, C, REF = 90e6, 292e6, 0.31, 0.025, 1.0
G_CU = 46e9


def jc(a=A, b=B, n=N, c=C, ref=REF):
    return solid.JohnsonCookParams(*(jnp.asarray(v, jnp.float64) for v in (a, b, n, c, ref)))


def to_3x3(t):
    """(xx, yy, xy, zz) -> symmetric 3×3 (plane strain: xz = yz = 0)."""
    t = np.asarray(t, float)
    return np.array([[t[0], t[2], 0.0], [t[2], t[1], 0.0], [0.0, 0.0, t[3]]])


def dev3(m):
    return m - np.trace(m) / 3.0 * np.eye(3)


def seq_np(t):
    """von Mises sqrt(3/2 s:s) of a 3×3 deviator."""
    return np.sqrt(1.5 * np.sum(t * t))


# ---- eq. 11 --------------------------------------------------------------------------------

def test_jaumann_rate_hand_values():
    """Reference: the Zaremba–Jaumann rate τ̇ = 2G(D − tr D/3 I) + W τ − τ W with 3×3 matrices,
    D, W the symmetric/antisymmetric parts of L = ∂v^α/∂x^β (L_zz = 0, plane strain); and eq. 11
    written with explicit index sums, τ^{αγ}R^{βγ} + τ^{γβ}R^{αγ} with R = W (checked equal)."""
    G = 3.7e9
    L = np.zeros((3, 3))
    L[:2, :2] = [[0.8, -1.3], [2.1, -0.35]]  # [1/s]
    D, W = 0.5 * (L + L.T), 0.5 * (L - L.T)
    tau0 = np.array([2.0e7, -3.5e7, 1.2e7, 1.5e7])  # traceless
    T = to_3x3(tau0)
    ref = 2 * G * dev3(D) + W @ T - T @ W
    eq11 = 2 * G * dev3(D) + np.einsum("ag,bg->ab", T, W) + np.einsum("gb,ag->ab", T, W)
    np.testing.assert_allclose(eq11, ref, rtol=1e-14, atol=1e-3)
    out = np.asarray(solid.jaumann_rate(jnp.asarray(tau0), jnp.asarray([D[0, 0], D[1, 1], D[0, 1]]),
                                        jnp.asarray(W[0, 1]), G))
    np.testing.assert_allclose(out, [ref[0, 0], ref[1, 1], ref[0, 1], ref[2, 2]], rtol=1e-13)
    assert abs(out[0] + out[1] + out[3]) < 1e-12 * np.abs(out).max()  # the rate stays deviatoric


def test_jaumann_objectivity_rigid_rotation():
    """Reference: under a rigid rotation v = ω × x (ε̇ = 0, R^{xy} = −ω) an objective rate carries
    the stress with the body: τ(t) = Q(ωt) τ0 Q(ωt)ᵀ, τ_zz unchanged, σ_eq constant. RK4 over a
    quarter turn, 400 steps (global error O(Δt⁴) ≈ 1e-12 relative)."""
    omega, G, steps = 2.0, 46e9, 400
    dt = 0.5 * np.pi / omega / steps
    tau0 = jnp.asarray([3e7, -5e7, 4e7, 2e7])
    zero = jnp.zeros(3)

    def rate(t):
        return solid.jaumann_rate(t, zero, -omega, G)

    def rk4(t, _):
        k1 = rate(t)
        k2 = rate(t + 0.5 * dt * k1)
        k3 = rate(t + 0.5 * dt * k2)
        k4 = rate(t + dt * k3)
        t = t + dt / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
        return t, t

    _, path = jax.lax.scan(rk4, tau0, None, length=steps)
    path = np.asarray(path)
    scale = np.abs(np.asarray(tau0)).max()
    T0 = to_3x3(tau0)
    for k in (steps // 3, steps - 1):
        a = omega * dt * (k + 1)
        Q = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])
        Tk = Q @ T0 @ Q.T
        np.testing.assert_allclose(path[k], [Tk[0, 0], Tk[1, 1], Tk[0, 1], Tk[2, 2]], rtol=0, atol=1e-9 * scale)
    # quarter turn: xx <-> yy, xy -> −xy, zz unchanged
    np.testing.assert_allclose(path[-1], [-5e7, 3e7, -4e7, 2e7], rtol=0, atol=1e-9 * scale)
    vm = np.asarray(solid.von_mises(jnp.asarray(path)))
    np.testing.assert_allclose(vm, seq_np(T0), rtol=1e-9)


# ---- invariants and moduli ------------------------------------------------------------------

def test_invariants_and_wave_speeds():
    """Reference: hand values. τ:τ with the 3D convention; E = 2 MPa, ν = 0.3975, ρ = 1000 kg/m³
    (the Gray, Monaghan & Swift 2001 plate): G = E/(2(1+ν)) = 715563.506 Pa, K = E/(3(1−2ν)) =
    3252032.52 Pa, c_P = sqrt(E(1−ν)/((1+ν)(1−2ν)ρ)) = 64.85458 m/s, c_s = 26.75002 m/s,
    strip bar speed sqrt(E/((1−ν²)ρ)) = 48.73720 m/s."""
    tau = jnp.asarray([2.0, -3.0, 1.5, 1.0])
    tt = 4.0 + 9.0 + 1.0 + 2 * 2.25
    assert float(solid.double_contraction(tau)) == pytest.approx(tt, rel=1e-15)
    assert float(solid.von_mises(tau)) == pytest.approx(np.sqrt(1.5 * tt), rel=1e-15)
    assert float(solid.elastic_energy_density(tau, 5.0)) == pytest.approx(tt / 20.0, rel=1e-15)
    # pure shear τ_xy = k: σ_eq = sqrt(3) k; uniaxial deviator (2, −1, 0, −1)s/3: σ_eq = s
    assert float(solid.von_mises(jnp.asarray([0.0, 0.0, 7.0, 0.0]))) == pytest.approx(7.0 * np.sqrt(3.0), rel=1e-15)
    assert float(solid.von_mises(jnp.asarray([2.0, -1.0, 0.0, -1.0]) * 5.0 / 3.0)) == pytest.approx(5.0, rel=1e-15)

    E, nu, rho = 2e6, 0.3975, 1000.0
    assert float(solid.shear_modulus(E, nu)) == pytest.approx(715563.5062611807, rel=1e-12)
    assert float(solid.bulk_modulus(E, nu)) == pytest.approx(3252032.520325204, rel=1e-12)
    c = solid.plane_strain_wave_speeds(E, nu, rho)
    assert float(c.longitudinal) == pytest.approx(64.85458499859598, rel=1e-12)
    assert float(c.shear) == pytest.approx(26.750018808613586, rel=1e-12)
    assert float(c.bar) == pytest.approx(48.737198766502566, rel=1e-12)


def test_johnson_cook_yield_values_and_gradients():
    """Reference: eq. 12 by hand, σ_y = (A + B ε^n)(1 + C ln max(ε̇/ε̇0, 1)); finite gradients at
    ε_p = 0 (w.r.t. ε_p, B and n) and below the rate floor."""
    p = jc()
    ep, rate = 0.2, 500.0
    ref = (A + B * ep ** N) * (1 + C * np.log(rate / REF))
    assert float(solid.johnson_cook_yield(ep, rate, p)) == pytest.approx(ref, rel=1e-14)
    assert float(solid.johnson_cook_yield(ep, 0.3, p)) == pytest.approx(A + B * ep ** N, rel=1e-14)  # floor
    assert float(solid.johnson_cook_yield(0.0, 0.0, p)) == A
    g = jax.grad(lambda e, q: solid.johnson_cook_yield(e, 0.0, q), argnums=(0, 1))(0.0, p)
    leaves = [g[0]] + list(g[1])
    assert all(np.isfinite(float(x)) for x in leaves)
    assert float(g[1].a) == 1.0


# ---- radial return ----------------------------------------------------------------------------

@jax.jit
def drive(strain_rates, dt, G, params, tau0=None):
    """Integrate a prescribed strain-rate history [steps, 3] at one material point:
    τ_trial = τ + Δt · jaumann_rate(τ, ε̇, 0, G) (= τ + 2G dev(Δε)), then radial_return."""
    tau0 = jnp.zeros(4) if tau0 is None else tau0

    def step(carry, rate):
        tau, ep = carry
        trial = tau + dt * solid.jaumann_rate(tau, rate, 0.0, G)
        out = solid.radial_return(trial, ep, dt, G, params)
        return (out.tau, out.eps_p), (out.tau, out.eps_p, out.delta_eps_p, trial)

    _, hist = jax.lax.scan(step, (tau0, jnp.zeros(())), strain_rates)
    return hist


def eq_total_strain(strain_rates, dt):
    """ε_eq of the accumulated total strain: sqrt(2/3 e:e) of its 3D deviator (ε_zz = 0)."""
    eps = np.cumsum(np.asarray(strain_rates) * dt, axis=0)
    out = []
    for e in eps:
        m = dev3(to_3x3([e[0], e[1], e[2], 0.0]))
        out.append(np.sqrt(2.0 / 3.0 * np.sum(m * m)))
    return np.array(out)


@pytest.mark.parametrize("direction,d_eq", [
    ((0.0, 0.0, 1.0), 2.5e-4),  # pure shear ε_xy
    ((1.0, 0.0, 0.0), 3e-4),    # uniaxial strain ε_xx (plane strain ε_yy = ε_zz = 0)
    ((1.0, -0.3, 0.5), 2.2e-4),  # a general proportional path
])
def test_radial_return_proportional_closed_form(direction, d_eq):
    """Reference: rate-independent (C = 0) proportional loading from rest. With τ = 2G(e − e_p) all
    along one direction, σ_eq = 3G(ε_eq − ε_p) and consistency σ_eq = A + B ε_p^n, step-size
    independent for radial return; ε_p solved here with scipy.optimize.brentq."""
    dt, steps = 1e-6, 300  # first yield at ε_eq = A/(3G) = 6.5e-4, i.e. after 2–3 steps
    u = np.asarray(direction)
    unit_eq = eq_total_strain(u[None] / dt, dt)[0]  # ε_eq of one unit step
    rates = np.tile(u * d_eq / unit_eq / dt, (steps, 1))  # Δε_eq = d_eq per step
    tau, ep, dep, _ = (np.asarray(x) for x in drive(jnp.asarray(rates), dt, G_CU, jc(c=0.0)))
    e_eq = eq_total_strain(rates, dt)
    ep_ref = np.array([brentq(lambda x: 3 * G_CU * (e - x) - A - B * x ** N, 0.0, e, xtol=1e-300, rtol=1e-15)
                       if 3 * G_CU * e > A else 0.0 for e in e_eq])
    plastic = ep_ref > 0
    assert plastic.sum() > 290 and (~plastic).sum() >= 2
    seq = np.asarray(solid.von_mises(jnp.asarray(tau)))
    np.testing.assert_allclose(seq[~plastic], 3 * G_CU * e_eq[~plastic], rtol=1e-12)  # elastic steps
    assert np.all(ep[~plastic] == 0.0) and np.all(dep[~plastic] == 0.0)
    np.testing.assert_allclose(ep[plastic], ep_ref[plastic], rtol=1e-6)
    np.testing.assert_allclose(seq[plastic], A + B * ep_ref[plastic] ** N, rtol=1e-6)
    np.testing.assert_allclose(seq[plastic], 3 * G_CU * (e_eq[plastic] - ep[plastic]), rtol=1e-9)
    # radial return keeps the direction: τ ∥ dev(direction)
    dvec = dev3(to_3x3([u[0], u[1], u[2], 0.0]))
    dvec = np.array([dvec[0, 0], dvec[1, 1], dvec[0, 1], dvec[2, 2]])
    cos = tau[-1] @ (dvec * [1, 1, 2, 1]) / np.sqrt(solid.double_contraction(jnp.asarray(tau[-1]))
                                                    * solid.double_contraction(jnp.asarray(dvec)))
    assert float(cos) == pytest.approx(1.0, abs=1e-12)


def test_radial_return_rate_dependent():
    """Reference: eq. 12 with C = 0.025 at a constant shear rate ε̇_xy = 1000 /s: after every
    plastic step σ_eq = σ_y(ε_p, Δε_p/Δt) (numpy formula), and Δε_p is the root of the fully
    implicit scalar condition σ_eq_trial − 3GΔ = σ_y(ε_p + Δ, Δ/Δt), solved here with brentq from a
    trial stress computed with 3×3 matrices (τ_trial = τ + 2G dev(Δε))."""
    dt, steps = 1e-6, 120
    rates = np.tile([0.0, 0.0, 1e3], (steps, 1))
    tau, ep, dep, trial = (np.asarray(x) for x in drive(jnp.asarray(rates), dt, G_CU, jc()))
    plastic = dep > 0
    assert plastic.sum() > 100
    seq = np.asarray(solid.von_mises(jnp.asarray(tau)))
    rate = dep / dt
    assert np.all(rate[plastic] > REF)  # the log term is active
    sy = (A + B * ep ** N) * (1 + C * np.log(np.maximum(rate / REF, 1.0)))
    np.testing.assert_allclose(seq[plastic], sy[plastic], rtol=1e-6)
    # independent per-step root from an independently built trial stress
    de = dev3(to_3x3([0.0, 0.0, 1e3 * dt, 0.0]))
    ep_prev = np.concatenate([[0.0], ep[:-1]])
    tau_prev = np.concatenate([np.zeros((1, 4)), tau[:-1]])
    for k in np.flatnonzero(plastic)[::7]:
        Tt = to_3x3(tau_prev[k]) + 2 * G_CU * de
        np.testing.assert_allclose(trial[k], [Tt[0, 0], Tt[1, 1], Tt[0, 1], Tt[2, 2]], rtol=1e-12, atol=1e-3)
        s = seq_np(Tt)

        def f(x, s=s, e0=ep_prev[k]):
            return s - 3 * G_CU * x - (A + B * (e0 + x) ** N) * (1 + C * np.log(max(x / dt / REF, 1.0)))

        ref = brentq(f, 0.0, (s - A) / (3 * G_CU), xtol=1e-300, rtol=1e-15)
        assert dep[k] == pytest.approx(ref, rel=1e-6)
    # rate hardening: above the rate-independent curve at the same plastic strain
    assert np.all(seq[plastic] > (A + B * ep[plastic] ** N))


def test_load_unload_reverse():
    """Reference: isotropic hardening (J2). Pure shear, 40 loading steps of Δε_xy = +2e-3 then 160
    of −2e-3: ε_p never decreases; unloading is elastic (Δε_p = 0 exactly, τ = τ_trial) until
    |τ_xy| reaches τ_y = σ_y(ε_p)/√3 on the reverse side, i.e. for floor(τ_y/(G Δε)) steps (the
    trial changes by 2G Δε per step and must travel 2 τ_y), then the reverse steps are plastic
    with σ_eq = σ_y(ε_p)."""
    dt, d = 1e-6, 2e-3
    rates = np.concatenate([np.tile([0.0, 0.0, d / dt], (40, 1)), np.tile([0.0, 0.0, -d / dt], (160, 1))])
    tau, ep, dep, trial = (np.asarray(x) for x in drive(jnp.asarray(rates), dt, G_CU, jc(c=0.0)))
    assert np.all(dep >= 0.0) and np.all(np.diff(ep) >= 0.0)
    assert np.all(dep[5:40] > 0)  # loading is plastic after the first yield
    tau_y = (A + B * ep[39] ** N) / np.sqrt(3.0)
    n_el = int(np.floor(tau_y / (G_CU * d)))
    unload = slice(40, 40 + n_el)
    assert np.all(dep[unload] == 0.0) and np.all(ep[unload] == ep[39])
    np.testing.assert_array_equal(tau[unload], trial[unload])
    assert tau[39, 2] > 0 and tau[40 + n_el - 1, 2] < 0  # passes through zero elastically
    rev = slice(40 + n_el, 200)
    assert np.all(dep[rev] > 0) and np.all(tau[rev, 2] < 0)
    seq = np.asarray(solid.von_mises(jnp.asarray(tau)))
    np.testing.assert_allclose(seq[rev], A + B * ep[rev] ** N, rtol=1e-9)
    assert ep[-1] > 2 * ep[39]


def test_radial_return_gradients_match_finite_differences():
    """Reference: central finite differences (float64, relative step 1e-6) of the final σ_eq after
    a plastic, rate-dependent shear path w.r.t. B, G, A, n and C; the gradient is the implicit-
    function gradient through the one Newton correction."""
    dt, steps = 1e-6, 40
    rates = jnp.asarray(np.tile([2e2, -1e2, 8e2], (steps, 1)))

    def final_seq(theta):
        b, g, a, n, c = theta
        tau, _, _, _ = drive(rates, dt, g, jc(a=a, b=b, n=n, c=c))
        return solid.von_mises(tau[-1])

    theta = jnp.asarray([B, G_CU, A, N, C])
    grad = np.asarray(jax.grad(final_seq)(theta))
    for i in range(5):
        h = 1e-6 * float(theta[i])
        e = jnp.zeros(5).at[i].set(h)
        fd = (float(final_seq(theta + e)) - float(final_seq(theta - e))) / (2 * h)
        assert grad[i] == pytest.approx(fd, rel=1e-5), i


def test_radial_return_no_nan_gradients():
    """Reference: finite gradients at τ_trial = 0, ε_p = 0 (elastic: dτ/dτ_trial = I) and on the
    first plastic step from ε_p = 0 (where dσ_y/dε_p = ∞ for n < 1)."""
    def loss(tau_trial, ep, G, params):
        out = solid.radial_return(tau_trial, ep, 1e-6, G, params)
        return jnp.sum(out.tau * jnp.asarray([1.0, 2.0, 3.0, 4.0])) + out.eps_p + out.eps_p_rate * 1e-6

    for t in (jnp.zeros(4), jnp.asarray([0.0, 0.0, 1e8, 0.0])):  # elastic at 0; plastic (σ_eq = 173 MPa > A)
        g = jax.grad(loss, argnums=(0, 1, 2, 3))(t, jnp.asarray(0.0), G_CU, jc())
        leaves = jax.tree_util.tree_leaves(g)
        assert all(np.all(np.isfinite(np.asarray(x))) for x in leaves)
    g0 = jax.grad(loss)(jnp.zeros(4), jnp.asarray(0.0), G_CU, jc())
    np.testing.assert_array_equal(np.asarray(g0), [1.0, 2.0, 3.0, 4.0])
    assert np.all(np.isfinite(np.asarray(jax.grad(solid.von_mises)(jnp.zeros(4)))))


def test_radial_return_batched_and_float32():
    """Reference: the scalar calls (vmap/broadcast over a particle axis with mixed elastic and
    plastic lanes and per-particle G, jitted); float32 inputs give float32 outputs within 1e-5 of
    float64."""
    rng = np.random.default_rng(3)
    t = rng.normal(size=(6, 4)) * 1.2e8
    t[:, 3] = -t[:, 0] - t[:, 1]
    t[0] = 0.0
    ep = np.array([0.0, 0.0, 0.1, 0.3, 0.0, 1.0])
    G = np.full(6, G_CU) * np.linspace(0.8, 1.2, 6)
    fn = jax.jit(lambda a, b, g: solid.radial_return(a, b, 1e-6, g, jc()))
    batched = fn(jnp.asarray(t), jnp.asarray(ep), jnp.asarray(G))
    dep = np.asarray(batched.delta_eps_p)
    assert (dep > 0).any() and (dep == 0).any()
    for i in range(6):
        one = solid.radial_return(jnp.asarray(t[i]), jnp.asarray(ep[i]), 1e-6, G[i], jc())
        np.testing.assert_allclose(np.asarray(batched.tau[i]), np.asarray(one.tau), rtol=1e-14, atol=1e-6)
        assert float(batched.delta_eps_p[i]) == pytest.approx(float(one.delta_eps_p), rel=1e-14, abs=0)
    p32 = solid.JohnsonCookParams(*(jnp.float32(v) for v in (A, B, N, C, REF)))
    out32 = solid.radial_return(jnp.asarray(t, jnp.float32), jnp.asarray(ep, jnp.float32), jnp.float32(1e-6),
                                jnp.asarray(G, jnp.float32), p32)
    assert all(x.dtype == jnp.float32 for x in out32)
    np.testing.assert_allclose(np.asarray(out32.tau), np.asarray(batched.tau), rtol=1e-5, atol=1e-5 * 1.2e8)
    np.testing.assert_allclose(np.asarray(out32.eps_p), np.asarray(batched.eps_p), rtol=1e-5, atol=1e-9)


def test_radial_return_over_several_bisection_chunks_matches_brentq():
    """The bisection runs on the plastic lanes only, gathered in chunks of solid.BISECTION_CHUNK:
    with 700 lanes of which ~600 plastic (3 chunks) every lane's Δε_p equals the root of its
    consistency condition found by scipy's brentq (to 1e-10 relative; the remainder is the root
    finder's tolerance), elastic lanes return Δε_p = 0, and under vmap two particle sets with
    different plastic counts (1 and 3 chunks) each equal their own unbatched call."""
    rng = np.random.default_rng(11)
    n = 700
    ep = np.where(rng.uniform(size=n) < 0.3, 0.0, rng.uniform(0.0, 0.8, n))
    d = rng.normal(size=(n, 4))
    d[:, 3] = -d[:, 0] - d[:, 1]
    d /= np.asarray(solid.von_mises(jnp.asarray(d)))[:, None]
    sy = A + B * ep ** N
    over = np.where(rng.uniform(size=n) < 0.85, 1.0 + 10 ** rng.uniform(-5, 0, n), rng.uniform(0.0, 0.99, n))
    t = d * (sy * over)[:, None]
    dt = 2e-9
    out = jax.jit(lambda a, b: solid.radial_return(a, b, dt, G_CU, jc()))(jnp.asarray(t), jnp.asarray(ep))
    dep = np.asarray(out.delta_eps_p)
    plastic = over > 1.0
    assert plastic.sum() > 2 * solid.BISECTION_CHUNK
    assert np.all(dep[~plastic] == 0.0) and np.all(dep[plastic] > 0.0)

    def f(x, s, e):
        rate = max(x / dt / REF, 1.0)
        return s - 3.0 * G_CU * x - (A + B * (e + x) ** N) * (1.0 + C * np.log(rate))

    for i in np.nonzero(plastic)[0][::7]:
        s_eq = sy[i] * over[i]
        root = brentq(f, 0.0, (s_eq - A) / (3 * G_CU), args=(s_eq, ep[i]), xtol=1e-300, rtol=1e-15)
        assert dep[i] == pytest.approx(root, rel=1e-10)
    few = np.where((np.arange(n) < 100)[:, None], t, 0.0 * t)  # at most 100 plastic lanes: one chunk
    both = jax.vmap(lambda a, b: solid.radial_return(a, b, dt, G_CU, jc()))(
        jnp.asarray(np.stack([few, t])), jnp.asarray(np.stack([ep, ep])))
    for k, tk in enumerate((few, t)):
        one = solid.radial_return(jnp.asarray(tk), jnp.asarray(ep), dt, G_CU, jc())
        np.testing.assert_allclose(np.asarray(both.delta_eps_p[k]), np.asarray(one.delta_eps_p), rtol=1e-13, atol=0)


# ---- artificial stress --------------------------------------------------------------------------

EPS_AS, RHO = 0.3, 1000.0


def art_np(s):
    """GMS 2001 by principal axes with np.linalg.eigh: R = V diag(−ε max(λ, 0)/ρ²) Vᵀ."""
    lam, V = np.linalg.eigh(np.array([[s[0], s[2]], [s[2], s[1]]]))
    R = V @ np.diag(-EPS_AS * np.maximum(lam, 0.0) / RHO ** 2) @ V.T
    return np.array([R[0, 0], R[1, 1], R[0, 1]])


def art(s):
    return np.array([float(x) for x in solid.artificial_stress(*(jnp.asarray(v) for v in s), RHO, EPS_AS)])


def test_artificial_stress_principal_values():
    """Reference: Gray, Monaghan & Swift 2001 (CMAME 190:6641): uniaxial tension σ_xx = s gives
    R_xx = −ε s/ρ², R_yy = R_xy = 0; compression gives 0; a tension state rotated by 30° gives the
    rotated R (R = Q R0 Qᵀ); random states match an eigh decomposition."""
    s = 2.5e6
    np.testing.assert_allclose(art([s, 0.0, 0.0]), [-EPS_AS * s / RHO ** 2, 0.0, 0.0], rtol=1e-14, atol=1e-20)
    np.testing.assert_array_equal(art([-s, 0.0, 0.0]), [0.0, 0.0, 0.0])
    np.testing.assert_array_equal(art([-s, -0.3 * s, 0.2 * s]), [0.0, 0.0, 0.0])
    a = np.deg2rad(30.0)
    Q = np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])
    S0 = np.diag([s, -0.4 * s])  # tension along x', compression along y'
    S = Q @ S0 @ Q.T
    R = Q @ np.diag([-EPS_AS * s / RHO ** 2, 0.0]) @ Q.T
    np.testing.assert_allclose(art([S[0, 0], S[1, 1], S[0, 1]]), [R[0, 0], R[1, 1], R[0, 1]], rtol=1e-12,
                               atol=1e-14 * EPS_AS * s / RHO ** 2)
    rng = np.random.default_rng(0)
    for x in rng.normal(size=(20, 3)) * 1e6:
        np.testing.assert_allclose(art(x), art_np(x), rtol=1e-10, atol=1e-12 * np.abs(x).max() * EPS_AS / RHO ** 2)


def test_artificial_stress_isotropic_gradients():
    """Reference: at isotropic stress (equal eigenvalues) R = −ε σ⁺/ρ² is smooth: the Jacobian
    ∂(R_xx, R_yy, R_xy)/∂(σ_xx, σ_yy, σ_xy) is −ε/ρ² diag(1, 1, 1) in tension, 0 in compression,
    finite at σ = 0; the values match eigh."""
    jac = jax.jacobian(lambda v: jnp.stack(solid.artificial_stress(v[0], v[1], v[2], RHO, EPS_AS)))
    for p, expect in ((1e6, -EPS_AS / RHO ** 2), (-1e6, 0.0), (0.0, None)):
        v = jnp.asarray([p, p, 0.0])
        J = np.asarray(jac(v))
        assert np.all(np.isfinite(J))
        np.testing.assert_allclose(art([p, p, 0.0]), art_np([p, p, 0.0]), rtol=1e-14, atol=1e-30)
        if expect is not None:
            np.testing.assert_allclose(J, expect * np.eye(3), rtol=1e-12, atol=1e-30)
    gr = jax.grad(lambda rho: solid.artificial_stress(1e6, 1e6, 0.0, rho, EPS_AS)[0])(RHO)
    assert float(gr) == pytest.approx(2 * EPS_AS * 1e6 / RHO ** 3, rel=1e-12)


def test_reconstructed_approach_limiter():
    """solid.reconstructed_approach (Rosswog 2015/2020): v^R_ab·x_ab = v_ab·x_ab − ½ Φ (g_a + g_b),
    Φ = 4 g_a g_b/(g_a + g_b)² (van Leer) for slopes of one sign, else 0; × exp(−((η − η_c)/0.2)²)
    below η_c, clipped to [min(v_ab·x_ab, 0), 0]. Hand values and the linear-field identity."""
    rng = np.random.default_rng(0)
    grad_v = rng.normal(size=(2, 2))
    x = rng.normal(size=(50, 2))
    g = np.einsum("ki,ij,kj->k", x, grad_v, x)  # x·L x = v_ab·x_ab of the linear field v = L x
    r2 = np.full(50, 1.0)  # η = r/h = 1 with h = 1
    out = solid.reconstructed_approach(jnp.asarray(g), jnp.asarray(g), jnp.asarray(g), jnp.asarray(r2), 1.0, 0.8)
    np.testing.assert_allclose(np.asarray(out), 0.0, atol=1e-14 * np.abs(g).max())
    # g_a = −1, g_b = −3: Φ = 12/16 = 0.75, v^R·x = −2 + ½ 0.75 × 4 = −0.5; symmetric in (a, b)
    for ga, gb in ((-1.0, -3.0), (-3.0, -1.0)):
        assert float(solid.reconstructed_approach(-2.0, ga, gb, 1.0, 1.0, 0.8)) == pytest.approx(-0.5, rel=1e-14)
    # slopes of opposite sign (a jump between a compression and an expansion): the full jump
    assert float(solid.reconstructed_approach(-2.0, -1.0, 3.0, 1.0, 1.0, 0.8)) == -2.0
    # closer than η_c = 0.8 by 0.2: Φ × e^{-1}
    expect = -2.0 + 0.5 * 0.75 * np.exp(-1.0) * 4.0
    assert float(solid.reconstructed_approach(-2.0, -1.0, -3.0, 0.36, 1.0, 0.8)) == pytest.approx(expect, rel=1e-14)
    # clipping: receding pairs get 0 whatever the slopes; a reconstruction beyond the actual jump
    # (slopes of an expansion, g > 0, on an approaching pair) is held at the actual jump
    assert float(solid.reconstructed_approach(0.5, 1.0, 1.0, 1.0, 1.0, 0.8)) == 0.0
    assert float(solid.reconstructed_approach(0.5, -1.0, -1.0, 1.0, 1.0, 0.8)) == 0.0
    assert float(solid.reconstructed_approach(-0.5, 1.0, 3.0, 1.0, 1.0, 0.8)) == -0.5
