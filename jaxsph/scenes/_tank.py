"""Shared builder of water-in-a-tank scenes (hydrostatic tank, dam break, sedimentation).

Two parts, used together by :func:`build_tank` and one by one by scenes that add to the tank
(sedimentation: a DEM disk, porosity-weighted masses, the coupling):

* tank geometry, :func:`tank_geometry`: the fluid lattice, the dummy-wall layers, their
  clearance and the neighbour-search box (:class:`Tank`);
* the water in it: :func:`water_physics` (fluid and wall models), :func:`water_params`,
  :func:`tank_config`, the hydrostatic start :func:`hydrostatic_start` and
  ``_checks.finish`` (the state checks and the stable Δt).
"""
from __future__ import annotations

import math
from typing import NamedTuple

import jax.numpy as jnp
import numpy as np

from .. import params as P
from ..config import FluidModel, Physics, SceneConfig, WallModel
from ..state import make_state
from . import _checks as C
from ._geometry import hydrostatic_density, lattice, tank_walls

G = 9.81
RHO0 = 1000.0  # water [kg/m^3] of build_tank


class Tank(NamedTuple):
    """An open (or, with ``lid``, closed) tank with inner faces x = x0, x = x0 + tank_width,
    y = y0 (and y = y0 + wall_height), holding the water block [x0, x0 + water_width] ×
    [y0, y0 + water_height]; ``fluid_pos`` [nf, 2], ``wall_pos`` [nw, 2] the particles, ``box``
    the upper corner of the neighbour-search domain."""
    x0: float
    y0: float
    dx: float
    h: float
    skin: float
    margin: float
    layers: int
    water_width: float
    water_height: float
    tank_width: float
    wall_height: float
    lid: bool
    fluid_pos: np.ndarray
    wall_pos: np.ndarray
    box: tuple


def tank_geometry(*, water_width, water_height, tank_width, wall_height, dx, h_factor, layers, headroom=None,
                  lid=False, reach=None) -> Tank:
    """The particles of water [0, water_width] × [0, water_height] against the left wall of a tank.

    The box keeps ``margin`` = layers dx + 2 (2 r + skin) around the walls (r = max(h, reach),
    ``reach`` the largest other kernel support, e.g. a coupling length h_c; skin = h/4), so that
    neither the walls nor the cell wrap-around see the box edge; above the walls it keeps
    ``headroom`` (None: the margin; a lid always keeps the margin)."""
    C.positive("dx", dx, "particle spacing [m]")
    C.h_factor("h_factor", h_factor)
    layers = C.integer("layers", layers, 1, "dummy-wall layers")
    h = h_factor * dx
    skin = 0.25 * h
    r = h if reach is None else max(h, reach)
    margin = layers * dx + 2 * (2 * r + skin)  # keeps walls off the box edge and the cell wrap-around
    x0 = y0 = margin
    nx, ny = int(round(water_width / dx)), int(round(water_height / dx))
    if nx < 1 or ny < 1:
        raise ValueError(f"dx = {dx!r}: the water ({water_width:g} x {water_height:g} m) gets {nx} x {ny} "
                         "particles; dx must be <= the water's width and height")
    fluid_pos = lattice(x0, y0, nx, ny, dx)
    wall_pos = tank_walls(x0, y0, tank_width, wall_height, dx, layers, lid=lid)
    check_clearance(fluid_pos, wall_pos, dx)
    top = margin if (lid or headroom is None) else headroom
    box = (x0 + tank_width + margin, y0 + wall_height + top)
    return Tank(x0=x0, y0=y0, dx=dx, h=h, skin=skin, margin=margin, layers=layers, water_width=water_width,
                water_height=water_height, tank_width=tank_width, wall_height=wall_height, lid=bool(lid),
                fluid_pos=fluid_pos, wall_pos=wall_pos, box=tuple(float(b) for b in box))


def hydrostatic_start(tank: Tank, eos, rho0, c0, g=G, left_wall=True):
    """(ρ_fluid [nf], ρ_wall [nw]): each particle carries the pressure of the water column above
    it under ``eos``. Wall particles below the water (x < x0 + water_width) carry the column at
    their x; with ``left_wall`` that includes the left wall and its corner (x < x0), without it
    only the bed under the water (x0 < x < x0 + water_width). The other walls stay at ρ0."""
    x0, y0, top = tank.x0, tank.y0, tank.y0 + tank.water_height
    wall_x = tank.wall_pos[:, 0]
    depth_f = top - tank.fluid_pos[:, 1]
    under = wall_x < x0 + tank.water_width
    if not left_wall:
        under = (wall_x > x0) & under
    col_top = np.where(under, top, y0)
    depth_w = col_top - tank.wall_pos[:, 1]
    rho_f = hydrostatic_density(eos, depth_f, rho0, c0, g)
    rho_w = np.maximum(hydrostatic_density(eos, depth_w, rho0, c0, g), rho0)
    return rho_f, rho_w


def water_physics(*, eos, viscosity, alpha, beta, density_diffusion, negative_pressure, layers, **models) -> Physics:
    """Physics of water in a tank of dynamic dummy walls under gravity; ``models``: further
    sub-models (dem=..., coupling=...)."""
    return Physics(
        fluid=FluidModel(eos=eos, viscosity=viscosity, artificial_viscosity=alpha > 0 or beta > 0,
                         density_diffusion=density_diffusion, negative_pressure=negative_pressure),
        walls=WallModel(kind="dynamic", layers=layers), gravity=True, **models)


def water_params(*, eos, rho0, c0, mu, alpha, beta, delta, dtype, g=G, **more) -> P.Params:
    """Params of the water (Δt = 1 until ``_checks.finish``); ``more``: further parameter groups."""
    eos_p = P.eos_params(eos, rho0=rho0, c0=c0, dtype=dtype)
    return P.Params(fluid=P.fluid_params(eos_p, mu=mu, alpha=alpha, beta=beta, delta=delta, dtype=dtype),
                    gravity=jnp.asarray([0.0, -g], dtype), dt=jnp.asarray(1.0, dtype), **more)


def tank_config(tank: Tank, *, name, physics, dtype, extras, **more) -> SceneConfig:
    """SceneConfig of the tank's fluid and wall particles; ``more``: further fields (h_c, ...)."""
    return SceneConfig(name=name, n_fluid=len(tank.fluid_pos), n_wall=len(tank.wall_pos), dx=float(tank.dx),
                       h=float(tank.h), box=tank.box, physics=physics, skin=float(tank.skin), dtype=dtype,
                       extras=tuple(extras), **more)


def build_tank(*, name, water_width, water_height, tank_width, wall_height, headroom, dx, h_factor,
               c0_factor, eos, mu, alpha, beta, delta, density_diffusion, negative_pressure, viscosity,
               layers, dtype, dt=None, lid=False, extras=()):
    """Water block [0, water_width] × [0, water_height] against the left wall of an open tank.

    Sound speed c0 = c0_factor × sqrt(g water_height) (max free-fall speed sqrt(2 g H) -> Mach
    ~ 1.4/c0_factor, density variations ~ Mach²). Returns (cfg, params, state).
    """
    C.positive("c0_factor", c0_factor, "c0 = c0_factor sqrt(g H)")
    tank = tank_geometry(water_width=water_width, water_height=water_height, tank_width=tank_width,
                         wall_height=wall_height, headroom=headroom, dx=dx, h_factor=h_factor, layers=layers, lid=lid)
    c0 = c0_factor * math.sqrt(G * water_height)
    physics = water_physics(eos=eos, viscosity=viscosity, alpha=alpha, beta=beta, density_diffusion=density_diffusion,
                            negative_pressure=negative_pressure, layers=tank.layers)
    cfg = tank_config(tank, name=name, physics=physics, dtype=dtype,
                      extras=tuple(extras) + (("x0", tank.x0), ("y0", tank.y0), ("L", float(water_width)),
                                              ("H", float(water_height)), ("tank_width", float(tank_width)),
                                              ("wall_height", float(wall_height)), ("lid", bool(lid))))
    prm = water_params(eos=eos, rho0=RHO0, c0=c0, mu=mu, alpha=alpha, beta=beta, delta=delta, dtype=dtype)
    rho_f, rho_w = hydrostatic_start(tank, eos, RHO0, c0)
    state = make_state(np.concatenate([tank.fluid_pos, tank.wall_pos]), 0.0, np.concatenate([rho_f, rho_w]),
                       RHO0 * dx ** 2, dtype)
    return cfg, C.finish(cfg, prm, state, dt), state


# Fluid and wall particles closer than this fraction of dx are placed on top of each other: the
# scenes' lattices keep every pair >= dx apart, and a pair at the same point has no pressure force
# at all (∇W_ab = x_ab F(r_ab) = 0), so nothing keeps the fluid out of the wall.
MIN_CLEARANCE = 0.5


def check_clearance(fluid_pos, wall_pos, dx, what="fluid"):
    """ValueError naming the first fluid particle within MIN_CLEARANCE dx of a wall particle."""
    from scipy.spatial import cKDTree

    if len(fluid_pos) == 0 or len(wall_pos) == 0:
        return
    d, j = cKDTree(wall_pos).query(fluid_pos, k=1)
    i = int(np.argmin(d))
    if d[i] < MIN_CLEARANCE * dx:
        raise ValueError(f"{what} particle {i} at {np.round(fluid_pos[i], 9).tolist()} is {d[i]:.3g} m from wall "
                         f"particle {int(j[i])} at {np.round(wall_pos[j[i]], 9).tolist()}: must be >= {MIN_CLEARANCE} "
                         f"dx = {MIN_CLEARANCE * dx:.3g} m (the fluid overlaps the walls)")
