"""Particle lattices for tank scenes (host side, numpy)."""
from __future__ import annotations

import numpy as np


def lattice(x0, y0, nx, ny, dx):
    """Square lattice of nx × ny particle centres filling [x0, x0+nx dx] × [y0, y0+ny dx]. [nx ny, 2]."""
    i, j = np.meshgrid(np.arange(nx), np.arange(ny), indexing="ij")
    return np.stack([x0 + (i.ravel() + 0.5) * dx, y0 + (j.ravel() + 0.5) * dx], axis=1)


def tank_walls(x0, y0, width, height, dx, layers, lid=False):
    """Dummy-particle layers of a tank whose inner faces are x = x0, x = x0 + width, y = y0
    (and y = y0 + height when ``lid``: a closed tank).

    The layers sit on the same lattice as the fluid (spacing dx, offset dx/2 from the inner face);
    bottom (and lid) layers run over the side walls so the corners are filled. Returns [n, 2].
    """
    nx = int(round(width / dx))
    ny = int(round(height / dx))
    parts = [lattice(x0 - layers * dx, y0 - layers * dx, nx + 2 * layers, layers, dx),
             lattice(x0 - layers * dx, y0, layers, ny, dx),
             lattice(x0 + nx * dx, y0, layers, ny, dx)]
    if lid:
        parts.append(lattice(x0 - layers * dx, y0 + ny * dx, nx + 2 * layers, layers, dx))
    return np.concatenate(parts)


def tait_hydrostatic_density(depth, rho0, c0, g, gamma=7.0):
    """ρ(depth) with P = ρ0 g depth in the Tait EOS: ρ0 (1 + ρ0 g depth / B)^(1/γ), B = ρ0 c0²/γ."""
    b = rho0 * c0 ** 2 / gamma
    return rho0 * (1.0 + rho0 * g * np.maximum(depth, 0.0) / b) ** (1.0 / gamma)


def hydrostatic_density(eos, depth, rho0, c0, g):
    """Density that carries the hydrostatic pressure ρ0 g depth under the scene's EOS."""
    p = rho0 * g * np.maximum(depth, 0.0)
    if eos == "tait":
        return tait_hydrostatic_density(depth, rho0, c0, g)
    if eos == "linear":
        return rho0 + p / c0 ** 2
    # Mie–Grüneisen: invert the near-linear compression branch to first order.
    return rho0 * (1.0 + p / (rho0 * c0 ** 2))
