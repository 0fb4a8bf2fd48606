"""Static scene configuration: everything that changes the compiled program.

A :class:`SceneConfig` is frozen and hashable and is passed to ``jax.jit`` as
a static argument. It holds particle counts per phase (contiguous static index
ranges, fluid first), the :class:`Physics` declaration (which terms exist),
kernel and EOS names, neighbour-list capacities and the dtype. Physical
numbers live in :mod:`jaxsph.params`, never here.

Phase order in the SPH arrays:  ``[fluid | wall]`` (later issues append solid
and rigid-body ranges after the wall).
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Optional

from .eos import EOS
from .kernels import KERNELS, SUPPORT

VISCOSITY_MODELS = ("lo_shao", "morris")
DENSITY_DIFFUSION = ("molteni",)
NEGATIVE_PRESSURE = ("keep", "clamp")
WALL_KINDS = ("dynamic",)
DTYPES = ("float32", "float64")


def _check_choice(field_name, value, valid, allow_none=False):
    if value is None and allow_none:
        return
    if value not in valid:
        raise ValueError(f"{field_name}: unknown value {value!r}; valid: {list(valid)}" + (" or None" if allow_none else ""))


def _check_positive(field_name, value):
    if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
        raise ValueError(f"{field_name} = {value!r}: must be a finite number > 0")


@dataclass(frozen=True)
class FluidModel:
    """Which fluid terms a scene compiles (eqs. 6–8).

    eos:                 "tait" | "linear" (low-Mach, artificial c0) | "mie_gruneisen" (eq. 8)
    viscosity:           laminar viscosity form, "lo_shao" (Lo & Shao 2002, the paper's ref. 15) |
                         "morris" (Morris et al. 1997) | None
    artificial_viscosity: Monaghan's π_ab term of eq. 7
    density_diffusion:   None | "molteni" (Molteni & Colagrossi 2009 δ-term in eq. 6)
    negative_pressure:   "keep" | "clamp" — clamp sets P = max(P, 0) for fluid particles in the
                         momentum equation (free-surface tensile-instability treatment)
    mg_s3_power:         exponent of η in the S3 term of eq. 8 (3: cited Grüneisen form; 2: as printed)
    """

    eos: str = "tait"
    viscosity: Optional[str] = "lo_shao"
    artificial_viscosity: bool = True
    density_diffusion: Optional[str] = None
    negative_pressure: str = "keep"
    mg_s3_power: int = 3

    def __post_init__(self):
        _check_choice("fluid.eos", self.eos, EOS)
        _check_choice("fluid.viscosity", self.viscosity, VISCOSITY_MODELS, allow_none=True)
        _check_choice("fluid.density_diffusion", self.density_diffusion, DENSITY_DIFFUSION, allow_none=True)
        _check_choice("fluid.negative_pressure", self.negative_pressure, NEGATIVE_PRESSURE)
        _check_choice("fluid.mg_s3_power", self.mg_s3_power, (2, 3))


@dataclass(frozen=True)
class WallModel:
    """Wall treatment. "dynamic": fixed dummy particles (``layers`` layers) whose density and
    pressure evolve by the continuity equation like the fluid's while their velocity stays
    zero — the paper's boundary (sec. 4.1; Crespo et al. 2007's dynamic boundary)."""

    kind: str = "dynamic"
    layers: int = 3

    def __post_init__(self):
        _check_choice("walls.kind", self.kind, WALL_KINDS)
        if not (isinstance(self.layers, int) and self.layers >= 1):
            raise ValueError(f"walls.layers = {self.layers!r}: must be an integer >= 1")


@dataclass(frozen=True)
class Physics:
    """The physics a scene declares; a sub-model that is ``None`` never reaches the compiled program."""

    fluid: Optional[FluidModel] = FluidModel()
    walls: Optional[WallModel] = WallModel()
    gravity: bool = True
    # Placeholders for the later issues (DEM, coupling, solid); only None is accepted for now.
    dem: None = None
    coupling: None = None
    solid: None = None

    def __post_init__(self):
        for name in ("dem", "coupling", "solid"):
            if getattr(self, name) is not None:
                raise ValueError(f"physics.{name}: not implemented yet; must be None")


@dataclass(frozen=True)
class SceneConfig:
    """Static configuration of one scene (hashable; a ``jax.jit`` static argument).

    Lengths in metres. ``box`` is the upper corner of the neighbour-search domain,
    whose lower corner is the origin: every particle must stay in ``[0, box)``.
    """

    name: str
    n_fluid: int
    n_wall: int
    dx: float  # initial particle spacing d_ini [m]
    h: float  # SPH–SPH smoothing length [m]
    box: tuple  # (Lx, Ly[, Lz]) [m]
    physics: Physics = Physics()
    dim: int = 2
    kernel: str = "cubic_spline"
    h_c: Optional[float] = None  # SPH–DEM coupling smoothing length [m]
    n_points: int = 0  # size of the point set queried at 2 h_c (DEM particles, later issues)
    skin: float = 0.0  # Verlet skin [m]; 0 -> 0.25 h
    nbr_capacity: int = 0  # max SPH neighbours per particle K; 0 -> estimated at allocation
    point_capacity: int = 0  # max SPH particles within 2 h_c of a point; 0 -> estimated
    dtype: str = "float32"
    extras: tuple = field(default=())  # scene-specific static (key, value) pairs, e.g. geometry

    def __post_init__(self):
        for name in ("dx", "h"):
            _check_positive(name, getattr(self, name))
        if self.h_c is not None:
            _check_positive("h_c", self.h_c)
        if self.dim not in (2, 3):
            raise ValueError(f"dim = {self.dim!r}: must be 2 or 3")
        if self.kernel not in KERNELS:
            raise ValueError(f"kernel: unknown name {self.kernel!r}; valid: {sorted(KERNELS)}")
        _check_choice("dtype", self.dtype, DTYPES)
        if len(self.box) != self.dim:
            raise ValueError(f"box = {self.box!r}: needs {self.dim} entries (dim = {self.dim})")
        for i, b in enumerate(self.box):
            _check_positive(f"box[{i}]", b)
            if b < 3 * self.cutoff:
                raise ValueError(f"box[{i}] = {b}: must be >= 3 x the search cutoff 2h + skin = {3 * self.cutoff}")
        if self.skin < 0:
            raise ValueError(f"skin = {self.skin}: must be >= 0")
        for name in ("n_fluid", "n_wall", "n_points", "nbr_capacity", "point_capacity"):
            v = getattr(self, name)
            if not (isinstance(v, int) and v >= 0):
                raise ValueError(f"{name} = {v!r}: must be an integer >= 0")
        if self.n_fluid + self.n_wall == 0:
            raise ValueError("n_fluid + n_wall = 0: a scene needs at least one SPH particle")
        if self.n_points and self.h_c is None:
            raise ValueError("h_c: must be given when n_points > 0")

    # ---- derived, static -------------------------------------------------
    @property
    def n_sph(self) -> int:
        return self.n_fluid + self.n_wall

    @property
    def fluid_range(self) -> tuple:
        return (0, self.n_fluid)

    @property
    def wall_range(self) -> tuple:
        return (self.n_fluid, self.n_fluid + self.n_wall)

    @property
    def phases(self) -> dict:
        """Phase name -> static (start, stop) in the SPH arrays; empty phases are left out."""
        out = {"fluid": self.fluid_range, "wall": self.wall_range}
        return {k: v for k, v in out.items() if v[1] > v[0]}

    @property
    def verlet_skin(self) -> float:
        return self.skin if self.skin > 0 else 0.25 * self.h

    @property
    def cutoff(self) -> float:
        """Neighbour-list radius: kernel support 2h plus the Verlet skin."""
        return SUPPORT * self.h + self.verlet_skin

    def extra(self, key, default=None):
        return dict(self.extras).get(key, default)

    def replace(self, **changes) -> "SceneConfig":
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)
