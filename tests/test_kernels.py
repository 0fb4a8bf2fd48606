"""SPH kernels: normalisation, support, gradient factor, values against eq. 3 of the paper."""
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxsph import kernels

NAMES = ["cubic_spline", "wendland_c2"]
H = 0.3  # any smoothing length; chosen != 1 so a missing 1/h^d in the normalisation shows


def _lattice_r2(h, dim, per_h):
    """Squared distances of a cubic lattice of spacing h/per_h covering the support [-2h, 2h]^dim."""
    s = h / per_h
    ax = np.arange(-2 * per_h, 2 * per_h + 1) * s
    grid = np.meshgrid(*([ax] * dim), indexing="ij")
    return jnp.asarray(sum(x * x for x in grid)), s


@pytest.mark.parametrize("name", NAMES)
def test_normalisation_2d(name):
    """∫ W dA = 1 (definition of a normalised kernel), as a lattice sum Σ W(r) ds² at spacing h/20.
    For a smooth compactly supported W the lattice sum converges far faster than 1e-4."""
    k = kernels.get_kernel(name)
    r2, s = _lattice_r2(H, 2, 20)
    integral = float(jnp.sum(k.w(r2, H, 2)) * s ** 2)
    assert integral == pytest.approx(1.0, abs=1e-4)


@pytest.mark.parametrize("name", NAMES)
def test_normalisation_3d(name):
    """∫ W dV = 1 in 3D (a_3 = 3/(2πh³) for the cubic spline), lattice sum at spacing h/10."""
    k = kernels.get_kernel(name)
    r2, s = _lattice_r2(H, 3, 10)
    integral = float(jnp.sum(k.w(r2, H, 3)) * s ** 3)
    assert integral == pytest.approx(1.0, abs=1e-3)


@pytest.mark.parametrize("name", NAMES)
def test_gradient_is_antisymmetric_and_matches_autodiff(name):
    """∇_a W_ab = x_ab F(r_ab) (F = (1/r) dW/dr) is the gradient of W(|x_a - x_b|) w.r.t. x_a
    (chain rule), and ∇_a W_ab = -∇_a W_ba (W depends on |x_ab| only), the property that makes the
    pair forces of eq. 7 cancel in pairs."""
    k = kernels.get_kernel(name)
    rng = np.random.default_rng(1)
    xa = jnp.asarray(rng.uniform(0, H, (20, 2)))
    xb = xa + jnp.asarray(rng.uniform(-1.2 * H, 1.2 * H, (20, 2)))
    xab, xba = xa - xb, xb - xa
    grad_ab = xab * k.grad_factor(jnp.sum(xab ** 2, 1), H, 2)[:, None]
    grad_ba = xba * k.grad_factor(jnp.sum(xba ** 2, 1), H, 2)[:, None]
    np.testing.assert_allclose(np.asarray(grad_ab), -np.asarray(grad_ba), rtol=0, atol=1e-14)
    # autodiff of W(|x_a - x_b|²) w.r.t. x_a, pair by pair
    auto = jax.jit(jax.vmap(jax.grad(lambda a, b: k.w(jnp.sum((a - b) ** 2), H, 2))))(xa, xb)
    scale = float(jnp.max(jnp.abs(auto)))
    np.testing.assert_allclose(np.asarray(grad_ab), np.asarray(auto), rtol=1e-10, atol=1e-12 * scale)


@pytest.mark.parametrize("name", NAMES)
@pytest.mark.parametrize("dim", [2, 3])
def test_compact_support(name, dim):
    """Support r < 2h (both kernels, kernels.SUPPORT): W = ∇W = 0 at r = 2h and beyond,
    W > 0 and F < 0 just inside."""
    k = kernels.get_kernel(name)
    outside = jnp.asarray([2.0, 2.0 + 1e-9, 2.5, 10.0]) * H
    inside = jnp.asarray([2.0 * (1 - 1e-3), 1.5, 0.5]) * H
    np.testing.assert_array_equal(np.asarray(k.w(outside ** 2, H, dim)), 0.0)
    np.testing.assert_array_equal(np.asarray(k.grad_factor(outside ** 2, H, dim)), 0.0)
    assert np.all(np.asarray(k.w(inside ** 2, H, dim)) > 0)
    assert np.all(np.asarray(k.grad_factor(inside ** 2, H, dim)) < 0)


@pytest.mark.parametrize("name", NAMES)
@pytest.mark.parametrize("dim", [2, 3])
def test_grad_factor_is_derivative(name, dim):
    """grad_factor(r²) = (1/r) dW/dr, against a float64 central difference of W in r
    (step 1e-6 h: truncation ~1e-12, round-off ~1e-10 relative), q in [0.05, 1.95], including q = 1."""
    k = kernels.get_kernel(name)
    q = np.concatenate([np.linspace(0.05, 1.95, 39), [1.0]])
    r = q * H
    d = 1e-6 * H
    dwdr = (np.asarray(k.w(jnp.asarray((r + d) ** 2), H, dim)) - np.asarray(k.w(jnp.asarray((r - d) ** 2), H, dim))) / (2 * d)
    np.testing.assert_allclose(np.asarray(k.grad_factor(jnp.asarray(r * r), H, dim)), dwdr / r, rtol=1e-6)


def test_cubic_spline_values_eq3():
    """Eq. 3 of the paper, written out here: W = a_d (2/3 - q² + q³/2) (q < 1), a_d (2 - q)³/6
    (1 <= q < 2), a_d = 15/(7πh²) in 2D; so W(0) = a_d 2/3 = 10/(7πh²). 3D: a_d = 3/(2πh³)."""
    k = kernels.get_kernel("cubic_spline")
    a2 = 15.0 / (7.0 * math.pi * H * H)
    assert float(k.w(jnp.asarray(0.0), H, 2)) == pytest.approx(a2 * 2.0 / 3.0, rel=1e-14)
    assert float(k.w(jnp.asarray(0.0), H, 2)) == pytest.approx(10.0 / (7.0 * math.pi * H * H), rel=1e-14)
    assert float(k.normalisation(H, 2)) == pytest.approx(a2, rel=1e-14)
    assert float(k.normalisation(H, 3)) == pytest.approx(3.0 / (2.0 * math.pi * H ** 3), rel=1e-14)
    for q, ref in [(0.5, 2.0 / 3.0 - 0.25 + 0.0625), (1.0, 1.0 / 6.0), (1.5, 0.125 / 6.0)]:
        assert float(k.w(jnp.asarray((q * H) ** 2), H, 2)) == pytest.approx(a2 * ref, rel=1e-13)


def test_wendland_value_at_origin():
    """Wendland C2 with support 2h (Dehnen & Aly 2012): W(0) = a_d = 7/(4πh²) in 2D, 21/(16πh³) in 3D."""
    k = kernels.get_kernel("wendland_c2")
    assert float(k.w(jnp.asarray(0.0), H, 2)) == pytest.approx(7.0 / (4.0 * math.pi * H * H), rel=1e-14)
    assert float(k.w(jnp.asarray(0.0), H, 3)) == pytest.approx(21.0 / (16.0 * math.pi * H ** 3), rel=1e-14)


def test_unknown_kernel_name():
    """An unknown name raises a ValueError that names the field and lists the valid kernels."""
    with pytest.raises(ValueError) as exc:
        kernels.get_kernel("gaussian")
    msg = str(exc.value)
    assert "gaussian" in msg and "cubic_spline" in msg and "wendland_c2" in msg


def test_grad_factor_autodiff_at_q1():
    """F = (1/r) dW/dr of the cubic spline is C1 at q = 1 (both branches have dF/dq = 1.5 a_d/h²,
    from eq. 3), so jax.grad of F must equal the central difference there, as it does elsewhere."""
    k = kernels.get_kernel("cubic_spline")
    f = lambda r: k.grad_factor(r * r, H, 2)  # noqa: E731
    r, d = H, 1e-7 * H
    fd = (float(f(r + d)) - float(f(r - d))) / (2 * d)
    analytic = 1.5 * k.normalisation(H, 2) / H ** 3  # dF/dr = (dF/dq)/h
    assert fd == pytest.approx(analytic, rel=1e-6)  # the reference itself
    assert float(jax.grad(f)(r)) == pytest.approx(analytic, rel=1e-6)
