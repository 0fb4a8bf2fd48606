"""Equations of state against hand-computed values.

Reading of the paper's eq. 8 used throughout (see jaxsph/eos.py and shared/reference/README.md):
compression η = ρ/ρ0 - 1 (the paper prints η = ρ/ρ0, which gives P(ρ0) ≠ 0), the energy term
(Γ0 + a η) ρ0 e (eq. 13 carries the ρ0, needed for units with e per unit mass), the S3 term with
η³ by default (the cited Grüneisen form; the paper prints η², selectable by s3_power=2), and the
linear form ρ0 c0² η + (Γ0 + a η) ρ0 e in tension (η < 0).
"""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxsph import eos
from jaxsph import params as P

# Table 1 of the paper, typed in here independently of jaxsph.params.
TABLE1 = dict(rho0=1000.0, c0=1480.0, gamma0=0.5, a=0.0, s1=2.56, s2=1.98, s3=1.23)
# Table 2 (OFHC copper), eq. 13: S_a = 1.5, Γ0 = 1.99, no S2/S3/a.
TABLE2 = dict(rho0=8960.0, c0=3940.0, gamma0=1.99, a=0.0, s1=1.5, s2=0.0, s3=0.0)


def mg_by_hand(rho, e, rho0, c0, gamma0, a, s1, s2, s3, k=3):
    """Eq. 8 with plain Python floats (reading stated in the module docstring)."""
    eta = rho / rho0 - 1.0
    energy = (gamma0 + a * eta) * rho0 * e
    if eta < 0:
        return rho0 * c0 * c0 * eta + energy
    num = rho0 * c0 * c0 * eta * (1.0 + (1.0 - gamma0 / 2.0) * eta - (a / 2.0) * eta * eta)
    den = 1.0 - (s1 - 1.0) * eta - s2 * eta * eta / (eta + 1.0) - s3 * eta ** k / (eta + 1.0) ** 2
    return num / (den * den) + energy


def _mg(rho, e, p, k=3):
    return float(eos.mie_gruneisen_pressure(jnp.asarray(rho, jnp.float64), jnp.asarray(e, jnp.float64), p, s3_power=k))


def test_paper_table1_set_matches_table():
    """jaxsph.params' "paper" water set is Table 1 of the paper, leaf by leaf."""
    p = P.water_mie_gruneisen("paper", "float64")
    for name, value in TABLE1.items():
        assert float(getattr(p, name)) == pytest.approx(value, rel=1e-15), name


@pytest.mark.parametrize("rho,e", [(1000.0, 0.0), (1010.0, 0.0), (1100.0, 0.0), (1200.0, 5.0e4),
                                   (1300.0, 0.0), (1300.0, 1.0e5), (1050.0, -2.0e4)])
def test_mie_gruneisen_eq8_hand_values(rho, e):
    """Eq. 8, Table 1 water, against mg_by_hand (plain floats) to 1e-12 relative."""
    p = P.water_mie_gruneisen("paper", "float64")
    ref = mg_by_hand(rho, e, **TABLE1)
    assert _mg(rho, e, p) == pytest.approx(ref, rel=1e-12, abs=1e-6)


def test_mie_gruneisen_hand_value_spot_check():
    """One value worked through by hand: ρ = 1100 (η = 0.1), e = 0, Table 1:
    num = 1000·1480²·0.1·(1 + 0.75·0.1) = 2.35468e8 Pa,
    den = 1 - 1.56·0.1 - 1.98·0.01/1.1 - 1.23·0.001/1.21 = 0.8249834710743802,
    P = num/den² = 3.45969...e8 Pa."""
    num = 1000.0 * 1480.0 ** 2 * 0.1 * 1.075
    den = 1.0 - 0.156 - 0.018 - 0.00123 / 1.21
    assert num == pytest.approx(2.35468e8, rel=1e-12)
    assert den == pytest.approx(0.8249834710743802, rel=1e-12)
    p = P.water_mie_gruneisen("paper", "float64")
    assert _mg(1100.0, 0.0, p) == pytest.approx(num / den ** 2, rel=1e-12)
    assert _mg(1100.0, 0.0, p) == pytest.approx(3.4597e8, rel=1e-4)


def test_s3_power_2_vs_3():
    """s3_power selects the η exponent of the S3 term: the difference between the two readings
    is the formula's (mg_by_hand with k = 2 and k = 3), and it is not negligible at η = 0.3."""
    p = P.water_mie_gruneisen("paper", "float64")
    for rho in (1100.0, 1300.0):
        p2, p3 = _mg(rho, 0.0, p, k=2), _mg(rho, 0.0, p, k=3)
        h2, h3 = mg_by_hand(rho, 0.0, **TABLE1, k=2), mg_by_hand(rho, 0.0, **TABLE1, k=3)
        assert p2 == pytest.approx(h2, rel=1e-12)
        assert p3 == pytest.approx(h3, rel=1e-12)
        assert (p2 - p3) == pytest.approx(h2 - h3, rel=1e-9)
        assert p2 > p3  # η² > η³ for 0 < η < 1 and S3 > 0: a smaller denominator
    assert (_mg(1300.0, 0.0, p, k=2) - _mg(1300.0, 0.0, p, k=3)) / _mg(1300.0, 0.0, p, k=3) > 0.05


@pytest.mark.parametrize("rho,e", [(950.0, 0.0), (990.0, 1.0e5), (999.0, -3.0e4)])
def test_tension_branch_linear(rho, e):
    """η < 0: P = ρ0 c0² η + (Γ0 + a η) ρ0 e, the usual linear tension form."""
    p = P.water_mie_gruneisen("paper", "float64")
    eta = rho / 1000.0 - 1.0
    ref = 1000.0 * 1480.0 ** 2 * eta + 0.5 * 1000.0 * e
    assert _mg(rho, e, p) == pytest.approx(ref, rel=1e-12)


def _all_eos_at_rest():
    f64 = "float64"
    return {
        "tait": (eos.tait_pressure, P.eos_params("tait", rho0=1000.0, c0=20.0, dtype=f64), 1000.0),
        "linear": (eos.linear_pressure, P.eos_params("linear", rho0=1000.0, c0=20.0, dtype=f64), 1000.0),
        "mg_paper": (eos.mie_gruneisen_pressure, P.water_mie_gruneisen("paper", f64), 1000.0),
        "mg_lsdyna": (eos.mie_gruneisen_pressure, P.water_mie_gruneisen("lsdyna", f64), 1000.0),
        "copper": (eos.mie_gruneisen_pressure, P.copper_mie_gruneisen(f64), 8960.0),
    }


@pytest.mark.parametrize("which", ["tait", "linear", "mg_paper", "mg_lsdyna", "copper"])
def test_zero_pressure_at_rest(which):
    """A material at rest (ρ = ρ0, e = 0) carries no pressure (eq. 13 and eq. 8 with η = ρ/ρ0 - 1)."""
    fn, prm, rho0 = _all_eos_at_rest()[which]
    assert float(fn(jnp.asarray(rho0), jnp.asarray(0.0), prm)) == pytest.approx(0.0, abs=1e-9)


@pytest.mark.parametrize("which,lo,hi", [("mg_paper", 950.0, 1300.0), ("mg_lsdyna", 950.0, 1300.0),
                                         ("copper", 8500.0, 10500.0)])
def test_monotone_over_jet_range(which, lo, hi):
    """P(ρ) strictly increasing (positive squared sound speed dP/dρ) over the densities of the
    water jet (950–1300 kg/m³) and the copper target (8500–10500 kg/m³), across η = 0."""
    fn, prm, _ = _all_eos_at_rest()[which]
    rho = jnp.linspace(lo, hi, 2001)
    pres = np.asarray(jax.jit(fn)(rho, 0.0, prm))
    assert np.all(np.diff(pres) > 0)
    dpdr = np.asarray(jax.jit(jax.vmap(jax.grad(lambda r: fn(r, 0.0, prm))))(rho))
    assert np.all(dpdr > 0)


def test_copper_eq13_hand_value():
    """Eq. 13 (S2 = S3 = a = 0): P = ρ0 c0² η (1 + (1 - Γ0/2) η)/(1 - (S_a - 1) η)² + ρ0 Γ0 e, Table 2."""
    p = P.copper_mie_gruneisen("float64")
    for rho, e in [(9500.0, 0.0), (10000.0, 2.0e4)]:
        eta = rho / 8960.0 - 1.0
        ref = 8960.0 * 3940.0 ** 2 * eta * (1 + (1 - 0.995) * eta) / (1 - 0.5 * eta) ** 2 + 8960.0 * 1.99 * e
        assert _mg(rho, e, p) == pytest.approx(ref, rel=1e-12)
        assert _mg(rho, e, p) == pytest.approx(mg_by_hand(rho, e, **TABLE2), rel=1e-12)


def test_tait_hand_values():
    """Tait (Batchelor 1967 / Monaghan 1994): P = B((ρ/ρ0)^γ - 1), B = ρ0 c0²/γ.
    ρ0 = 1000, c0 = 20, γ = 7 at ρ = 1010: B = 4e5/7, 1.01^7 - 1 = 0.0721353521 -> P = 4122.02 Pa; ρ = 990 in tension."""
    prm = P.eos_params("tait", rho0=1000.0, c0=20.0, gamma=7.0, dtype="float64")
    b = 1000.0 * 400.0 / 7.0
    assert float(eos.tait_pressure(jnp.asarray(1010.0), 0.0, prm)) == pytest.approx(b * (1.01 ** 7 - 1), rel=1e-13)
    assert float(eos.tait_pressure(jnp.asarray(1010.0), 0.0, prm)) == pytest.approx(4122.02, rel=1e-5)
    assert float(eos.tait_pressure(jnp.asarray(990.0), 0.0, prm)) == pytest.approx(b * (0.99 ** 7 - 1), rel=1e-13)


def test_tait_float32_near_rest_density():
    """In float32 near ρ0, where P is small: at ρ = ρ0 (1 ± 1e-4 ... 1e-2) the pressure is within
    3e-6 relative of the float64 formula B((ρ/ρ0)^γ - 1) (evaluated here with numpy's float64
    power). Written as B expm1(γ log1p((ρ - ρ0)/ρ0)) it is off by 2.3e-7; (ρ/ρ0)^γ - 1 in float32
    rounds ρ/ρ0 and cancels, and was off by up to 8.6e-4."""
    prm = P.eos_params("tait", rho0=1000.0, c0=20.0, gamma=7.0, dtype="float32")
    eps = np.array([1e-4, 3e-4, 1e-3, 3e-3, 1e-2, -1e-4, -1e-3, -1e-2])
    rho32 = np.float32(1000.0) * (np.float32(1.0) + eps.astype(np.float32))
    got = np.asarray(eos.tait_pressure(jnp.asarray(rho32), 0.0, prm), np.float64)
    ref = (1000.0 * 400.0 / 7.0) * ((rho32.astype(np.float64) / 1000.0) ** 7 - 1.0)
    np.testing.assert_allclose(got, ref, rtol=3e-6)


def test_linear_hand_values():
    """Linear low-Mach EOS: P = c0² (ρ - ρ0); c0 = 20: ρ = 1010 -> 4000 Pa, ρ = 995 -> -2000 Pa."""
    prm = P.eos_params("linear", rho0=1000.0, c0=20.0, dtype="float64")
    assert float(eos.linear_pressure(jnp.asarray(1010.0), 0.0, prm)) == pytest.approx(4000.0, rel=1e-13)
    assert float(eos.linear_pressure(jnp.asarray(995.0), 0.0, prm)) == pytest.approx(-2000.0, rel=1e-13)


@pytest.mark.parametrize("which", ["mg_paper", "mg_lsdyna", "copper"])
def test_no_nan_in_value_or_gradient(which):
    """Value and jax.grad (w.r.t. ρ, e and every EOS parameter) are finite at η < 0 and η = 0,
    where the compression branch's denominator would otherwise be evaluated in tension."""
    fn, prm, rho0 = _all_eos_at_rest()[which]
    for rho in (0.5 * rho0, 0.95 * rho0, rho0):
        for e in (0.0, 1.0e4):
            val = fn(jnp.asarray(rho), jnp.asarray(e), prm)
            g = jax.grad(fn, argnums=(0, 1, 2))(jnp.asarray(rho), jnp.asarray(e), prm)
            assert np.isfinite(float(val))
            assert all(np.isfinite(np.asarray(x)).all() for x in jax.tree_util.tree_leaves(g))
    # In tension the derivative is the linear branch's: dP/dρ = c0² + a e (a = 0 here).
    g = jax.grad(fn)(jnp.asarray(0.95 * rho0), jnp.asarray(0.0), prm)
    assert float(g) == pytest.approx(float(prm.c0) ** 2, rel=1e-12)


@pytest.mark.parametrize("which", ["mg_paper", "copper"])
def test_sound_speed_at_rest_autodiff(which):
    """Both branches of eq. 8 have slope dP/dρ = c0² at η = 0 (d/dη of ρ0c0²η(1+…)/den² is ρ0c0²
    there), so P is C1 at rest and jax.grad must give c0² — as the one-sided values just above and
    below ρ0 do."""
    fn, prm, rho0 = _all_eos_at_rest()[which]
    c2 = float(prm.c0) ** 2
    g = lambda r: float(jax.grad(fn)(jnp.asarray(r), jnp.asarray(0.0), prm))  # noqa: E731
    assert g(rho0 * (1 + 1e-12)) == pytest.approx(c2, rel=1e-6)
    assert g(rho0 * (1 - 1e-12)) == pytest.approx(c2, rel=1e-6)
    assert g(rho0) == pytest.approx(c2, rel=1e-6)
