"""Traced physical parameters: pytrees whose leaves are all arrays.

Every physical number a user may differentiate or vmap over lives here, never
in a closure or in :class:`~jaxsph.config.SceneConfig`. Params are
``NamedTuple`` trees so ``jax.grad``, ``jax.vmap`` and optax act on them with
no filtering, and a leaf is addressed by its dotted path (``"fluid.mu"``,
``"fluid.eos.c0"``), see :func:`flatten` and :func:`replace`.
"""
from __future__ import annotations

import math
from typing import NamedTuple, Optional

import jax
import jax.numpy as jnp
import numpy as np

from .eos import LinearParams, MieGruneisenParams, TaitParams


class FluidParams(NamedTuple):
    """Fluid constants (eqs. 6–8). ``eos`` holds the EOS's own parameter tuple."""

    eos: NamedTuple  # TaitParams | LinearParams | MieGruneisenParams
    mu: jnp.ndarray  # dynamic viscosity μ_f [Pa s]
    alpha: jnp.ndarray  # Monaghan artificial viscosity α [-]
    beta: jnp.ndarray  # Monaghan artificial viscosity β [-]
    delta: jnp.ndarray  # density-diffusion coefficient δ [-] (used only when the scene declares it)


class DemParams(NamedTuple):
    """Contact constants of the DEM (eqs. 16–22), shared by disk–disk and disk–line-wall contacts.

    k_n, k_t    normal / tangential spring stiffness [N/m per unit depth in 2D]
    d_n         normal dashpot [N s/m] (used when DemModel.damping == "coefficient")
    restitution normal restitution coefficient e in (0, 1] (used when damping == "restitution"): the
                rebound / approach normal speed the contact realises, for the clipped law too
                (dem.clipped_damping_ratio); the tangential dashpot then has the same damping ratio
    d_t         tangential dashpot [N s/m] (used when damping == "coefficient"; must be 0 otherwise)
    friction    Coulomb friction coefficient μ [-] (eq. 21)
    penetration penetration index χ in [0, 1) of the solid–abrasive contact (eq. 23; 0: none allowed)
    density     material density ρ_p of the disks [kg/m³], scalar or per disk [M], or None.
                When set, the step takes each disk's mass and moment of inertia from it,
                m = ρ_p π R², I = ½ m R² (per unit depth, R = state.dem.radius), so ``jax.grad``
                and ``calibrate(names=("dem.density",))`` reach the abrasive's mass like any other
                physical number; state.dem.mass / inertia are then the build's copies, for output
                (:func:`jaxsph.dem.body_mass` gives the ones the step uses). None: the step uses
                state.dem.mass and state.dem.inertia as stored (hand-built states of mixed disks).
    """

    k_n: jnp.ndarray
    d_n: jnp.ndarray
    restitution: jnp.ndarray
    k_t: jnp.ndarray
    d_t: jnp.ndarray
    friction: jnp.ndarray
    penetration: jnp.ndarray = 0.0
    density: Optional[jnp.ndarray] = None


class RigidParams(NamedTuple):
    """Solid contact of the rigid SPH bodies (Type 2 abrasive, eq. 23).

    penetration penetration index χ in [0, 1) (0: no penetration allowed)
    friction    μ of the tangential cap |F^t| <= μ |F^n| (used when RigidModel.solid_friction_cap)
    """

    penetration: jnp.ndarray
    friction: jnp.ndarray


def rigid_params(penetration=0.0, friction=0.3, dtype="float32") -> RigidParams:
    if not 0.0 <= float(penetration) < 1.0:
        raise ValueError(f"penetration = {penetration}: must be in [0, 1)")
    if not float(friction) >= 0.0:
        raise ValueError(f"friction = {friction}: must be >= 0")
    return RigidParams(jnp.asarray(penetration, dtype), jnp.asarray(friction, dtype))


class CouplingParams(NamedTuple):
    """Drag-law constants (eqs. 27–28). ρ_f and μ_f are the fluid's (params.fluid).

    cd          C_d of the "constant" drag law [-]
    cd_a, cd_b  Dallavalle constants, C_d = (cd_a + cd_b/sqrt(Re))² (0.63, 4.8)
    """

    cd: jnp.ndarray
    cd_a: jnp.ndarray
    cd_b: jnp.ndarray


class SolidParams(NamedTuple):
    """Constants of the SPH solid (eqs. 9–13).

    eos            LinearParams (ρ0, c0 with c0² = K/ρ0) or MieGruneisenParams (eq. 13, Table 2)
    shear_modulus  G [Pa] (eq. 11)
    alpha, beta    Monaghan artificial viscosity of eq. 10 [-]
    as_epsilon     artificial-stress coefficient ε of Gray et al. (2001) [-] (0.3 for solids)
    johnson_cook   :class:`jaxsph.solid.JohnsonCookParams` (eq. 12) or None for an elastic solid
    """

    eos: NamedTuple
    shear_modulus: jnp.ndarray
    alpha: jnp.ndarray
    beta: jnp.ndarray
    as_epsilon: jnp.ndarray
    johnson_cook: Optional[NamedTuple] = None


class InletParams(NamedTuple):
    """The jet's inflow (``config.InletModel``): buffer slots move at ``speed`` along the inlet's
    direction with density ρ0 of the fluid EOS (P = 0)."""

    speed: jnp.ndarray  # jet speed V [m/s]


class Params(NamedTuple):
    fluid: Optional[FluidParams]
    gravity: jnp.ndarray  # [dim] body acceleration [m/s²]
    dt: jnp.ndarray  # time step [s]
    dem: Optional[DemParams] = None
    coupling: Optional[CouplingParams] = None
    solid: Optional[SolidParams] = None
    rigid: Optional[RigidParams] = None
    inlet: Optional[InletParams] = None


# ---- material sets -----------------------------------------------------------

# Water, Mie–Grüneisen (eq. 8). "paper": Table 1 of the paper. "lsdyna": the set widely used in
# LS-DYNA material libraries (C=1480, S1=2.56, S2=-1.986, S3=0.2268, Γ0=0.4934; secondary
# sources, see shared/reference/README.md).
WATER_MIE_GRUNEISEN = {
    "paper": dict(rho0=1000.0, c0=1480.0, gamma0=0.5, a=0.0, s1=2.56, s2=1.98, s3=1.23),
    "lsdyna": dict(rho0=1000.0, c0=1480.0, gamma0=0.4934, a=0.0, s1=2.56, s2=-1.986, s3=0.2268),
}

# OFHC copper, Mie–Grüneisen (eq. 13, Table 2): S_a -> s1, no S2/S3/a.
COPPER_MIE_GRUNEISEN = dict(rho0=8960.0, c0=3940.0, gamma0=1.99, a=0.0, s1=1.5, s2=0.0, s3=0.0)


def _arr(x, dtype):
    return jnp.asarray(x, dtype=dtype)


def water_mie_gruneisen(set: str = "paper", dtype="float32") -> MieGruneisenParams:
    if set not in WATER_MIE_GRUNEISEN:
        raise ValueError(f"set: unknown water Mie–Grüneisen set {set!r}; valid: {sorted(WATER_MIE_GRUNEISEN)}")
    return MieGruneisenParams(**{k: _arr(v, dtype) for k, v in WATER_MIE_GRUNEISEN[set].items()})


def copper_mie_gruneisen(dtype="float32") -> MieGruneisenParams:
    return MieGruneisenParams(**{k: _arr(v, dtype) for k, v in COPPER_MIE_GRUNEISEN.items()})


def eos_params(name: str, *, rho0=1000.0, c0=1480.0, gamma=7.0, set="paper", dtype="float32"):
    """EOS parameters by EOS name; c0 is the (possibly artificial) sound speed."""
    if name == "tait":
        return TaitParams(_arr(rho0, dtype), _arr(c0, dtype), _arr(gamma, dtype))
    if name == "linear":
        return LinearParams(_arr(rho0, dtype), _arr(c0, dtype))
    if name == "mie_gruneisen":
        return water_mie_gruneisen(set, dtype)
    raise ValueError(f"eos: unknown name {name!r}; valid: ['linear', 'mie_gruneisen', 'tait']")


def fluid_params(eos, *, mu=1.0e-3, alpha=0.01, beta=0.0, delta=0.1, dtype="float32") -> FluidParams:
    return FluidParams(eos, _arr(mu, dtype), _arr(alpha, dtype), _arr(beta, dtype), _arr(delta, dtype))


def value_text(x) -> str:
    """A parameter leaf as its own dtype prints it (float32 0.1 as "0.1", not 0.10000000149...)."""
    return str(np.asarray(x)[()])


def check_fluid_params(fp, eos_name=None, where="params.fluid") -> None:
    """ValueError naming the fluid parameter, its value and its bound (host side): the EOS's ρ0 and
    c0 > 0 (:func:`jaxsph.eos.check_params`), μ, α, β, δ finite and >= 0. Called by
    ``stability.stability_bounds`` (so by every builder's stable_dt / check_dt and by ``run``)."""
    from .eos import EOS, check_params as check_eos

    if fp is None:
        raise ValueError(f"{where}: a scene with fluid or wall particles needs FluidParams (jaxsph.params.fluid_params)")
    if eos_name is not None and not isinstance(fp.eos, EOS[eos_name].params_type):
        raise ValueError(f"{where}.eos: a {type(fp.eos).__name__}, but the scene declares eos = {eos_name!r} "
                         f"({EOS[eos_name].params_type.__name__})")
    check_eos(fp.eos, f"{where}.eos")
    for name, what in (("mu", "dynamic viscosity [Pa s]"), ("alpha", "artificial viscosity"),
                       ("beta", "artificial viscosity"), ("delta", "density-diffusion coefficient")):
        v = float(getattr(fp, name))
        if not (math.isfinite(v) and v >= 0.0):
            raise ValueError(f"{where}.{name} = {value_text(getattr(fp, name))}: must be a finite number >= 0 ({what})")


def check_coupling_params(cp, fp=None, where="params.coupling") -> None:
    """ValueError naming the drag-law constant (C_d, Dallavalle a and b: finite and >= 0) or, with
    the fluid's ``fp``, μ_f = 0 (the particle Reynolds number ε ρ_f |u| d / μ_f divides by it)."""
    if cp is None:
        raise ValueError(f"{where}: a scene with physics.coupling needs CouplingParams (jaxsph.params.coupling_params)")
    for name in ("cd", "cd_a", "cd_b"):
        v = float(getattr(cp, name))
        if not (math.isfinite(v) and v >= 0.0):
            raise ValueError(f"{where}.{name} = {value_text(getattr(cp, name))}: must be a finite number >= 0 "
                             "(drag-law constant)")
    if fp is not None and not float(fp.mu) > 0.0:
        raise ValueError(f"params.fluid.mu = {value_text(fp.mu)}: must be > 0 with fluid–particle coupling (the drag "
                         "law's Reynolds number ε ρ_f |u| d / μ_f divides by it)")


def dem_params(*, k_n, restitution=0.5, d_n=0.0, k_t=None, d_t=0.0, friction=0.3, penetration=0.0,
               density=None, dtype="float32") -> DemParams:
    """Contact constants. k_t defaults to k_n/3: a disk's tangential slip has the effective mass
    m*/3 (1/m* + R²/I, I = ½ m R²), so k_t/m_t* = k_n/m* and the tangential spring oscillates with
    the normal contact's period (the 2D counterpart of the usual k_t = 2/7 k_n of spheres, whose
    m_t* = 2/7 m*); with restitution damping it also has the normal contact's damping ratio.
    ``density`` [kg/m³]: the disks' ρ_p (see :class:`DemParams`; None keeps the masses of the state)."""
    k_t = k_n / 3.0 if k_t is None else k_t
    return DemParams(*(_arr(v, dtype) for v in (k_n, d_n, restitution, k_t, d_t, friction, penetration)),
                     density=None if density is None else _arr(density, dtype))


def coupling_params(*, cd=0.44, cd_a=0.63, cd_b=4.8, dtype="float32") -> CouplingParams:
    return CouplingParams(_arr(cd, dtype), _arr(cd_a, dtype), _arr(cd_b, dtype))


# OFHC copper, Johnson–Cook strength (Johnson & Cook 1983/1985 as tabulated; shared/reference/README.md).
COPPER_JOHNSON_COOK = dict(a=90.0e6, b=292.0e6, n=0.31, c=0.025, ref_rate=1.0)
COPPER_ELASTIC = dict(E=124.0e9, nu=0.34)  # G = E/(2(1+ν)) = 46.3 GPa


def johnson_cook_params(*, a, b, n, c, ref_rate=1.0, dtype="float32"):
    from .solid import JohnsonCookParams

    return JohnsonCookParams(*(_arr(v, dtype) for v in (a, b, n, c, ref_rate)))


def copper_johnson_cook(dtype="float32"):
    return johnson_cook_params(**COPPER_JOHNSON_COOK, dtype=dtype)


def elastic_solid_params(*, E, nu, rho0, alpha=1.0, beta=1.0, as_epsilon=0.3, dtype="float32") -> SolidParams:
    """Elastic solid with the linear EOS P = c0² (ρ − ρ0), c0² = K/ρ0, K = E/(3(1−2ν)), G = E/(2(1+ν))."""
    from .solid import bulk_modulus, shear_modulus

    k, g = bulk_modulus(E, nu), shear_modulus(E, nu)
    return SolidParams(LinearParams(_arr(rho0, dtype), _arr(math.sqrt(k / rho0), dtype)), _arr(g, dtype),
                       _arr(alpha, dtype), _arr(beta, dtype), _arr(as_epsilon, dtype), None)


def copper_params(*, alpha=1.0, beta=1.0, as_epsilon=0.3, plastic=True, dtype="float32") -> SolidParams:
    """OFHC copper: Mie–Grüneisen eq. 13 (Table 2), G from E = 124 GPa, ν = 0.34, Johnson–Cook eq. 12."""
    from .solid import shear_modulus

    g = shear_modulus(COPPER_ELASTIC["E"], COPPER_ELASTIC["nu"])
    return SolidParams(copper_mie_gruneisen(dtype), _arr(g, dtype), _arr(alpha, dtype), _arr(beta, dtype),
                       _arr(as_epsilon, dtype), copper_johnson_cook(dtype) if plastic else None)


# ---- addressing leaves by name ----------------------------------------------

def flatten(tree, prefix="") -> dict:
    """Dotted-name view of a params tree: ``{"fluid.eos.c0": leaf, ...}`` (None sub-trees skipped)."""
    out = {}
    if tree is None:
        return out
    if hasattr(tree, "_fields"):
        for name in tree._fields:
            out.update(flatten(getattr(tree, name), f"{prefix}{name}."))
        return out
    out[prefix[:-1]] = tree
    return out


def get(tree, path: str):
    """Leaf at dotted ``path``; a ValueError lists the valid names."""
    node = tree
    for part in path.split("."):
        if not hasattr(node, "_fields") or part not in node._fields:
            raise ValueError(f"params: unknown name {path!r}; valid: {sorted(flatten(tree))}")
        node = getattr(node, part)
    return node


def replace(tree, path: str, value):
    """Copy of ``tree`` with the leaf at dotted ``path`` replaced (cast to that leaf's dtype)."""
    get(tree, path)  # validates the path
    head, _, rest = path.partition(".")
    child = getattr(tree, head)
    if rest:
        return tree._replace(**{head: replace(child, rest, value)})
    return tree._replace(**{head: jnp.asarray(value, dtype=jnp.asarray(child).dtype)})


def to_numpy(tree) -> dict:
    """Flat dict of numpy arrays, for HDF5 ``/meta/params`` and JSON reports."""
    return {k: np.asarray(v) for k, v in flatten(tree).items()}


def cast(tree, dtype):
    """All floating leaves cast to ``dtype``."""
    return jax.tree_util.tree_map(lambda x: jnp.asarray(x, dtype=dtype), tree)
