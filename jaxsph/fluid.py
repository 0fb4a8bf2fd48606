"""Fluid SPH terms: continuity (eq. 6) and momentum (eq. 7) in locally averaged form.

Every term is written for the locally averaged density ρ̄ = ε ρ_f (eq. 4):
pressure comes from the EOS at the actual density ρ = ρ̄/ε, the pair sums
use m_b/ρ̄_b and P/ρ̄². Until DEM particles couple in, ε = 1 and the same code
is plain WCSPH.

Layout: rows ``a`` (a static slice of particles), a Dense neighbour index
``idx [R, K]`` padded with N, and every per-particle field gathered into its
own ``[R, K]`` array from a copy padded with one far-away ghost (so padded
slots give r ≫ 2h and W = ∇W = 0 without a mask). The ``*_terms`` helpers
return per-pair terms [R, K], which a pass of the pair layer (``jaxsph/pairs.py``: padding,
gathers, geometry, one reduction per block) sums over b.
"""
from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp

# the generic pair machinery lives in the pair layer; re-exported for the term helpers below
from .pairs import GHOST_DISTANCE, PairGeometry, dot as _dot, pad, pair_geometry, pair_sums, relative_velocity, take  # noqa: F401


def continuity_terms(vol_b, geom: PairGeometry, dv):
    """Per-pair terms of eq. 6 without the ρ̄_a factor: ((m_b/ρ̄_b) v_ab · ∇_a W_ab, v_ab · x_ab), each [R, K]."""
    v_dot_x = _dot(dv, geom.dx)
    return vol_b * v_dot_x * geom.grad, v_dot_x


def continuity_rate(rho_bar_a, vol_b, geom: PairGeometry, dv):
    """Eq. 6: dρ̄_a/dt = ρ̄_a Σ_b (m_b/ρ̄_b) v_ab · ∇_a W_ab.   vol_b = m_b/ρ̄_b [R, K]."""
    term, v_dot_x = continuity_terms(vol_b, geom, dv)
    return rho_bar_a * jnp.sum(term, axis=1), v_dot_x


class PairFactors(NamedTuple):
    """Reciprocals shared by the viscous terms of one block of pairs, each [R, K]."""

    inv_r2eta: jnp.ndarray  # 1/(r² + η²), η² = 0.01 h²
    inv_rho_sum: jnp.ndarray  # 1/(ρ̄_a + ρ̄_b)


def pair_factors(geom: PairGeometry, rho_bar_a, rho_bar_b, h) -> PairFactors:
    return PairFactors(1.0 / (geom.r2 + 0.01 * h * h), 1.0 / (rho_bar_a[:, None] + rho_bar_b))


def density_diffusion_terms(rho_bar_a, rho_bar_b, vol_b, geom: PairGeometry, f: PairFactors):
    """Per-pair terms ψ_ab·∇_a W_ab V_b [R, K] of the δ-term (without its δ h c0 factor)."""
    psi = -2.0 * (rho_bar_b - rho_bar_a[:, None]) * geom.r2 * f.inv_r2eta
    return psi * geom.grad * vol_b


def density_diffusion_rate(rho_bar_a, rho_bar_b, vol_b, geom: PairGeometry, f: PairFactors, h, c0, delta):
    """Molteni & Colagrossi (2009) δ-term added to eq. 6:
    D_a = δ h c0 Σ_b ψ_ab·∇_a W_ab V_b,  ψ_ab = 2 (ρ̄_b - ρ̄_a) x_ba/(|x_ab|² + η²)."""
    return delta * h * c0 * jnp.sum(density_diffusion_terms(rho_bar_a, rho_bar_b, vol_b, geom, f), axis=1)


def artificial_viscosity(v_dot_x, f: PairFactors, h, c0, alpha, beta):
    """Monaghan (1992) π_ab of eq. 7 (acts only on approaching pairs):
    π_ab = (-α c̄ μ_ab + β μ_ab²)/ρ̄_ab,  μ_ab = h v_ab·x_ab/(r² + 0.01h²),  ρ̄_ab = (ρ̄_a+ρ̄_b)/2.
    c̄ = c0: in the weakly compressible regime the local sound speed differs from c0 by
    O(ρ/ρ0 - 1) ~ 1%, and a constant saves a gather per pair."""
    mu = h * v_dot_x * f.inv_r2eta
    return jnp.where(v_dot_x < 0.0, 2.0 * (-alpha * c0 * mu + beta * mu * mu) * f.inv_rho_sum, 0.0)


def laminar_viscosity_coefficient(model, geom: PairGeometry, f: PairFactors, rho_bar_a, rho_bar_b, mu):
    """Π_ab^visc of eq. 7 written as a coefficient c_ab with Π term = Σ_b m_b c_ab v_ab:

    lo_shao (Lo & Shao 2002, the paper's ref. 15): c_ab = 4 (μ_a+μ_b) x_ab·∇W / ((ρ̄_a+ρ̄_b)² (r²+η²))
    morris  (Morris et al. 1997):                  c_ab = (μ_a+μ_b) x_ab·∇W / (ρ̄_a ρ̄_b (r²+η²))
    with μ_a = μ_b = μ, x_ab·∇_a W = r² F, η² = 0.01 h².
    """
    if model == "lo_shao":
        # one left-to-right product: this association measured 0.88× the fluid pair loop's time
        # of (8 μ) (r² F/(r²+η²)) ... (XLA then materialises fewer [R, K] intermediates)
        return 8.0 * mu * geom.r2 * geom.grad * f.inv_r2eta * f.inv_rho_sum * f.inv_rho_sum
    x_dot_grad = geom.r2 * geom.grad * f.inv_r2eta
    if model == "morris":
        return 2.0 * mu * x_dot_grad / (rho_bar_a[:, None] * rho_bar_b)
    raise ValueError(f"fluid.viscosity: unknown model {model!r}")
