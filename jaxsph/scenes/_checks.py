"""Input checks of the scene builders and run plans: a bad value is a ValueError that names the
key, the value and the bound (``"rho_p = -1250.0: must be a finite number > 0 (disk density,
kg/m^3)"``), raised before anything is built, never a NaN later or another exception type.

Each scene declares a rule for every key of its ``DEFAULTS`` (:func:`check`); the rules are
strings:

    "> 0", ">= 0"              finite real number with that bound
    "finite"                   any finite real number
    "[0, 1)", "(0, 1]", ...    finite real number in the interval
    "int >= 1", "int >= 0"     integer (an integral float such as 3.0 is accepted)
    "bool"                     True/False (or 0/1)
    "dt"                       None (the builder picks the stable Δt) or a finite number > 0
    "h_factor"                 finite number >= MIN_H_FACTOR (see there)
    "dtype"                    "float32", or "float64" with jax_enable_x64 on (:func:`check_dtype`)
    "choice"                   checked by the config models (FluidModel, ...) or the builder
    "dem"                      a DEM contact constant: dem.check_params checks params.dem (from
                               the builder's stable_dt / check_dt)
"""
from __future__ import annotations

import math
import numbers

import numpy as np

# Smallest h/dx the builders accept (cubic-spline kernel, support 2h). Measured on the square
# lattice of spacing dx the scenes start from (infinite lattice, one particle's sums):
#
#   h/dx                      0.5    0.6    0.7    0.75   0.8    0.9    1.0    1.25   1.5
#   neighbours with W > 0     0      4      4      8      8      8      8      20     24
#   Σ_b W_ab dx²  (Shepard)   1.819  1.310  1.101  1.049  1.019  1.000  1.001  0.999  1.003
#   −Σ_b x_ab ∂_x W_ab dx²    0      0.351  0.649  0.749  0.851  0.982  1.013  1.001  1.007
#
# The summation density (first sum) and the pressure gradient (second sum: 1 for a consistent
# gradient) are off by 2–82 % and 15–100 % at and below h/dx = 0.8 and by 2 % at 0.9; from h/dx = 1 on both
# are within 1.3 %. Below 0.5 a particle has no neighbour at all (2h < dx): `jaxsph run
# hydrostatic --set h_factor=0.3` collapsed. h/dx >= 1 is also the usual lower end with this
# kernel (1 <= h/dx <= 2); every scene's default is 1.25–1.5.
MIN_H_FACTOR = 1.0

DTYPE_HINT = ("jax_enable_x64 is off, so jax would store float32 arrays; switch it on before building: "
              "jax.config.update('jax_enable_x64', True)")


def _real(v) -> bool:
    return isinstance(v, numbers.Real) and not isinstance(v, (bool, np.bool_))


def _fmt(v) -> str:
    if isinstance(v, np.generic):
        v = v.item()
    return repr(v)


def fail(name, value, rule, what=""):
    raise ValueError(f"{name} = {_fmt(value)}: must be {rule}" + (f" ({what})" if what else ""))


def positive(name, v, what=""):
    if not (_real(v) and math.isfinite(v) and v > 0):
        fail(name, v, "a finite number > 0", what)
    return v


def nonnegative(name, v, what=""):
    if not (_real(v) and math.isfinite(v) and v >= 0):
        fail(name, v, "a finite number >= 0", what)
    return v


def finite(name, v, what=""):
    if not (_real(v) and math.isfinite(v)):
        fail(name, v, "a finite number", what)
    return v


def at_least(name, v, lo, what="", lo_text=None):
    """Finite and >= ``lo``; ``lo_text`` says what the bound is (e.g. "dx = 0.02")."""
    if not (_real(v) and math.isfinite(v) and v >= lo):
        fail(name, v, f"a finite number >= {lo_text or _fmt(lo)}", what)
    return v


def interval(name, v, lo, hi, lo_closed=True, hi_closed=True, what=""):
    ok = _real(v) and math.isfinite(v) and (v >= lo if lo_closed else v > lo) and (v <= hi if hi_closed else v < hi)
    if not ok:
        fail(name, v, f"in {'[' if lo_closed else '('}{_fmt(lo)}, {_fmt(hi)}{']' if hi_closed else ')'}", what)
    return v


def integer(name, v, lo, what=""):
    """An integer >= lo (an integral float is accepted and returned as int)."""
    if _real(v) and not isinstance(v, numbers.Integral) and math.isfinite(v) and float(v).is_integer():
        v = int(v)
    if not (isinstance(v, numbers.Integral) and not isinstance(v, (bool, np.bool_)) and v >= lo):
        fail(name, v, f"an integer >= {lo}", what)
    return int(v)


def boolean(name, v, what=""):
    if not (isinstance(v, (bool, np.bool_)) or (isinstance(v, numbers.Integral) and v in (0, 1))):
        fail(name, v, "True or False", what)
    return bool(v)


def h_factor(name, v, what="h = h_factor dx"):
    return at_least(name, v, MIN_H_FACTOR, what=f"{what}; below h/dx = {MIN_H_FACTOR} the cubic spline's kernel "
                    "and gradient sums on the particle lattice lose consistency (15 % off at 0.8, no neighbour "
                    "at all from 0.5 down)")


def dt(name, v, what="time step [s]; None: the builder's stable value"):
    if v is None:
        return v
    return positive(name, v, what)


def check_dtype(dtype, name="dtype"):
    """``dtype`` must be "float32" or "float64", and "float64" needs jax_enable_x64 on: with it off
    jax stores float32 whatever the metadata says."""
    if dtype not in ("float32", "float64"):
        raise ValueError(f"{name} = {dtype!r}: must be 'float32' or 'float64'")
    if dtype == "float64" and not x64_enabled():
        raise ValueError(f"{name} = 'float64': {DTYPE_HINT}")
    return dtype


def x64_enabled() -> bool:
    import jax

    return bool(jax.config.jax_enable_x64)


def _rule(name, v, rule, what):
    if rule == "> 0":
        return positive(name, v, what)
    if rule == ">= 0":
        return nonnegative(name, v, what)
    if rule == "finite":
        return finite(name, v, what)
    if rule.startswith("int >= "):
        return integer(name, v, int(rule[len("int >= "):]), what)
    if rule == "bool":
        return boolean(name, v, what)
    if rule == "dt":
        return dt(name, v, what or "time step [s]; None: the builder's stable value")
    if rule == "h_factor":
        return h_factor(name, v, what or "h = h_factor dx")
    if rule == "dtype":
        return check_dtype(v, name)
    if rule in ("choice", "dem"):
        return v
    if rule[0] in "[(" and rule[-1] in "])":
        lo, hi = (float(s) for s in rule[1:-1].split(","))
        return interval(name, v, lo, hi, rule[0] == "[", rule[-1] == "]", what)
    raise AssertionError(f"unknown rule {rule!r}")


def check(scene, values: dict, rules: dict) -> dict:
    """Checks every key of ``values`` against ``rules`` (key -> (rule, what)); returns the values
    (integers normalised to int). A key without a rule is a bug of the scene (AssertionError)."""
    missing = set(values) - set(rules)
    assert not missing, f"{scene}: keys without an input rule: {sorted(missing)}"
    return {k: _rule(k, v, *rules[k]) for k, v in values.items()}


# ---- shared rule sets ----------------------------------------------------------------------

FLUID_RULES = dict(
    h_factor=("h_factor", "h = h_factor dx"),
    mu=(">= 0", "dynamic viscosity [Pa s]"),
    alpha=(">= 0", "artificial viscosity α"),
    beta=(">= 0", "artificial viscosity β"),
    delta=(">= 0", "density-diffusion coefficient δ"),
    eos=("choice", ""), density_diffusion=("choice", ""), negative_pressure=("choice", ""),
    viscosity=("choice", ""),
    layers=("int >= 1", "dummy-wall layers"),
    dtype=("dtype", ""), dt=("dt", ""),
)

SOLID_RULES = dict(
    h_factor=("h_factor", "h = h_factor dx"),
    alpha=(">= 0", "artificial viscosity α"),
    beta=(">= 0", "artificial viscosity β"),
    as_epsilon=(">= 0", "artificial-stress coefficient ε"),
    artificial_stress=("bool", ""), gradient_correction=("bool", ""),
    dtype=("dtype", ""), dt=("dt", ""),
    safety=("(0, 1]", "fraction of the tightest stability bound the default Δt takes"),
)


def plan_time(name, v, what="end time of the run [s]"):
    """A run plan's duration / frame interval: finite and > 0."""
    return positive(name, v, what)


def plan_frames(name, v, what="number of output frames"):
    return integer(name, v, 1, what)


def plan_dt(params) -> float:
    """float(params.dt), which a run plan divides by: finite and > 0."""
    dt = float(params.dt)
    if not (math.isfinite(dt) and dt > 0):
        raise ValueError(f"params.dt = {dt!r}: must be a finite number > 0")
    return dt


def finish(cfg, params, state, dt=None, safety=None):
    """params with Δt = ``dt`` (None: ``safety`` × the tightest stability bound, stability.stable_dt;
    safety None: its default), after checking the state and the Δt. Every scene builder ends here."""
    import jax.numpy as jnp

    from .. import stability

    stability.check_state(cfg, state)
    if dt is None:
        dt = stability.stable_dt(cfg, params, safety=stability.DEFAULT_SAFETY if safety is None else safety,
                                 state=state)
    params = params._replace(dt=jnp.asarray(float(dt), cfg.dtype))
    stability.check_dt(cfg, params, state=state)
    return params
