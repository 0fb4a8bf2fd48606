"""SPH smoothing kernels W(r, h) and their gradient factor.

Every kernel here has compact support ``r < 2h`` (``q = r/h < 2``) and is
evaluated on squared distances, because the pair loops already hold ``r²``.
The gradient is returned as the *gradient factor*

    F(r) = (1/r) dW/dr      so that      ∇_a W_ab = x_ab F(r_ab),

which is finite at ``r -> 0`` for both kernels and avoids a division by ``r``
in the hot loop (and a NaN in its derivative).

Registry: :data:`KERNELS` maps a name to a :class:`Kernel`; the paper's cubic
spline (eq. 3) is the default, Wendland C2 the usual second choice.
"""
from __future__ import annotations

import math
from typing import Callable, NamedTuple

import jax.numpy as jnp

SUPPORT = 2.0  # kernel support radius in units of h, shared by the registry


class Kernel(NamedTuple):
    """A kernel: ``w(r2, h, dim)`` -> W [1/m^dim]; ``grad_factor(r2, h, dim)`` -> (1/r) dW/dr [1/m^(dim+2)]."""

    name: str
    w: Callable
    grad_factor: Callable
    normalisation: Callable  # (h, dim) -> a_d


def _cubic_norm(h, dim):
    # Monaghan & Lattanzio (1985) in the form of eq. 3 (2/3 - q² + q³/2):
    # a_d = 1/h (1D), 15/(7πh²) (2D, eq. 3), 3/(2πh³) (3D).
    if dim == 1:
        return 1.0 / h
    if dim == 2:
        return 15.0 / (7.0 * math.pi * h * h)
    if dim == 3:
        return 3.0 / (2.0 * math.pi * h ** 3)
    raise ValueError(f"dim must be 1, 2 or 3, got {dim}")


def cubic_spline_w(r2, h, dim=2):
    """Eq. 3: a_d (2/3 - q² + q³/2) for q < 1, a_d (2 - q)³/6 for 1 <= q < 2, 0 beyond."""
    q = jnp.sqrt(r2) / h
    inner = 2.0 / 3.0 - q * q + 0.5 * q ** 3
    outer = (2.0 - q) ** 3 / 6.0
    w = jnp.where(q < 1.0, inner, jnp.where(q < 2.0, outer, 0.0))
    return _cubic_norm(h, dim) * w


def cubic_spline_grad_factor(r2, h, dim=2):
    """(1/r) dW/dr of eq. 3: a_d/h² (-2 + 3q/2) for q < 1, -a_d (2-q)²/(2 h² q) for 1 <= q < 2."""
    q = jnp.sqrt(r2) * (1.0 / h)  # a multiply, not a division per pair
    inner = -2.0 + 1.5 * q
    # max(2 - q, 0) is the q >= 2 cut-off (value and derivative both 0 at q = 2, so the max's
    # split derivative there does not matter): one select fewer per pair than a nested where,
    # ~5 % of the fluid right-hand side. q >= 1 in the outer branch; the where keeps the unused
    # lane finite for q -> 0 (and, unlike maximum, gives the full derivative at q = 1 exactly).
    t = jnp.maximum(2.0 - q, 0.0)
    outer = -0.5 * t * t / jnp.where(q >= 1.0, q, 1.0)
    f = jnp.where(q < 1.0, inner, outer)
    return _cubic_norm(h, dim) / (h * h) * f


def _wendland_norm(h, dim):
    # Wendland C2 (Wendland 1995; Dehnen & Aly 2012 scaling to support 2h).
    if dim == 2:
        return 7.0 / (4.0 * math.pi * h * h)
    if dim == 3:
        return 21.0 / (16.0 * math.pi * h ** 3)
    raise ValueError(f"Wendland C2 is defined here for dim 2 or 3, got {dim}")


def wendland_c2_w(r2, h, dim=2):
    """a_d (1 - q/2)⁴ (2q + 1) for q < 2."""
    q = jnp.sqrt(r2) / h
    t = jnp.maximum(1.0 - 0.5 * q, 0.0)
    return _wendland_norm(h, dim) * t ** 4 * (2.0 * q + 1.0)


def wendland_c2_grad_factor(r2, h, dim=2):
    """(1/r) dW/dr = -5 a_d/h² (1 - q/2)³."""
    q = jnp.sqrt(r2) * (1.0 / h)
    t = jnp.maximum(1.0 - 0.5 * q, 0.0)
    return -5.0 * _wendland_norm(h, dim) / (h * h) * t ** 3


KERNELS = {
    "cubic_spline": Kernel("cubic_spline", cubic_spline_w, cubic_spline_grad_factor, _cubic_norm),
    "wendland_c2": Kernel("wendland_c2", wendland_c2_w, wendland_c2_grad_factor, _wendland_norm),
}


def get_kernel(name: str) -> Kernel:
    """Look a kernel up by name; unknown names raise a ValueError listing the valid ones."""
    try:
        return KERNELS[name]
    except KeyError:
        raise ValueError(f"kernel: unknown name {name!r}; valid: {sorted(KERNELS)}") from None
