"""Differentiability of a rollout and the one-trace-per-scene rule.

Reference for the gradients: central finite differences of the same float64 rollout
(relative step 1e-5: truncation ~1e-10, round-off ~1e-16/1e-5 × the run's sensitivity to
round-off, both far below the 1e-4 tolerance).
"""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxsph import integrate, neighbors
from jaxsph import params as P

N_STEPS = 200
MU = 0.5  # Pa s: large enough that laminar viscosity visibly competes with the artificial one


def _no_frames(params, state):
    return {}


@pytest.fixture(scope="module")
def dam_break_objective(dam_break_runs):
    """Fluid kinetic energy after 200 steps of the dx = 0.1 L dam break as a function of
    θ = (μ, g_y), from the prepared t = 0 state and list of conftest's dam_break_runs (its
    capacities are sufficient for the full run), with μ = 0.5 Pa s and dt = half the scene's
    default (200 steps, t = 0.068 s). The t = 0 rates do not depend on μ (the fluid is at rest).
    Returns a dict: value (jitted forward), theta0, ke, aux, grad (reverse mode at θ0)."""
    cfg, params = dam_break_runs["cfg"], dam_break_runs["params"]
    state, nbrs = dam_break_runs["state0"], dam_break_runs["nbrs0"]
    params = P.replace(P.replace(params, "fluid.mu", MU), "dt", 0.5 * float(params.dt))
    integrate.check_dt(cfg, params)
    nf = cfg.n_fluid

    def objective(theta):
        p = P.replace(params, "fluid.mu", theta[0])
        p = p._replace(gravity=p.gravity.at[1].set(theta[1]))
        final, nb, _ = integrate.rollout(cfg, p, state, nbrs, 1, N_STEPS, _no_frames)
        ke = 0.5 * jnp.sum(final.mass[:nf] * jnp.sum(final.velocity[:nf] ** 2, axis=1))
        return ke, (nb.sph.rebuilds - nbrs.sph.rebuilds, neighbors.overflowed(nb), final.error)

    theta0 = jnp.asarray([MU, float(params.gravity[1])])
    (ke, aux), grad = jax.jit(jax.value_and_grad(objective, has_aux=True))(theta0)
    value = jax.jit(lambda theta: objective(theta)[0])
    return dict(value=value, theta0=theta0, ke=float(ke), aux=aux, grad=np.asarray(grad))


@pytest.mark.parametrize("which,name", [(0, "fluid.mu"), (1, "gravity[1]")])
def test_rollout_gradient_matches_finite_differences(dam_break_objective, which, name):
    """d KE(T)/d μ and d KE(T)/d g_y by reverse mode through 200 steps (scan, leapfrog, the
    neighbour update's lax.cond with its rebuilds) equal central differences to 1e-4 relative."""
    o = dam_break_objective
    value, theta0, ke, grad = o["value"], o["theta0"], o["ke"], o["grad"]
    rebuilds, overflow, error = o["aux"]
    assert int(rebuilds) > 0, "the rebuild branch of the lax.cond must be exercised"
    assert not bool(overflow) and int(error) == 0
    assert np.all(np.isfinite(np.asarray(grad)))
    step = 1e-5 * abs(float(theta0[which]))
    e = jnp.zeros(2).at[which].set(step)
    ke_plus, ke_minus = value(theta0 + e), value(theta0 - e)
    assert float(value(theta0)) == pytest.approx(ke, rel=1e-13)  # the same function as differentiated
    fd = (float(ke_plus) - float(ke_minus)) / (2 * step)
    assert abs(float(ke_plus) - float(ke_minus)) > 1e-9 * ke  # a real change, far above round-off
    assert float(grad[which]) == pytest.approx(fd, rel=1e-4), name


def test_one_trace_per_scene(hydrostatic_rollouts):
    """Two rollouts of one cfg with different α and μ values compile once (params are traced,
    never baked in): trace_count() rose by exactly 1 over both calls, and the changed values
    did change the result."""
    _, _, frames, frames2, traces = hydrostatic_rollouts
    assert traces == 1
    diff = np.max(np.abs(frames["kinetic_energy"] - frames2["kinetic_energy"])) / np.max(frames["kinetic_energy"])
    assert diff > 1e-3
