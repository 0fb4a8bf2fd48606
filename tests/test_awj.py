"""The water-jet case's pairings together (scene awj_impact): water (Mie–Grüneisen eq. 8), copper
(eqs. 9–13), the fluid–solid interface, and the abrasive as Type 1 (DEM disk: porosity coupling
eqs. 24–30, penalty contact eq. 23) or Type 2 (rigid SPH body in the water and on the copper).

Reference: Newton's third law. In a free configuration (no walls, no supports, no inlet, no
gravity) every pair force is equal and opposite, so the total linear momentum Σ m v of the SPH
particles (the rigid body's particles through their body, M V) plus that of the DEM disk stays
what it was, to round-off, with every pairing acting."""
import dataclasses

import jax.numpy as jnp
import numpy as np
import pytest

from jaxsph import integrate, scenes

SMALL = dict(width=1.44e-3, height=0.36e-3, base_layers=2, jet_width=0.36e-3, dtype="float64")


def free_configuration(kind):
    """The small jet scene with the abrasive 0.5 dx outside eq. 23's range, the jet's front 3 dx
    above the copper, then made free: supports become free copper, the inlet and its pool go (the
    buffer slots become free water moving at V; parked slots keep mass 0)."""
    r = 0.12e-3
    cfg, params, state = scenes.build("awj_impact", abrasive=kind, release_height=r + 0.06e-3 + 0.03e-3, **SMALL)
    free = cfg.replace(n_solid=cfg.n_solid + cfg.n_support, n_support=0,
                       physics=dataclasses.replace(cfg.physics, inlet=None))
    return free, params._replace(inlet=None), state._replace(pool=None)


def momentum(cfg, state):
    m, v = np.asarray(state.mass), np.asarray(state.velocity)
    keep = np.ones(cfg.n_sph, bool)
    p = np.zeros(2)
    if state.rigid is not None:
        r0, r1 = cfg.phases["rigid"]
        keep[r0:r1] = False
        p += np.sum(np.asarray(state.rigid.mass)[:, None] * np.asarray(state.rigid.velocity), axis=0)
    if state.dem is not None:
        p += np.sum(np.asarray(state.dem.mass)[:, None] * np.asarray(state.dem.velocity), axis=0)
    p += np.sum(m[keep, None] * v[keep], axis=0)
    scale = np.sum(m[keep] * np.linalg.norm(v[keep], axis=1))
    return p, scale


@pytest.mark.parametrize("kind", ["dem", "rigid"])
def test_free_configuration_conserves_momentum_with_every_pairing(kind):
    cfg, params, state = free_configuration(kind)
    state, nbrs = integrate.prepare(cfg, params, state)
    p0, scale = momentum(cfg, state)
    out, nbrs, frames = integrate.rollout(cfg, params, state, nbrs, 1, 300)
    assert int(out.error) == 0 and not int(nbrs.sph.overflow)
    p1, _ = momentum(cfg, out)
    # every pairing acted: the water touched the copper, the abrasive touched the water and the copper
    s0, s1 = cfg.solid_range
    assert np.max(np.abs(np.asarray(out.velocity[s0:s1]))) > 1.0
    body = out.dem if kind == "dem" else out.rigid
    assert float(body.velocity[0, 1]) > -190.0  # stopped by the copper from the jet's 200 m/s
    np.testing.assert_allclose(p1, p0, rtol=0, atol=1e-12 * scale)
