"""Constitutive part of the elastic–plastic SPH solid, 2D plane strain (section 2.3, eqs. 11–12).

Conventions (every function is pure and elementwise over leading axes, e.g. a particle axis):

* Deviatoric stress τ [Pa]: last axis 4, components (xx, yy, xy, zz). Plane strain has
  ε_zz = 0 but τ_zz ≠ 0: the deviator is taken with the 3D trace (eq. 11's ⅓ δ^{αβ} ε̇^{γγ} sums
  over three dimensions with ε̇_zz = 0), so τ_xx + τ_yy + τ_zz = 0 is kept by the rate form.
  The xz and yz components stay zero and are not stored.
* Strain rate ε̇ [1/s]: last axis 3, tensor components (xx, yy, xy) with
  ε̇^{xy} = ½(∂u/∂y + ∂v/∂x) (the tensor shear, not the engineering shear 2ε̇^{xy}).
* Rotation rate [1/s]: the single component R^{xy} = ½(∂u/∂y − ∂v/∂x), R^{yx} = −R^{xy}
  (Libersky & Petschek's R^{αβ} = ½(∂v^α/∂x^β − ∂v^β/∂x^α), i.e. the spin W = ½(L − Lᵀ) of the
  velocity gradient L^{αβ} = ∂v^α/∂x^β). A rigid rotation v = ω × x has R^{xy} = −ω.
* Double contraction τ:τ = τ_xx² + τ_yy² + τ_zz² + 2 τ_xy²; von Mises σ_eq = sqrt(3/2 τ:τ).
* Johnson–Cook constants are a :class:`JohnsonCookParams` pytree of arrays (scalars or
  broadcastable per particle), so gradients with respect to them flow.

The full Cauchy stress is σ = −P I + τ with P from the EOS (:mod:`jaxsph.eos`, eq. 13); the
artificial stress of Gray, Monaghan & Swift (2001) takes its in-plane components.

Plasticity (eq. 12) is isothermal as printed in the paper: the Johnson–Cook thermal factor
[1 − T*^m] is left out (the paper gives no energy/temperature equation for the solid).
"""
from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np


class JohnsonCookParams(NamedTuple):
    """Johnson–Cook strength constants of eq. 12 (OFHC copper: A = 90 MPa, B = 292 MPa, n = 0.31,
    C = 0.025, ε̇0 = 1 s⁻¹; shared/reference/README.md)."""

    a: jnp.ndarray  # A, initial yield stress [Pa]
    b: jnp.ndarray  # B, hardening modulus [Pa]
    n: jnp.ndarray  # n (the paper's N), hardening exponent [-]
    c: jnp.ndarray  # C, strain-rate coefficient [-]
    ref_rate: jnp.ndarray  # ε̇0, reference plastic strain rate [1/s]


class WaveSpeeds(NamedTuple):
    """Elastic wave speeds [m/s] of a plane-strain solid."""

    longitudinal: jnp.ndarray  # P wave, sqrt((K + 4G/3)/ρ)
    shear: jnp.ndarray  # S wave, sqrt(G/ρ)
    bar: jnp.ndarray  # plane-strain strip, sqrt(E/((1 − ν²) ρ))


class ReturnMap(NamedTuple):
    """Result of :func:`radial_return` (shapes: τ [..., 4], the rest [...])."""

    tau: jnp.ndarray  # deviatoric stress on the yield surface (or the elastic trial) [Pa]
    eps_p: jnp.ndarray  # updated equivalent plastic strain [-]
    eps_p_rate: jnp.ndarray  # equivalent plastic strain rate Δε_p/Δt of this step [1/s]
    delta_eps_p: jnp.ndarray  # plastic strain increment Δε_p ≥ 0 of this step [-]


# ---- elastic moduli ------------------------------------------------------------------------

def shear_modulus(E, nu):
    """G = E / (2(1 + ν)) [Pa]."""
    return E / (2.0 * (1.0 + nu))


def bulk_modulus(E, nu):
    """K = E / (3(1 − 2ν)) [Pa], the 3D bulk modulus (plane strain keeps it: ε_zz = 0 does not
    change the material law, only the kinematics)."""
    return E / (3.0 * (1.0 - 2.0 * nu))


def plane_strain_wave_speeds(E, nu, rho) -> WaveSpeeds:
    """Longitudinal sqrt((K + 4G/3)/ρ) = sqrt(E(1 − ν)/((1 + ν)(1 − 2ν)ρ)), shear sqrt(G/ρ) and
    the bar speed of a plane-strain strip sqrt(E/((1 − ν²)ρ)) [m/s] (E [Pa], ρ [kg/m³])."""
    G = shear_modulus(E, nu)
    K = bulk_modulus(E, nu)
    return WaveSpeeds(
        longitudinal=jnp.sqrt((K + 4.0 * G / 3.0) / rho),
        shear=jnp.sqrt(G / rho),
        bar=jnp.sqrt(E / ((1.0 - nu ** 2) * rho)),
    )


def longitudinal_speed(sp) -> float:
    """c_L = sqrt((K + 4G/3)/ρ0) = sqrt(c0² + 4G/(3ρ0)) [m/s] of SolidParams ``sp`` (K = ρ0 c0², c0 its
    EOS's bulk sound speed, G its shear modulus); host-side, in float64."""
    rho0, c0, g = float(sp.eos.rho0), float(sp.eos.c0), float(sp.shear_modulus)
    return float(np.sqrt(c0 * c0 + 4.0 * g / (3.0 * rho0)))


# ---- eq. 11: Jaumann stress rate -----------------------------------------------------------

def jaumann_rate(tau, strain_rate, rotation, G):
    """Deviatoric stress rate dτ/dt [Pa/s], shape [..., 4] (xx, yy, xy, zz), of eq. 11:

        τ̇^{αβ} = 2G (ε̇^{αβ} − ⅓ δ^{αβ} ε̇^{γγ}) + τ^{αγ} R^{βγ} + τ^{γβ} R^{αγ}

    with the 3D trace ε̇^{γγ} = ε̇_xx + ε̇_yy (ε̇_zz = 0, plane strain) and R antisymmetric with the
    only in-plane component R^{xy} = r. Written out (τ symmetric, R^{yx} = −r, no z rotation):

        xx:  2G (ε̇_xx − tr/3) + 2 τ_xy r
        yy:  2G (ε̇_yy − tr/3) − 2 τ_xy r
        xy:  2G ε̇_xy + r (τ_yy − τ_xx)
        zz: −2G tr/3

    In matrix form τ̇ = 2G dev(D) + W τ − τ W with D, W the symmetric and antisymmetric parts of
    the velocity gradient (W^{xy} = r): the Zaremba–Jaumann rate, objective under rigid rotation.

    tau: [..., 4] [Pa]; strain_rate: [..., 3] (xx, yy, xy) [1/s]; rotation: [...] R^{xy} [1/s];
    G: shear modulus [Pa], scalar or broadcastable to [...].
    """
    txx, tyy, txy = tau[..., 0], tau[..., 1], tau[..., 2]
    exx, eyy, exy = strain_rate[..., 0], strain_rate[..., 1], strain_rate[..., 2]
    r = rotation
    tr3 = (exx + eyy) / 3.0
    two_g = 2.0 * G
    return jnp.stack([
        two_g * (exx - tr3) + 2.0 * txy * r,
        two_g * (eyy - tr3) - 2.0 * txy * r,
        two_g * exy + r * (tyy - txx),
        -two_g * tr3,
    ], axis=-1)


# ---- invariants -----------------------------------------------------------------------------

def double_contraction(tau):
    """τ:τ = τ_xx² + τ_yy² + τ_zz² + 2 τ_xy² [Pa²], shape [...]."""
    return tau[..., 0] ** 2 + tau[..., 1] ** 2 + tau[..., 3] ** 2 + 2.0 * tau[..., 2] ** 2


def _safe_sqrt(x):
    """sqrt(x) for x ≥ 0 with gradient 0 (not inf/NaN) at x = 0."""
    pos = x > 0.0
    return jnp.where(pos, jnp.sqrt(jnp.where(pos, x, 1.0)), 0.0)


def von_mises(tau):
    """Von Mises equivalent stress σ_eq = sqrt(3/2 τ:τ) [Pa], shape [...]; gradient 0 at τ = 0."""
    return _safe_sqrt(1.5 * double_contraction(tau))


def elastic_energy_density(tau, G):
    """Deviatoric (shear) elastic energy per unit volume τ:τ / (4G) [J/m³], shape [...]
    (τ = 2G e_el gives G e_el:e_el)."""
    return double_contraction(tau) / (4.0 * G)


# ---- eq. 12: Johnson–Cook yield stress ------------------------------------------------------

def _safe_power(x, n):
    """x^n for x ≥ 0, 0 at x ≤ 0, with finite gradients at x = 0 w.r.t. x (0 there, the one-sided
    slope n x^{n−1} being infinite for n < 1) and n (x^n ln x → 0)."""
    pos = x > 0.0
    return jnp.where(pos, jnp.where(pos, x, 1.0) ** n, 0.0)


def johnson_cook_yield(eps_p, eps_p_rate, jc: JohnsonCookParams):
    """Yield stress σ_y [Pa] of eq. 12, isothermal as printed (no thermal-softening factor):

        σ_y = [A + B ε_p^n] [1 + C ln(max(ε̇_p/ε̇0, 1))]

    The floor ε̇* = max(ε̇_p/ε̇0, 1) is the usual practice (the rate term never softens below the
    quasi-static curve; eq. 12 as printed goes to −∞ as ε̇_p → 0, e.g. in an elastic step).

    eps_p: equivalent plastic strain [-] (≥ 0); eps_p_rate: its rate [1/s]; shapes broadcast.
    """
    hardening = jc.a + jc.b * _safe_power(eps_p, jc.n)
    ratio = eps_p_rate / jc.ref_rate
    above = ratio > 1.0
    rate = 1.0 + jc.c * jnp.where(above, jnp.log(jnp.where(above, ratio, 1.0)), 0.0)
    return hardening * rate


# ---- radial return --------------------------------------------------------------------------

def default_iterations(dtype) -> int:
    """Bisection steps that shrink the bracket below the dtype's resolution (31 for float32,
    60 for float64)."""
    return int(jnp.finfo(dtype).nmant) + 8


BISECTION_CHUNK = 256  # plastic lanes per chunk of the radial return's bisection


def _bisect_plastic_lanes(f, plastic, hi, args, iterations, chunk=BISECTION_CHUNK):
    """Root of the decreasing f(Δ, *args) on [0, hi] by ``iterations`` halvings, for the lanes where
    ``plastic`` holds; 0 in the others (whose root radial_return does not use).

    Why: the return map runs on every solid row every step, but only the rows on the yield surface
    need the root, and in the jet those are a few per cent of them. The plastic lanes are gathered
    in chunks of ``chunk`` (as many chunks as the step has plastic lanes, a dynamic trip count),
    bisected and scattered back: the same halvings on the same numbers as bisecting every lane,
    for a few per cent of the work. Scalar arguments (the jet's G, Δt, Johnson–Cook constants) are
    not gathered; with them the result is the same bits as bisecting every lane (5 360-lane samples,
    float32 and float64). Per-lane arguments are gathered, and XLA may then round f's last bit
    differently (gathering the scalars too gave Δ within 3e-6 relative in float32, 1e-14 in
    float64). The return map of 5 360 copper rows with 2 % of them plastic: 1.25 → 0.33 ms
    float32, 6.3 → 0.9 ms float64, on this 2-core CPU; with every lane plastic 1.45 → 1.65 ms.)

    ``plastic``, ``hi``: [...]; ``args``: arrays broadcastable to [...] or pytrees of them (f's other
    arguments, e.g. the Johnson–Cook constants); scalars pass to f as they are, per-lane arrays are
    gathered."""
    shape, n = hi.shape, hi.size
    leaves, tree = jax.tree_util.tree_flatten(args)
    # one padded column per per-lane argument (None: a scalar, not gathered); the ghost lane n has
    # hi = 0 (root 0) and unit constants
    cols = [None if jnp.ndim(x) == 0 else
            jnp.concatenate([jnp.broadcast_to(x, shape).ravel(), jnp.ones((1,), hi.dtype)]) for x in leaves]
    hi_col = jnp.concatenate([hi.ravel(), jnp.zeros((1,), hi.dtype)])
    n_pad = -(-n // chunk) * chunk
    idx = jnp.nonzero(plastic.ravel(), size=n_pad, fill_value=n)[0]
    n_chunks = (jnp.sum(plastic) + chunk - 1) // chunk

    def solve(c, roots):
        sel = jax.lax.dynamic_slice(idx, (c * chunk,), (chunk,))
        a = jax.tree_util.tree_unflatten(tree, [x if col is None else col[sel] for x, col in zip(leaves, cols)])
        lo, top = jnp.zeros((chunk,), hi.dtype), hi_col[sel]

        def halve(_, bracket):
            lo, top = bracket
            mid = 0.5 * (lo + top)
            pos = f(mid, *a) > 0.0
            return jnp.where(pos, mid, lo), jnp.where(pos, top, mid)

        lo, top = jax.lax.fori_loop(0, iterations, halve, (lo, top))
        return roots.at[sel].set(0.5 * (lo + top))

    roots = jax.lax.fori_loop(0, n_chunks, solve, jnp.zeros((n + 1,), hi.dtype))
    return roots[:n].reshape(shape)


def radial_return(tau_trial, eps_p, dt, G, jc: JohnsonCookParams, iterations=None) -> ReturnMap:
    """Radial return of a trial deviatoric stress onto the rate-dependent Johnson–Cook surface.

    Elastic step if σ_eq(τ_trial) ≤ σ_y(ε_p, rate floor) = A + B ε_p^n: τ = τ_trial, Δε_p = 0.
    Otherwise Δ = Δε_p > 0 solves the (fully implicit) consistency condition

        f(Δ) = σ_eq_trial − 3 G Δ − σ_y(ε_p + Δ, Δ/Δt) = 0,

    and τ = τ_trial (σ_eq_trial − 3GΔ)/σ_eq_trial (the deviatoric direction is kept). f decreases
    in Δ, f(0) > 0 and f((σ_eq_trial − A)/(3G)) = A − σ_y ≤ 0 (σ_y ≥ A for B, C ≥ 0), so the root is
    bracketed. For n < 1 the hardening slope is infinite at ε_p = 0 and Newton from 0 stalls, so
    the root Δ* is found by bisection (``iterations`` halvings, static; default
    :func:`default_iterations` of the dtype) under ``stop_gradient``, on the plastic lanes only
    (:func:`_bisect_plastic_lanes`), then one Newton correction

        Δ = Δ* − f(Δ*; θ) / stop_gradient(f'(Δ*))

    changes the value by at most a rounding-level amount and gives Δ the implicit-function
    gradient dΔ/dθ = −(∂f/∂θ)/f' with respect to τ_trial, ε_p, Δt, G and the Johnson–Cook constants.

    tau_trial: [..., 4] [Pa]; eps_p: [...] [-]; dt: time step [s] (> 0); G [Pa] and the fields of
    ``jc``: scalars or broadcastable to [...]. Elementwise, jit- and vmap-safe; no NaN gradient at
    τ_trial = 0 or ε_p = 0.
    """
    if iterations is None:
        iterations = default_iterations(jnp.result_type(tau_trial))
    s_trial = von_mises(tau_trial)
    plastic = s_trial > johnson_cook_yield(eps_p, 0.0, jc)

    def f(delta, s, ep, g, params, h):
        return s - 3.0 * g * delta - johnson_cook_yield(ep + delta, delta / h, params)

    # The root is bracketed by [0, hi]; elastic lanes get root 0 (unused), where f and its slope
    # are finite, so the unselected branch never produces NaN values or gradients.
    sg = jax.lax.stop_gradient
    s0, ep0, g0, jc0, dt0 = sg(s_trial), sg(eps_p), sg(G), jax.tree_util.tree_map(sg, jc), sg(dt)
    hi0 = jnp.maximum((s0 - jc0.a) / (3.0 * g0), 0.0)

    root = sg(_bisect_plastic_lanes(f, plastic, hi0, (s0, ep0, g0, jc0, dt0), iterations))

    # One Newton step at the root with the slope held constant: implicit-function gradient.
    # Elementwise f, so the JVP with unit tangent is the diagonal derivative f'(Δ*) ≤ −3G < 0.
    _, slope = jax.jvp(lambda d: f(d, s0, ep0, g0, jc0, dt0), (root,), (jnp.ones_like(root),))
    slope = sg(slope)
    delta = root - f(root, s_trial, eps_p, G, jc, dt) / slope

    s_safe = jnp.where(plastic, s_trial, 1.0)
    scale = (s_trial - 3.0 * G * delta) / s_safe
    tau_plastic = tau_trial * scale[..., None]
    delta = jnp.where(plastic, delta, 0.0)
    return ReturnMap(
        tau=jnp.where(plastic[..., None], tau_plastic, tau_trial),
        eps_p=eps_p + delta,
        eps_p_rate=delta / dt,
        delta_eps_p=delta,
    )


def scale_to_yield(tau, eps_p, eps_p_rate, jc: JohnsonCookParams):
    """τ scaled back onto the yield surface σ_y(ε_p, ε̇_p) of the current state where it lies
    outside (no hardening update): the integrator's predictor stress, so the forces of a step are
    never evaluated with a stress the material cannot carry. [..., 4]."""
    s = von_mises(tau)
    sy = johnson_cook_yield(eps_p, eps_p_rate, jc)
    over = s > sy
    factor = jnp.where(over, sy / jnp.where(over, s, 1.0), 1.0)
    return tau * factor[..., None]


def check_params(sp) -> None:
    """ValueError naming the solid parameter, its value and its bound (host side). ``sp`` is a
    :class:`jaxsph.params.SolidParams`."""
    import math

    def need(name, v, lo, strict=True):
        v = float(v)
        if not math.isfinite(v) or (v <= lo if strict else v < lo):
            raise ValueError(f"params.solid.{name} = {v}: must be finite and {'>' if strict else '>='} {lo}")

    need("eos.rho0", sp.eos.rho0, 0.0)
    need("eos.c0", sp.eos.c0, 0.0)
    need("shear_modulus", sp.shear_modulus, 0.0)
    need("alpha", sp.alpha, 0.0, strict=False)
    need("beta", sp.beta, 0.0, strict=False)
    need("as_epsilon", sp.as_epsilon, 0.0, strict=False)
    jc = sp.johnson_cook
    if jc is not None:
        need("johnson_cook.a", jc.a, 0.0)
        need("johnson_cook.b", jc.b, 0.0, strict=False)
        need("johnson_cook.n", jc.n, 0.0)
        need("johnson_cook.c", jc.c, 0.0, strict=False)
        need("johnson_cook.ref_rate", jc.ref_rate, 0.0)


# ---- artificial viscosity on reconstructed velocities (Rosswog 2015, 2020) --------------------

def reconstructed_approach(v_dot_x, g_a, g_b, r2, h, eta_crit):
    """v^R_ab·x_ab [m²/s] of the two velocities reconstructed linearly to the pair's midpoint,
    slope-limited, for Monaghan's μ_ab (Rosswog 2015, MNRAS 448:3628, sec. 2.3; Rosswog 2020,
    ApJ 898:60, eqs. 26–28):

        v^R_a = v_a − ½ Φ L_a x_ab,   v^R_b = v_b + ½ Φ L_b x_ab
        ⇒ v^R_ab·x_ab = v_ab·x_ab − ½ Φ (g_a + g_b),   g_a = x_ab·L_a x_ab

    with L the velocity gradient ∂v^α/∂x^β and x_ab = x_a − x_b. Φ is the van Leer limiter of
    A = g_a/g_b, 4A/(1 + A)² for A > 0 and 0 otherwise (written 4 g_a g_b/(g_a + g_b)², symmetric
    in (a, b) and free of a division by g_b), so a linear velocity field (g_a = g_b = v_ab·x_ab)
    gives 0 and a jump whose two sides disagree keeps the whole v_ab·x_ab. For pairs closer than
    the lattice spacing, η = r/h < η_c, Φ is multiplied by exp(−((η − η_c)/0.2)²): there the full
    jump acts, against interpenetration (Rosswog 2020 uses η_c from the neighbour number; here
    η_c = Δp/h). The result is clipped to [min(v_ab·x_ab, 0), 0] (see the code). Φ and the result
    are symmetric in (a, b), so Π_ab stays symmetric and the pair forces conserve linear momentum.

    Why: the plain Π_ab dissipates any compressive velocity gradient, ∝ α c h ρ |∇v|² per volume,
    the same order as the plastic work σ_y |ε̇| under the abrasive (α c h ρ |∇v|/σ_y ≈ 0.8 for
    α = 0.05, |∇v| ≈ v/R ≈ 1e6 1/s at dx = 0.06 mm); the reconstruction removes the part that a
    resolved linear field carries and keeps the damping of particle-scale noise.

    v_dot_x, g_a, g_b, r2 (= |x_ab|², 0 allowed: a self slot gets a finite slope): [R, K];
    h [m] and eta_crit scalars.
    """
    s = g_a + g_b
    # s² above sqrt(tiny) keeps Φ's derivative (∝ 1/s³) finite: tiny gradients (round-off motion
    # before the impact) otherwise underflow it to 0 · ∞ = NaN in reverse mode
    floor = jnp.sqrt(jnp.finfo(jnp.result_type(s)).tiny)
    both = (g_a * g_b > 0.0) & (s * s > floor)
    phi = jnp.where(both, 4.0 * g_a * g_b / jnp.where(both, s * s, 1.0), 0.0)
    eta = _safe_sqrt(r2) / h
    close = eta < eta_crit
    phi = phi * jnp.where(close, jnp.exp(-((eta - eta_crit) / 0.2) ** 2), 1.0)
    # clipped to [min(v_ab·x_ab, 0), 0]: Π acts only on pairs that really approach (its work stays
    # dissipative), never beyond the plain Π, and stays continuous where v_ab·x_ab changes sign (a
    # mask on v_ab·x_ab < 0 alone would switch Π on with a jump and spoil rollout gradients)
    return jnp.minimum(jnp.maximum(v_dot_x - 0.5 * phi * s, jnp.minimum(v_dot_x, 0.0)), 0.0)


# ---- artificial stress (Gray, Monaghan & Swift 2001) ------------------------------------------

def artificial_stress(sxx, syy, sxy, rho, epsilon):
    """Artificial stress R (xx, yy, xy) [Pa m⁶/kg²] of Gray, Monaghan & Swift 2001 (Comput.
    Methods Appl. Mech. Eng. 190:6641), against the tensile instability.

    In the principal frame of the in-plane stress σ = −P I + τ (the caller passes σ_xx, σ_yy,
    σ_xy [Pa]) R'^{ii} = −ε σ'^{ii}/ρ² where σ'^{ii} > 0 (tension), 0 otherwise; R is R' rotated
    back. Instead of the principal angle θ = ½ atan2(2σ_xy, σ_xx − σ_yy), which is undefined at
    isotropic stress, the rotation is written with the spectral projectors
    P_± = ½(I ± S/r), S = σ − m I, m = (σ_xx + σ_yy)/2, r = sqrt(((σ_xx − σ_yy)/2)² + σ_xy²),
    eigenvalues λ_± = m ± r:

        R = −(ε/ρ²) [ ½(λ₊⁺ + λ₋⁺) I + g S ],   g = (λ₊⁺ − λ₋⁺)/(λ₊ − λ₋),  λ⁺ = max(λ, 0)

    (the same as rotating back diag(−ε λ₊⁺/ρ², −ε λ₋⁺/ρ²)). g is the divided difference of the
    ramp: 1 if both eigenvalues are ≥ 0, 0 if both ≤ 0, λ₊/(2r) with r > |m| > 0 in between, so
    value and gradient are finite at equal eigenvalues (where R = −ε σ⁺/ρ² is smooth).
    The pair term f_ab^n (R_a + R_b) that uses R lives with the momentum equation.

    sxx, syy, sxy: [...] [Pa]; rho: density [kg/m³]; epsilon: GMS's ε [-] (≈ 0.3).
    Returns (Rxx, Ryy, Rxy), each [...].
    """
    m = 0.5 * (sxx + syy)
    dxx = 0.5 * (sxx - syy)  # S = [[dxx, sxy], [sxy, −dxx]]
    r = _safe_sqrt(dxx ** 2 + sxy ** 2)
    lam_p, lam_m = m + r, m - r
    pos_p = jnp.where(lam_p > 0.0, lam_p, 0.0)
    pos_m = jnp.where(lam_m > 0.0, lam_m, 0.0)
    mixed = (lam_p > 0.0) & (lam_m < 0.0)  # implies r > |m| ≥ 0
    g = jnp.where(lam_m >= 0.0, 1.0,
                  jnp.where(mixed, lam_p / (2.0 * jnp.where(mixed, r, 1.0)), 0.0))
    k = -epsilon / rho ** 2
    iso = 0.5 * (pos_p + pos_m)
    return k * (iso + g * dxx), k * (iso - g * dxx), k * g * sxy
