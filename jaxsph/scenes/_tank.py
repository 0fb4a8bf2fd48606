"""Shared builder for water-in-a-tank scenes (hydrostatic tank, dam break)."""
from __future__ import annotations

import math

import jax.numpy as jnp
import numpy as np

from .. import integrate, params as P
from ..config import FluidModel, Physics, SceneConfig, WallModel
from ..state import make_state
from ._geometry import hydrostatic_density, lattice, tank_walls

G = 9.81


def build_tank(*, name, water_width, water_height, tank_width, wall_height, headroom, dx, h_factor,
               c0_factor, eos, mu, alpha, beta, delta, density_diffusion, negative_pressure, viscosity,
               layers, dtype, dt=None, lid=False, extras=()):
    """Water block [0, water_width] × [0, water_height] against the left wall of an open tank.

    Sound speed c0 = c0_factor × sqrt(g water_height) (max free-fall speed sqrt(2 g H) -> Mach
    ~ 1.4/c0_factor, density variations ~ Mach²). Returns (cfg, params, state).
    """
    if not (isinstance(dx, (int, float)) and dx > 0):
        raise ValueError(f"dx = {dx!r}: must be a number > 0")
    if not h_factor > 0:
        raise ValueError(f"h_factor = {h_factor!r}: must be > 0 (h = h_factor dx)")
    h = h_factor * dx
    skin = 0.25 * h
    margin = layers * dx + 2 * (2 * h + skin)  # keeps walls off the box edge and the cell wrap-around
    x0 = y0 = margin
    nx, ny = int(round(water_width / dx)), int(round(water_height / dx))
    fluid_pos = lattice(x0, y0, nx, ny, dx)
    wall_pos = tank_walls(x0, y0, tank_width, wall_height, dx, layers, lid=lid)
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
    dt = integrate.stable_dt(cfg, prm) if dt is None else float(dt)
    prm = prm._replace(dt=jnp.asarray(dt, dtype))
    integrate.check_dt(cfg, prm)
    mass = rho0 * dx ** 2
    state = make_state(np.concatenate([fluid_pos, wall_pos]), 0.0, np.concatenate([rho_f, rho_w]), mass, dtype)
    return cfg, prm, state
