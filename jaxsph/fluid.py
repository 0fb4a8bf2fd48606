"""Fluid SPH terms: continuity (eq. 6) and momentum (eq. 7) in locally averaged form.

Every term is written for the locally averaged density ρ̄ = ε ρ_f (eq. 4):
pressure comes from the EOS at the actual density ρ = ρ̄/ε, the pair sums
use m_b/ρ̄_b and P/ρ̄². Until DEM particles couple in, ε = 1 and the same code
is plain WCSPH.

Layout: rows ``a`` (a static slice of particles), a Dense neighbour index
``idx [R, K]`` padded with N, and every per-particle field gathered into its
own ``[R, K]`` array from a copy padded with one far-away ghost (so padded
slots give r ≫ 2h and W = ∇W = 0 without a mask). The ``*_terms`` helpers
return per-pair terms [R, K]; :func:`pair_sums` sums all of a block's terms over
b in one reduction (see there why).
"""
from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

GHOST_DISTANCE = 1.0e6  # [m] position of the padding ghost; any value ≫ the box works


def pad(field, value=0.0):
    """Append one ghost row to a per-particle field [N, ...] -> [N+1, ...]."""
    ghost = jnp.full((1,) + field.shape[1:], value, field.dtype)
    return jnp.concatenate([field, ghost], axis=0)


def take(column, idx):
    """``column[idx]`` for a padded per-particle column [N+1] and neighbour ids idx [R, K] in
    [0, N]: a gather that skips NumPy's negative-index wrap and the bounds clamp (four integer
    operations per pair and gather, ~6 % of the fluid pair loop); the ids are in range by
    construction (neighbour lists pad with N, the ghost row)."""
    dn = jax.lax.GatherDimensionNumbers(offset_dims=(), collapsed_slice_dims=(0,), start_index_map=(0,))
    return jax.lax.gather(column, idx[..., None], dn, slice_sizes=(1,),
                          mode=jax.lax.GatherScatterMode.PROMISE_IN_BOUNDS)


def pair_sums(terms):
    """Σ_b of each per-pair term: tuple of [R, K] -> tuple of [R], as ONE variadic reduction.

    Why: XLA:CPU fuses a reduction with the elementwise work that produces it, but with one
    ``jnp.sum`` per output every [R, K] intermediate shared by two sums (r², F, ρ_b, ...) is
    materialised and streamed through memory again (~15 arrays per block). One reduce with n
    outputs fuses the whole pair computation, gathers included, into one loop nest: the dam-break
    fluid right-hand side ran 0.69× the time of separate sums (20k fluid particles, 2-core CPU).
    """
    return _pair_sums(*terms)


@jax.custom_jvp
def _pair_sums(*terms):
    zeros = tuple(jnp.zeros((), t.dtype) for t in terms)
    return tuple(jax.lax.reduce(terms, zeros, lambda a, b: tuple(x + y for x, y in zip(a, b)), (1,)))


@_pair_sums.defjvp
def _pair_sums_jvp(primals, tangents):
    # The sum is linear: its tangent is the sum of the tangents. Written as plain sums because
    # JAX cannot transpose a variadic reduce (reverse mode through it fails on symbolic zeros).
    return _pair_sums(*primals), tuple(jnp.sum(t, axis=1) for t in tangents)


class PairGeometry(NamedTuple):
    """Per-pair geometry of rows a with neighbours b, each [R, K]."""

    dx: tuple  # x_a - x_b per dimension
    r2: jnp.ndarray  # |x_ab|²
    grad: jnp.ndarray  # F = (1/r) dW/dr  so that ∇_a W_ab = x_ab F


def _dot(a, b):
    """Σ_d a_d b_d of two per-dimension tuples, without a leading 0 + (which changes XLA's fusion choices)."""
    out = a[0] * b[0]
    for x, y in zip(a[1:], b[1:]):
        out = out + x * y
    return out


def pair_geometry(kernel, h, dim, pos_rows, pos_pad_cols, idx) -> PairGeometry:
    dx = tuple(pos_rows[:, d:d + 1] - take(pos_pad_cols[d], idx) for d in range(dim))
    r2 = _dot(dx, dx)
    return PairGeometry(dx, r2, kernel.grad_factor(r2, h, dim))


def relative_velocity(vel_rows, vel_pad_cols, idx, dim, wall_rows=False):
    """v_a - v_b per dimension; rows with v_a = 0 (walls) skip the row term."""
    if wall_rows:
        return tuple(-take(vel_pad_cols[d], idx) for d in range(dim))
    return tuple(vel_rows[:, d:d + 1] - take(vel_pad_cols[d], idx) for d in range(dim))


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
