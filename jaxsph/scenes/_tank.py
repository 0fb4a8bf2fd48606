"""Shared builder for water-in-a-tank scenes (hydrostatic tank, dam break)."""
from __future__ import annotations

import math

import jax.numpy as jnp
import numpy as np

from .. import params as P, stability
from ..config import FluidModel, Physics, SceneConfig, WallModel
from ..state import make_state
from . import _checks as C
from ._geometry import hydrostatic_density, lattice, tank_walls

G = 9.81


def build_tank(*, name, water_width, water_height, tank_width, wall_height, headroom, dx, h_factor,
               c0_factor, eos, mu, alpha, beta, delta, density_diffusion, negative_pressure, viscosity,
               layers, dtype, dt=None, lid=False, extras=()):
    """Water block [0, water_width] × [0, water_height] against the left wall of an open tank.

    Sound speed c0 = c0_factor × sqrt(g water_height) (max free-fall speed sqrt(2 g H) -> Mach
    ~ 1.4/c0_factor, density variations ~ Mach²). Returns (cfg, params, state).
    """
    C.positive("dx", dx, "particle spacing [m]")
    C.h_factor("h_factor", h_factor)
    C.positive("c0_factor", c0_factor, "c0 = c0_factor sqrt(g H)")
    layers = C.integer("layers", layers, 1, "dummy-wall layers")
    h = h_factor * dx
    skin = 0.25 * h
    margin = layers * dx + 2 * (2 * h + skin)  # keeps walls off the box edge and the cell wrap-around
    x0 = y0 = margin
    nx, ny = int(round(water_width / dx)), int(round(water_height / dx))
    if nx < 1 or ny < 1:
        raise ValueError(f"dx = {dx!r}: the water ({water_width:g} x {water_height:g} m) gets {nx} x {ny} "
                         "particles; dx must be <= the water's width and height")
    fluid_pos = lattice(x0, y0, nx, ny, dx)
    wall_pos = tank_walls(x0, y0, tank_width, wall_height, dx, layers, lid=lid)
    check_clearance(fluid_pos, wall_pos, dx)
    box = (x0 + tank_width + margin, y0 + wall_height + (margin if lid else headroom))

    c0 = c0_factor * math.sqrt(G * water_height)
    rho0 = 1000.0
    # Hydrostatic start: each particle carries the pressure of the water column above it.
    depth_f = y0 + water_height - fluid_pos[:, 1]
    col_top = np.where(wall_pos[:, 0] < x0 + water_width, y0 + water_height, y0)
    depth_w = col_top - wall_pos[:, 1]
    rho_f = hydrostatic_density(eos, depth_f, rho0, c0, G)
    rho_w = np.maximum(hydrostatic_density(eos, depth_w, rho0, c0, G), rho0)

    physics = Physics(
        fluid=FluidModel(eos=eos, viscosity=viscosity, artificial_viscosity=alpha > 0 or beta > 0,
                         density_diffusion=density_diffusion, negative_pressure=negative_pressure),
        walls=WallModel(kind="dynamic", layers=layers), gravity=True)
    cfg = SceneConfig(name=name, n_fluid=len(fluid_pos), n_wall=len(wall_pos), dx=float(dx), h=float(h),
                      box=tuple(float(b) for b in box), physics=physics, skin=float(skin), dtype=dtype,
                      extras=tuple(extras) + (("x0", x0), ("y0", y0), ("L", float(water_width)),
                                              ("H", float(water_height)), ("tank_width", float(tank_width)),
                                              ("wall_height", float(wall_height)), ("lid", bool(lid))))
    eos_p = P.eos_params(eos, rho0=rho0, c0=c0, dtype=dtype)
    prm = P.Params(fluid=P.fluid_params(eos_p, mu=mu, alpha=alpha, beta=beta, delta=delta, dtype=dtype),
                   gravity=jnp.asarray([0.0, -G], dtype), dt=jnp.asarray(1.0, dtype))
    mass = rho0 * dx ** 2
    state = make_state(np.concatenate([fluid_pos, wall_pos]), 0.0, np.concatenate([rho_f, rho_w]), mass, dtype)
    stability.check_state(cfg, state)
    dt = stability.stable_dt(cfg, prm, state=state) if dt is None else float(dt)
    prm = prm._replace(dt=jnp.asarray(dt, dtype))
    stability.check_dt(cfg, prm, state=state)
    return cfg, prm, state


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
