"""Rigid bodies made of SPH particles: the paper's Type 2 abrasive (sec. 4.3, ref. [8]).

A body b is a set of SPH particles j with fixed offsets o_j from its centre of mass in the body
frame. Its state is the centre X_b, velocity V_b, angle θ_b and angular velocity ω_b; its SPH
particles follow it rigidly,

    x_j = X_b + R(θ_b) o_j,        v_j = V_b + ω_b ẑ × (x_j − X_b),

and the forces on them add up to the body's force and torque about X_b (Newton–Euler in 2D).
The particles sit in the SPH arrays (phase ``"rigid"``, the last static range), so the SPH–SPH
neighbour list at 2h finds their neighbours:

* solid: the solid–abrasive contact is eq. 23 between each abrasive SPH particle and the solid
  particles within d_ini of it (the same penalty as Type 1, :func:`jaxsph.dem.penalty_contacts`,
  with the abrasive's contact radius 0 at each of its particles);
* fluid: the paper's "density and pressure evolution between abrasive SPH particles and water-jet
  particles ... by the kernel function with the smooth length h" — the rigid particles are moving
  dynamic-boundary particles: the fluid sees them in eqs. 6–7 like its own neighbours, their density
  follows eq. 6 over their fluid neighbours (with the body's velocity), their pressure the fluid's
  EOS, and each fluid pair force acts back on the body (equal and opposite). Their SPH mass and
  density are therefore fluid-facing (ρ_f0 × the particle's area, ρ ≈ ρ_f0); the body's own mass
  and inertia are in :class:`RigidState`.

2D, per unit depth: masses kg/m, inertia kg m, forces N/m, torques N.
"""
from __future__ import annotations

import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np


class RigidState(NamedTuple):
    """Rigid bodies. B bodies, J SPH particles in all (cfg.n_rigid, in the order of the phase).

    position             [B, 2]  m       centre of mass X_b
    velocity             [B, 2]  m/s
    angle                [B]     rad     rotation of the body frame about z
    omega                [B]     rad/s
    acceleration         [B, 2]  m/s²    at the current position (the leapfrog needs it at step start)
    angular_acceleration [B]     rad/s²
    mass                 [B]     kg/m
    inertia              [B]     kg m    about the centre of mass
    offset               [J, 2]  m       o_j, the particle's position relative to X_b at θ_b = 0
    body                 [J]     int32   the body each particle belongs to
    contact_force        [B, 2]  N/m     eq. 23 force on the body at the last evaluation
    fluid_force          [B, 2]  N/m     the fluid's force on the body at the last evaluation
    """

    position: jnp.ndarray
    velocity: jnp.ndarray
    angle: jnp.ndarray
    omega: jnp.ndarray
    acceleration: jnp.ndarray
    angular_acceleration: jnp.ndarray
    mass: jnp.ndarray
    inertia: jnp.ndarray
    offset: jnp.ndarray
    body: jnp.ndarray
    contact_force: jnp.ndarray
    fluid_force: jnp.ndarray


def disk_offsets(radius: float, dx: float) -> np.ndarray:
    """Offsets [J, 2] of the SPH particles of a disk of ``radius`` at spacing ``dx``: concentric
    rings at r_k = R − (k + ½) dx with round(2π r_k/dx) particles each (a centre particle when the
    last ring would fall inside dx/4), so the outermost particles lie half a spacing inside the
    surface, as a lattice body's do, and the surface is round rather than a lattice staircase.
    ValueError if the disk is smaller than one spacing."""
    if not (radius > 0 and dx > 0):
        raise ValueError(f"radius = {radius}, dx = {dx}: must be > 0")
    if radius < 0.5 * dx:
        raise ValueError(f"radius = {radius:.6g} m: a rigid SPH disk needs R >= dx/2 = {0.5 * dx:.6g} m")
    out = []
    r = radius - 0.5 * dx
    while r > 0.25 * dx:
        n = max(1, int(round(2.0 * math.pi * r / dx)))
        phi = 2.0 * math.pi * (np.arange(n) + 0.5 * (len(out) % 2)) / n  # stagger alternate rings
        out.append(np.stack([r * np.cos(phi), r * np.sin(phi)], axis=1))
        r -= dx
    if r > -0.25 * dx:
        out.append(np.zeros((1, 2)))
    return np.concatenate(out)


def make_rigid_disk(centre, radius: float, dx: float, density: float, *, velocity=(0.0, 0.0), omega=0.0,
                    dtype="float32") -> tuple:
    """One rigid disk body of material ``density`` [kg/m³]. Returns ``(RigidState, particle_area)``
    where the SPH particles' positions are ``particle_positions(state)`` and ``particle_area`` =
    π R²/J [m²] is each particle's share of the disk (its fluid-facing SPH mass is ρ_f0 × it).

    The body's mass and inertia are the disk's, M = ρ π R² and I = ½ M R² (not the particle sum,
    which is a few % off at R = 2 dx), so a Type 2 abrasive carries the same momentum and kinetic
    energy as the Type 1 DEM disk of the same size."""
    offsets = disk_offsets(radius, dx)
    m = density * math.pi * radius ** 2
    j = offsets.shape[0]
    state = RigidState(
        position=jnp.asarray(centre, dtype).reshape(1, 2),
        velocity=jnp.asarray(velocity, dtype).reshape(1, 2),
        angle=jnp.zeros((1,), dtype),
        omega=jnp.full((1,), omega, dtype),
        acceleration=jnp.zeros((1, 2), dtype),
        angular_acceleration=jnp.zeros((1,), dtype),
        mass=jnp.full((1,), m, dtype),
        inertia=jnp.full((1,), 0.5 * m * radius ** 2, dtype),
        offset=jnp.asarray(offsets, dtype),
        body=jnp.zeros((j,), jnp.int32),
        contact_force=jnp.zeros((1, 2), dtype), fluid_force=jnp.zeros((1, 2), dtype))
    return state, math.pi * radius ** 2 / j


def rotate(angle, vec):
    """R(θ) v for angle [J] and vec [J, 2]."""
    c, s = jnp.cos(angle), jnp.sin(angle)
    return jnp.stack([c * vec[:, 0] - s * vec[:, 1], s * vec[:, 0] + c * vec[:, 1]], axis=1)


def particle_kinematics(rs: RigidState):
    """Positions and velocities [J, 2] of the bodies' SPH particles:
    x_j = X_b + R(θ_b) o_j, v_j = V_b + ω_b ẑ × (x_j − X_b)."""
    arm = rotate(rs.angle[rs.body], rs.offset)
    w = rs.omega[rs.body][:, None]
    v = rs.velocity[rs.body] + w * jnp.stack([-arm[:, 1], arm[:, 0]], axis=1)
    return rs.position[rs.body] + arm, v


def particle_positions(rs: RigidState):
    return particle_kinematics(rs)[0]


def body_loads(rs: RigidState, particle_position, force, moment, n_bodies: int):
    """Force [B, 2] and torque [B] about each centre of mass from per-particle forces ``force``
    [J, 2] applied at the particles and extra per-particle moments ``moment`` [J] (a force applied
    at another point than x_j contributes (x_p − x_j) × F there)."""
    arm = particle_position - rs.position[rs.body]
    torque = arm[:, 0] * force[:, 1] - arm[:, 1] * force[:, 0] + moment
    seg = lambda x: jax.ops.segment_sum(x, rs.body, num_segments=n_bodies)  # noqa: E731
    return seg(force), seg(torque)


def kinetic_energy(rs: RigidState):
    """Σ_b ½ M_b |V_b|² + ½ I_b ω_b² [J/m]."""
    return jnp.sum(0.5 * rs.mass * jnp.sum(rs.velocity ** 2, axis=1) + 0.5 * rs.inertia * rs.omega ** 2)


def check_state(cfg, rs) -> None:
    """ValueError naming the field if the rigid state does not fit the scene (host side)."""
    if rs is None:
        raise ValueError(f"state.rigid: the scene declares {cfg.n_rigid} rigid SPH particles; got None")
    j = int(np.shape(rs.offset)[0])
    if j != cfg.n_rigid or int(np.shape(rs.body)[0]) != j:
        raise ValueError(f"state.rigid.offset/body: {j} particles, the scene declares n_rigid = {cfg.n_rigid}")
    b = int(np.shape(rs.position)[0])
    if b != cfg.n_bodies:
        raise ValueError(f"state.rigid.position: {b} bodies, the scene declares n_bodies = {cfg.n_bodies}")
    body = np.asarray(rs.body)
    if j and (body.min() < 0 or body.max() >= b):
        raise ValueError(f"state.rigid.body: ids in [{body.min()}, {body.max()}] must lie in [0, {b})")
    for name in ("mass", "inertia"):
        v = np.asarray(getattr(rs, name))
        if not np.all(np.isfinite(v) & (v > 0)):
            raise ValueError(f"state.rigid.{name} = {v.tolist()}: must be finite and > 0")
