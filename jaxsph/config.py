"""Static scene configuration: everything that changes the compiled program.

A :class:`SceneConfig` is frozen and hashable and is passed to ``jax.jit`` as
a static argument. It holds particle counts per phase (contiguous static index
ranges, fluid first), the :class:`Physics` declaration (which terms exist),
kernel and EOS names, neighbour-list capacities and the dtype. Physical
numbers live in :mod:`jaxsph.params`, never here.

Phase order in the SPH arrays:  ``[fluid | wall | solid | support]`` (a later
issue appends the rigid-body range). ``support`` particles are solid particles whose
velocity is prescribed (held at its initial value): clamps and bases.
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Optional

from . import coupling as _coupling
from .eos import EOS
from .kernels import KERNELS, SUPPORT

VISCOSITY_MODELS = ("lo_shao", "morris")
DENSITY_DIFFUSION = ("molteni",)
NEGATIVE_PRESSURE = ("keep", "clamp")
WALL_KINDS = ("dynamic",)
DEM_DAMPING = ("restitution", "coefficient")
# the drag-law names are the keys of jaxsph.coupling's registries (each law is defined there once;
# coupling imports nothing of config, so importing it here makes no cycle)
DRAG_MODELS = tuple(_coupling.DRAG_MODELS)
DRAG_MODELS_WITH_CD = tuple(k for k, v in _coupling.DRAG_MODELS.items() if v.uses_cd)
DRAG_LAWS = tuple(_coupling.CD_CORRELATIONS)
POROSITY_EXPONENTS = tuple(_coupling.POROSITY_EXPONENTS)
SOLID_EOS = ("linear", "mie_gruneisen")
PLASTICITY = ("johnson_cook",)
DTYPES = ("float32", "float64")
SPH_SEARCHES = ("strips", "jax_md")


def _check_choice(field_name, value, valid, allow_none=False):
    if value is None and allow_none:
        return
    if value not in valid:
        raise ValueError(f"{field_name}: unknown value {value!r}; valid: {list(valid)}" + (" or None" if allow_none else ""))


def _check_positive(field_name, value):
    if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
        raise ValueError(f"{field_name} = {value!r}: must be a finite number > 0")


def _check_plane(field_name, plane):
    """A line ((px, py), (nx, ny)): finite numbers, n a unit vector (DEM walls, inlet, outlets)."""
    try:
        (px, py), (nx, ny) = plane
        ok = all(math.isfinite(float(v)) for v in (px, py, nx, ny))
    except (TypeError, ValueError):
        ok = False
    if not ok:
        raise ValueError(f"{field_name} = {plane!r}: must be ((px, py), (nx, ny)) with finite numbers")
    norm = math.hypot(float(nx), float(ny))
    if abs(norm - 1.0) > 1e-9:
        raise ValueError(f"{field_name}: normal {(nx, ny)} has length {norm:.6g}; must be a unit vector")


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
class DemModel:
    """DEM abrasives as 2D disks (eqs. 14–22).

    walls:           DEM line walls (the paper's "line boundary", sec. 4.1), each
                     ``((px, py), (nx, ny))``: a point on the line and the unit normal pointing
                     into the domain. A disk touches a wall when its centre is within R of it.
    damping:         "restitution" — the normal dashpot d_n = 2ζ sqrt(k_n m*) realises
                     ``params.dem.restitution`` e for the contact's reduced mass m* (with
                     clip_attraction, ζ inverts Schwager & Pöschel's clipped-law restitution,
                     ``dem.clipped_damping_ratio``; without, ζ = −ln e/sqrt(π² + ln² e)), and the
                     tangential dashpot takes the same ζ; "coefficient" — d_n, d_t as given in params.
    clip_attraction: the normal force is max(0, k_n δ + d_n v_n): no pull on separation.
    friction:        tangential spring–dashpot with the Coulomb limit (eqs. 20–22) and contact torque.
    pair_contacts:   DEM–DEM contacts (eqs. 16–22 between disks); default: on when n_points > 1.
                     Contact candidates come from a jax-md cell-list neighbour list of the disks
                     (``neighbors.DemNeighbors``) with radius ``pair_cutoff`` + a Verlet skin.
    pair_cutoff:     the DEM–DEM search radius [m]: at least the largest R_i + R_j (checked against
                     the state); required when pair contacts are on.
    solid_contact:   the solid–abrasive penalty contact of eq. 23 with the solid SPH particles within
                     R + d_ini (scenes with physics.solid); χ is ``params.dem.penetration``. Candidates
                     come from the SPH-to-disk search at 2 h_c, so 2 h_c >= R + d_ini is checked.
    solid_contact_point: "particle" — the torque uses the lever arm to the solid particle, so angular
                     momentum is exact; "surface" — contact point on the disk surface at R, as eq. 22
                     places it for DEM contacts (then angular momentum is not conserved: the pair's
                     moment (d_p − R) f_t is lost, see dem.penalty_contacts).
    solid_friction_cap: cap the eq. 23 tangential force smoothly at μ |F^n|, F^t ← μ|F^n| tanh(F^t/(μ|F^n|))
                     (μ = params.dem.friction; smooth so that rollout gradients stay exact); eq. 23
                     as printed has no cap.
    """

    walls: tuple = ()
    damping: str = "restitution"
    clip_attraction: bool = True
    friction: bool = True
    pair_contacts: Optional[bool] = None
    pair_cutoff: Optional[float] = None
    solid_contact: bool = True
    solid_contact_point: str = "particle"
    solid_friction_cap: bool = False

    def __post_init__(self):
        _check_choice("dem.damping", self.damping, DEM_DAMPING)
        _check_choice("dem.solid_contact_point", self.solid_contact_point, ("particle", "surface"))
        if self.pair_cutoff is not None:
            _check_positive("dem.pair_cutoff", self.pair_cutoff)
        for k, wall in enumerate(self.walls):
            _check_plane(f"dem.walls[{k}]", wall)


@dataclass(frozen=True)
class CouplingModel:
    """Fluid–abrasive coupling by local porosity (eqs. 4–5, 24–30).

    drag_model:       the drag law f_d (jaxsph.coupling.DRAG_MODELS): "eq28" the paper's eq. 28,
                      Ergun for ε <= 0.8 and the dilute branch (drag_law, porosity_exponent)
                      above; "beetstra" Beetstra, van der Hoef & Kuipers (2007) F(φ, Re) for all
                      ε, which reads neither drag_law nor porosity_exponent (non-default ones are
                      refused).
    drag_law:         single-particle C_d(Re_p) in the dilute branch of eq. 28: "dallavalle"
                      C_d = (a + b/sqrt(Re))² with a, b from ``params.coupling`` (0.63, 4.8);
                      "schiller_naumann" 24/Re (1 + 0.15 Re^0.687), 0.44 above Re = 1000;
                      "constant" C_d = ``params.coupling.cd``. Re_p = ε ρ_f |u| d / μ_f.
    porosity_exponent: ε^(−χ) factor of the dilute branch: "wen_yu" χ = 1.65 as eq. 28 prints
                      (β ∝ ε^(−2.65), one ε cancelled by eq. 27); "di_felice" χ = 3.7 − 0.65
                      exp(−(1.5 − log10 Re)²/2) − 1.
    hydrodynamic:     the pressure/viscous force of eqs. 25–26 (buoyancy and pressure drag).
    two_way:          the reaction on the fluid (eqs. 29–30); off = one-way coupling.
    """

    drag_law: str = "dallavalle"
    porosity_exponent: str = "wen_yu"
    hydrodynamic: bool = True
    two_way: bool = True
    drag_model: str = "eq28"

    def __post_init__(self):
        _check_choice("coupling.drag_model", self.drag_model, DRAG_MODELS)
        _check_choice("coupling.drag_law", self.drag_law, DRAG_LAWS)
        _check_choice("coupling.porosity_exponent", self.porosity_exponent, POROSITY_EXPONENTS)
        if self.drag_model not in DRAG_MODELS_WITH_CD:
            for name in ("drag_law", "porosity_exponent"):
                value, default = getattr(self, name), CouplingModel.__dataclass_fields__[name].default
                if value != default:
                    raise ValueError(f"coupling.{name} = {value!r} has no effect with drag_model = "
                                     f"{self.drag_model!r} (a whole drag law); leave it at {default!r} or use "
                                     f"drag_model in {list(DRAG_MODELS_WITH_CD)}")


@dataclass(frozen=True)
class SolidModel:
    """Elastic(–plastic) SPH solid in 2D plane strain (eqs. 9–13).

    eos:                  "linear" P = c0² (ρ − ρ0), c0² = K/ρ0 (the elastic test cases of Gray et al.
                          2001) | "mie_gruneisen" (eq. 13, copper; specific energy e = 0, see solid.py)
    plasticity:           None (elastic) | "johnson_cook" (eq. 12 with radial return)
    artificial_viscosity: Monaghan's Π_ab in eq. 10 with the solid's bulk sound speed
    artificial_stress:    Gray, Monaghan & Swift (2001) anti-tensile-instability term
                          f_ab^n (R_a + R_b) in eq. 10, f_ab = W(r_ab)/W(dx)
    artificial_stress_exponent: n of f_ab^n (4 in Gray et al.)
    gradient_correction:  velocity gradient (strain and rotation rates of eq. 11) with the kernel-gradient
                          correction of Bonet & Lok (1999), exact for linear fields also at free
                          surfaces; False: the plain SPH gradient the paper uses. The momentum
                          equation (eq. 10) is not corrected by this switch.
    corrected_momentum:   eq. 10 with each particle's stress acting through its own corrected kernel
                          gradient M_a⁻¹ ∇W (a second pass over the pairs); linear momentum stays exact.
    av_reconstruction:    Monaghan's Π_ab evaluated on the velocity jump between the two particles'
                          linear reconstructions at the pair midpoint, slope-limited (Rosswog 2015,
                          MNRAS 448:3628; Rosswog 2020, ApJ 898:60 "MAGMA2"): 0 for a linear velocity
                          field, the full jump at a discontinuity (a pass for the velocity gradient
                          before the momentum pass). Plain Π_ab (the paper's) when False.
    """

    eos: str = "linear"
    plasticity: Optional[str] = None
    artificial_viscosity: bool = True
    artificial_stress: bool = True
    artificial_stress_exponent: int = 4
    gradient_correction: bool = True
    corrected_momentum: bool = False
    av_reconstruction: bool = False

    def __post_init__(self):
        _check_choice("solid.eos", self.eos, SOLID_EOS)
        _check_choice("solid.plasticity", self.plasticity, PLASTICITY, allow_none=True)
        if not (isinstance(self.artificial_stress_exponent, int) and self.artificial_stress_exponent >= 1):
            raise ValueError(f"solid.artificial_stress_exponent = {self.artificial_stress_exponent!r}: "
                             "must be an integer >= 1")


@dataclass(frozen=True)
class RigidModel:
    """Rigid bodies of SPH particles (the paper's Type 2 abrasive, :mod:`jaxsph.rigid`).

    solid_contact:      eq. 23 between each rigid SPH particle and the solid particles within d_ini of
                        it (contact radius 0 at the particle; χ = ``params.rigid.penetration``). The
                        candidates come from the SPH–SPH list (2h > d_ini). The contact point is the
                        solid particle, so angular momentum is exact (as ``DemModel``'s "particle").
    solid_friction_cap: cap eq. 23's tangential force smoothly at μ |F^n| (μ = ``params.rigid.friction``;
                        the tanh form of ``DemModel.solid_friction_cap``).
    """

    solid_contact: bool = True
    solid_friction_cap: bool = False


@dataclass(frozen=True)
class InletModel:
    """A jet entering through an inlet plane and leaving through outlets, with fixed array shapes
    (docs/design.md §10; ``boundaries.py``). The fluid phase is a pool of slots, each with a role
    in ``State.pool.role``: ``free`` fluid, ``buffer`` (upstream of the inlet plane, moving with the
    prescribed jet velocity V = ``params.inlet.speed`` along ``direction`` at ρ0, seen by the fluid
    as neighbours, its own rates not integrated) or ``parked`` (mass 0: it takes part in no sum).

    centre:      (x, y) the jet's axis on the inlet plane [m]
    direction:   unit vector of the inflow (into the domain)
    width:       jet width b [m]; the buffer lattice has ``columns`` columns of spacing dx across it
    columns:     slots per buffer row (b = columns × dx)
    buffer_rows: rows of a full buffer, at s = (k + ½) dx upstream of the plane, k < buffer_rows;
                 (buffer_rows − refill_rows − ½) dx must cover the kernel support 2h
    refill_rows: the buffer is topped up (parked slots placed on new rows upstream) once it has
                 advanced this many rows: that step moves slots by more than the skin, so the
                 next neighbour update rebuilds (one rebuild per refill_rows dx / (V Δt) steps)
    outlets:     half-planes ((px, py), (nx, ny)), n pointing out of the domain: a free slot with
                 (x − p)·n > 0 has left and is parked
    parking:     ((x0, y0), per_row): slot i's parking site is (x0, y0) + dx (i mod per_row,
                 i div per_row), a lattice away from the flow inside the search box
    body_parking: ((x, y), ...) one site per abrasive body (the DEM disks, then the rigid bodies):
                 a body whose centre is past an outlet is moved there at rest and held
                 (``boundaries.park_bodies``); each site must lie inside the box and beyond the
                 reach of every live particle (the scene checks its geometry). Required when the
                 scene has an inlet and bodies.
    growth_lot:  () or (first, (x0, y0), per_row): the lot of the slots a pool growth added
                 (``boundaries.grow_pool``): slot i >= first parks at (x0, y0) + dx ((i − first) mod
                 per_row, (i − first) div per_row) instead of on ``parking``. () until a pool grows.
    """

    centre: tuple
    direction: tuple
    width: float
    columns: int
    buffer_rows: int
    refill_rows: int = 4
    outlets: tuple = ()
    parking: tuple = ((0.0, 0.0), 1)
    body_parking: tuple = ()
    growth_lot: tuple = ()

    def __post_init__(self):
        _check_plane("inlet.(centre, direction)", (self.centre, self.direction))
        _check_positive("inlet.width", self.width)
        for name in ("columns", "buffer_rows", "refill_rows"):
            v = getattr(self, name)
            if not (isinstance(v, int) and v >= 1):
                raise ValueError(f"inlet.{name} = {v!r}: must be an integer >= 1")
        if self.refill_rows >= self.buffer_rows:
            raise ValueError(f"inlet.refill_rows = {self.refill_rows}: must be < inlet.buffer_rows = "
                             f"{self.buffer_rows}")
        for k, plane in enumerate(self.outlets):
            _check_plane(f"inlet.outlets[{k}]", plane)
        try:
            (x0, y0), per_row = self.parking
            ok = math.isfinite(float(x0)) and math.isfinite(float(y0)) and isinstance(per_row, int) and per_row >= 1
        except (TypeError, ValueError):
            ok = False
        if not ok:
            raise ValueError(f"inlet.parking = {self.parking!r}: must be ((x0, y0), per_row) with per_row >= 1")
        for k, site in enumerate(self.body_parking):
            try:
                x, y = site
                ok = math.isfinite(float(x)) and math.isfinite(float(y))
            except (TypeError, ValueError):
                ok = False
            if not ok:
                raise ValueError(f"inlet.body_parking[{k}] = {site!r}: must be (x, y) with finite numbers")
        if self.growth_lot != ():
            try:
                first, (x0, y0), per_row = self.growth_lot
                ok = (isinstance(first, int) and first >= 1 and math.isfinite(float(x0)) and math.isfinite(float(y0))
                      and isinstance(per_row, int) and per_row >= 1)
            except (TypeError, ValueError):
                ok = False
            if not ok:
                raise ValueError(f"inlet.growth_lot = {self.growth_lot!r}: must be () or (first, (x0, y0), per_row) "
                                 "with integers first >= 1, per_row >= 1")


@dataclass(frozen=True)
class Physics:
    """The physics a scene declares; a sub-model that is ``None`` never reaches the compiled program."""

    fluid: Optional[FluidModel] = FluidModel()
    walls: Optional[WallModel] = WallModel()
    gravity: bool = True
    dem: Optional[DemModel] = None
    coupling: Optional[CouplingModel] = None
    solid: Optional[SolidModel] = None
    rigid: Optional[RigidModel] = None
    inlet: Optional[InletModel] = None

    def __post_init__(self):
        if self.inlet is not None:
            if not isinstance(self.inlet, InletModel):
                raise ValueError(f"physics.inlet: must be an InletModel or None, got {type(self.inlet).__name__}")
            if self.fluid is None:
                raise ValueError("physics.inlet: needs physics.fluid (the pool is the fluid phase)")
        if self.rigid is not None and not isinstance(self.rigid, RigidModel):
            raise ValueError(f"physics.rigid: must be a RigidModel or None, got {type(self.rigid).__name__}")
        if self.solid is not None and not isinstance(self.solid, SolidModel):
            raise ValueError(f"physics.solid: must be a SolidModel or None, got {type(self.solid).__name__}")
        if self.dem is not None and not isinstance(self.dem, DemModel):
            raise ValueError(f"physics.dem: must be a DemModel or None, got {type(self.dem).__name__}")
        if self.coupling is not None:
            if not isinstance(self.coupling, CouplingModel):
                raise ValueError(f"physics.coupling: must be a CouplingModel or None, got {type(self.coupling).__name__}")
            if self.dem is None or self.fluid is None:
                raise ValueError("physics.coupling: needs both physics.fluid and physics.dem")


# The SPH phases, in their order in the particle arrays: (name, the SceneConfig field counting its
# particles, what it is). Every range in the code derives from this table (SceneConfig.phases):
# a new phase (e.g. the jet's inlet buffer, docs/design.md §10) is one row here and one count field,
# then its own stage module and the scene that fills it.
PHASE_TABLE = (
    ("fluid", "n_fluid", "free fluid particles (eqs. 6–8)"),
    ("wall", "n_wall", "dynamic dummy wall particles: density only, at rest"),
    ("solid", "n_solid", "free solid particles (eqs. 9–13)"),
    ("support", "n_support", "solid particles with prescribed velocity (they share the solid's stress)"),
    ("rigid", "n_rigid", "SPH particles of rigid bodies, moved by their body"),
)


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
    n_points: int = 0  # number of DEM particles (the point set queried at 2 h_c)
    n_solid: int = 0  # free solid SPH particles (after the walls)
    n_support: int = 0  # solid SPH particles with prescribed velocity (after the free solid)
    n_rigid: int = 0  # SPH particles of rigid bodies (the last phase; physics.rigid)
    n_bodies: int = 0  # rigid bodies they make up
    skin: float = 0.0  # Verlet skin [m]; 0 -> 0.25 h
    # Verlet skin of the pairs with a dynamic-wall particle [m]; 0 -> 0.4 h (neighbors: walls never
    # move, so such a pair is missed only once the other particle alone has moved this far)
    wall_skin: float = 0.0
    nbr_capacity: int = 0  # max SPH neighbours per particle K; 0 -> estimated at allocation
    point_capacity: int = 0  # max SPH particles within 2 h_c of a point; 0 -> estimated
    dtype: str = "float32"
    # SPH–SPH list builder: "strips" (cell-sorted strips, neighbors.strips._build_sph; 0.44x the rebuild
    # time) or "jax_md" (jax-md's cell list, the design's original; same pair sets)
    sph_search: str = "strips"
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
        _check_choice("sph_search", self.sph_search, SPH_SEARCHES)
        for name in ("skin", "wall_skin"):  # 0 selects the default
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"{name} = {v!r}: must be finite and >= 0")
        if len(self.box) != self.dim:
            raise ValueError(f"box = {self.box!r}: needs {self.dim} entries (dim = {self.dim})")
        for i, b in enumerate(self.box):
            _check_positive(f"box[{i}]", b)
            if b < 3 * self.cutoff:
                raise ValueError(f"box[{i}] = {b}: must be >= 3 x the search cutoff 2h + skin = {3 * self.cutoff}")
        for name in ("n_fluid", "n_wall", "n_points", "n_solid", "n_support", "n_rigid", "n_bodies", "nbr_capacity", "point_capacity"):
            v = getattr(self, name)
            if not (isinstance(v, int) and v >= 0):
                raise ValueError(f"{name} = {v!r}: must be an integer >= 0")
        if self.n_sph == 0 and not (self.physics.dem is not None and self.n_points > 0):
            raise ValueError("n_fluid + n_wall + n_solid + n_support = 0: a scene needs at least one SPH or DEM particle")
        if self.physics.fluid is None and self.n_fluid + self.n_wall > 0:
            raise ValueError(f"physics.fluid = None with {self.n_fluid + self.n_wall} fluid/wall particles: "
                             "they need a fluid model")
        if self.n_solid_all > 0 and self.physics.solid is None:
            raise ValueError(f"physics.solid = None with {self.n_solid_all} solid particles: declare a SolidModel")
        if self.physics.solid is not None:
            if self.n_solid_all == 0:
                raise ValueError("n_solid + n_support = 0: a scene with physics.solid needs solid particles")
            if self.dim != 2:
                raise ValueError(f"dim = {self.dim}: the solid is 2D plane strain in this release (dim must be 2)")
        if (self.n_rigid > 0) != (self.physics.rigid is not None):
            raise ValueError(f"n_rigid = {self.n_rigid} with physics.rigid = {self.physics.rigid!r}: rigid SPH "
                             "particles and a RigidModel come together")
        if self.physics.rigid is not None:
            if not 1 <= self.n_bodies <= self.n_rigid:
                raise ValueError(f"n_bodies = {self.n_bodies}: must be in [1, n_rigid = {self.n_rigid}]")
            if self.dim != 2:
                raise ValueError(f"dim = {self.dim}: rigid bodies are 2D in this release (dim must be 2)")
            if self.physics.coupling is not None:
                raise ValueError("physics.coupling with physics.rigid: coupled SPH–DEM scenes with rigid SPH bodies "
                                 "are not implemented yet")
        elif self.n_bodies:
            raise ValueError(f"n_bodies = {self.n_bodies} without physics.rigid")
        if self.physics.inlet is not None:
            inl = self.physics.inlet
            if self.dim != 2:
                raise ValueError(f"dim = {self.dim}: the inlet is 2D in this release (dim must be 2)")
            if self.n_fluid < inl.columns * inl.buffer_rows:
                raise ValueError(f"n_fluid = {self.n_fluid}: the inlet's pool needs at least a full buffer of "
                                 f"{inl.columns} x {inl.buffer_rows} = {inl.columns * inl.buffer_rows} slots")
            # just before a refill the upstream row is at s >= (buffer_rows - refill_rows - 1/2) dx: a free slot
            # at the plane must still see a full kernel support 2h of buffer
            support = (inl.buffer_rows - inl.refill_rows - 0.5) * self.dx
            if support < SUPPORT * self.h * (1.0 - 1e-9):
                raise ValueError(f"inlet.buffer_rows = {inl.buffer_rows}: (buffer_rows - refill_rows - 1/2) dx = "
                                 f"{support:.4g} m must be >= 2h = {SUPPORT * self.h:.4g} m (a full kernel support "
                                 "upstream of the inlet plane at every step)")
            if len(inl.body_parking) != self.n_abrasive_bodies:
                raise ValueError(f"inlet.body_parking: {len(inl.body_parking)} sites for {self.n_abrasive_bodies} abrasive bodies "
                                 "(DEM disks + rigid bodies): a body that leaves through an outlet is parked at its "
                                 "site, so each needs one")
            for k, site in enumerate(inl.body_parking):
                if not all(0.0 <= float(v) < b for v, b in zip(site, self.box)):
                    raise ValueError(f"inlet.body_parking[{k}] = {site!r}: must lie inside the box {self.box!r}")
            if inl.growth_lot:
                # the slots a pool growth added park on this lot: it must hold them inside the box
                first, (x0, y0), per_row = inl.growth_lot
                if first > self.n_fluid:
                    raise ValueError(f"inlet.growth_lot: first slot {first} beyond the pool of n_fluid = {self.n_fluid}")
                n_lot = self.n_fluid - first
                far = (x0 + self.dx * (min(n_lot, per_row) - 1), y0 + self.dx * ((n_lot - 1) // per_row))
                if n_lot and not (x0 >= 0.0 and y0 >= 0.0 and far[0] < self.box[0] and far[1] < self.box[1]):
                    raise ValueError(f"inlet.growth_lot = {inl.growth_lot!r}: its {n_lot} sites reach {far}, outside "
                                     f"the box {self.box!r}")
        if self.physics.dem is not None:
            if self.n_points < 1:
                raise ValueError(f"n_points = {self.n_points}: a scene with physics.dem needs >= 1 DEM particle")
            if self.dim != 2:
                raise ValueError(f"dim = {self.dim}: DEM particles are 2D disks in this release (dim must be 2)")
            if self.dem_pair_contacts:
                if self.physics.dem.pair_cutoff is None:
                    raise ValueError("dem.pair_cutoff: must be given (>= the largest R_i + R_j) when DEM–DEM "
                                     f"contacts are on (n_points = {self.n_points})")
                for i, b in enumerate(self.box):
                    if b < 3 * self.dem_cutoff:
                        raise ValueError(f"box[{i}] = {b}: must be >= 3 x the DEM search cutoff {3 * self.dem_cutoff}")
        elif self.n_points and self.physics.coupling is not None:
            raise ValueError("physics.coupling without physics.dem")
        if self.dem_solid_contact and self.h_c is None:
            raise ValueError("h_c: must be given for the solid–abrasive contact (2 h_c >= R + d_ini: the SPH-to-"
                             "disk search finds the candidates)")
        if self.physics.coupling is not None and self.h_c is None:
            raise ValueError("h_c: must be given when physics.coupling is declared")
        if self.n_points and self.h_c is None and self.physics.dem is None:
            raise ValueError("h_c: must be given when n_points > 0")

    # ---- derived, static -------------------------------------------------
    @property
    def n_sph(self) -> int:
        return sum(getattr(self, field) for _, field, _ in PHASE_TABLE)

    @property
    def per_particle_mass(self) -> bool:
        """Whether the pair passes gather each neighbour's mass m_b instead of one mass per phase:
        coupled scenes start fluid particles at ε ρ0 dx² (eq. 4), and an inlet parks slots at mass 0."""
        return self.physics.coupling is not None or self.physics.inlet is not None

    @property
    def n_solid_all(self) -> int:
        """Solid SPH particles, free and supported."""
        return self.n_solid + self.n_support

    @property
    def n_abrasive_bodies(self) -> int:
        """DEM disks and rigid bodies, in that order (the bodies an inlet's outlets park)."""
        return self.n_dem + self.n_bodies

    @property
    def n_dem(self) -> int:
        """DEM particles (0 when the scene declares no DEM)."""
        return self.n_points if self.physics.dem is not None else 0

    @property
    def dem_pair_contacts(self) -> bool:
        dm = self.physics.dem
        if dm is None:
            return False
        return (self.n_points > 1) if dm.pair_contacts is None else bool(dm.pair_contacts)

    @property
    def dem_solid_contact(self) -> bool:
        """Eq. 23 contacts between the DEM disks and the solid particles."""
        return self.physics.dem is not None and self.physics.solid is not None and self.physics.dem.solid_contact

    @property
    def rigid_solid_contact(self) -> bool:
        """Eq. 23 contacts between the rigid bodies' SPH particles and the solid particles."""
        return self.physics.rigid is not None and self.physics.solid is not None and self.physics.rigid.solid_contact

    @property
    def dem_skin(self) -> float:
        """Verlet skin of the DEM–DEM list: a quarter of its radius."""
        return 0.25 * self.physics.dem.pair_cutoff

    @property
    def dem_cutoff(self) -> float:
        return self.physics.dem.pair_cutoff + self.dem_skin

    def phase_range(self, *names) -> tuple:
        """Static (start, stop) of the contiguous run of phases ``names`` in :data:`PHASE_TABLE`
        order, empty ones included ((start, start) when all are empty)."""
        start, ranges = 0, {}
        for name, field, _ in PHASE_TABLE:
            stop = start + getattr(self, field)
            ranges[name] = (start, stop)
            start = stop
        unknown = [n for n in names if n not in ranges]
        if unknown:
            raise ValueError(f"phases {unknown}: unknown; the phases are {[n for n, _, _ in PHASE_TABLE]}")
        return ranges[names[0]][0], ranges[names[-1]][1]

    @property
    def fluid_range(self) -> tuple:
        return self.phase_range("fluid")

    @property
    def wall_range(self) -> tuple:
        return self.phase_range("wall")

    @property
    def solid_range(self) -> tuple:
        """Free and supported solid particles together (they share the stress state)."""
        return self.phase_range("solid", "support")

    @property
    def phases(self) -> dict:
        """Phase name -> static (start, stop) in the SPH arrays, in :data:`PHASE_TABLE` order;
        empty phases are left out."""
        out = {name: self.phase_range(name) for name, _, _ in PHASE_TABLE}
        return {k: v for k, v in out.items() if v[1] > v[0]}

    @property
    def verlet_skin(self) -> float:
        return self.skin if self.skin > 0 else 0.25 * self.h

    @property
    def cutoff(self) -> float:
        """Neighbour-list radius: kernel support 2h plus the Verlet skin."""
        return SUPPORT * self.h + self.verlet_skin

    @property
    def verlet_wall_skin(self) -> float:
        return self.wall_skin if self.wall_skin > 0 else 0.4 * self.h

    @property
    def wall_cutoff(self) -> float:
        """Neighbour-list radius of the pairs with a dynamic-wall particle (strip builder):
        2h plus the wall skin."""
        return SUPPORT * self.h + self.verlet_wall_skin

    def extra(self, key, default=None):
        return dict(self.extras).get(key, default)

    def replace(self, **changes) -> "SceneConfig":
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)
