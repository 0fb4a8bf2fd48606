"""Calibration on the jet (issue #12 item 6): derivatives of the abrasive's velocity through a short
Type 1 jet rollout (awj_impact) with respect to the drag constants of the default drag law (eq. 28,
Dallavalle C_d = (cd_a + cd_b/sqrt(Re))²: params.coupling.cd_a, cd_b; the disk sees ε ≈ 0.94 > 0.8,
the dilute branch) and the contact constants of eq. 23 (params.dem.penetration χ, params.dem.friction
μ), float64.

Scene: jaxsph.scenes.awj_study.TINY with the abrasive released 0.2 mm above the copper (0.02 mm above
eq. 23's range, R + d_ini = 0.18 mm) and 0.03 mm off the jet axis; 6 frames x 25 steps = 150 steps
(0.32 µs): the stagnation zone's drag, the contact from ~step 50 on, the first plastic strain.

Reference: central differences of the same float64 rollout in θ = log(value) (calibrate's
variables), step 1e-4 for cd_a, cd_b, μ and 1e-7 for χ: the force scales with 1 − χ = 1e-3, so a
step h in log χ changes it by ~1000 h relative (h = 1e-3 would push χ past 1). The default damping
(the copper's α = β = 0.01) is smooth enough over this rollout: the differences at 10x the step
agree with AD to the same order (tests/test_impact.py needed α = 1 over 0.6 µs of contact on a
larger block). The contact's threshold d_p = R + d_ini and the cap μ|F^n| tanh(F^t/(μ|F^n|)) are
continuous in the force (the normal force is 0 at the threshold, the cap smooth), so a pair entering
contact at another step only makes a kink of size O(Δt (1 − χ) k v Δt) in the observable.

The fast test checks forward mode (jax.jvp, one compile) per parameter; reverse mode is the
transpose of the same linearisation (the package's only custom rules are custom_jvp's of linear
maps), and the slow tests check calibrate's reverse-mode gradient and a twin fit.
"""
import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest

from jaxsph import calibrate, ensemble, integrate, neighbors
from jaxsph import params as P
from jaxsph.scenes import awj_impact as A
from jaxsph.scenes import awj_study

NAMES = ("coupling.cd_a", "coupling.cd_b", "dem.penetration", "dem.friction")
STEP = {"coupling.cd_a": 1e-4, "coupling.cd_b": 1e-4, "dem.penetration": 1e-7, "dem.friction": 1e-4}
NF, SPF = 6, 25
OVER = dict(awj_study.TINY, release_height=0.2e-3, offset=0.03e-3, dtype="float64")


def observable(frames):
    """The abrasive's velocity at every frame [2 NF]."""
    return frames["abrasive_velocity"].reshape(-1)


@pytest.fixture(scope="module")
def jet():
    cfg, params, state = A.build(abrasive="dem", **OVER)
    caps = ensemble.with_headroom(neighbors.capacities(neighbors.allocate(cfg, state)), 1.4)
    nbrs = neighbors.allocate_at(cfg, state, caps)
    save = A.make_save(cfg, fields=False)
    return dict(cfg=cfg, params=params, state=state, nbrs=nbrs, save=save)


def _tangent(name):
    """The unit tangent along log(name) (None: zero), strongly typed like theta (no retrace)."""
    return {k: jnp.full((), 1.0 if k == name else 0.0, jnp.float64) for k in NAMES}


@pytest.fixture(scope="module")
def jvp_fn(jet):
    """``(theta, tangent) -> (observable, its derivative along tangent, overflow, error)``, one
    compiled program (the initial rates re-evaluated with the traced params, as calibrate does)."""
    cfg, params, state, nbrs, save = (jet[k] for k in ("cfg", "params", "state", "nbrs", "save"))

    def f(theta):
        p = calibrate.from_theta(params, theta)
        s = integrate.evaluate_rates(cfg, p, state, nbrs)
        final, nb, frames = integrate.rollout(cfg, p, s, nbrs, NF, SPF, save)
        return observable(frames), (neighbors.overflowed(nb), final.error, frames["max_plastic_strain"][-1],
                                    frames["abrasive_distance"])

    @jax.jit
    def fn(theta, tangent):
        (obs, aux), (d_obs, _) = jax.jvp(f, (theta,), (tangent,))
        return obs, d_obs, aux

    traces = integrate.trace_count()
    theta0 = calibrate.to_theta(params, NAMES)
    out = fn(theta0, _tangent(None))
    return fn, theta0, out, integrate.trace_count() - traces


def test_the_rollout_covers_drag_and_contact(jet, jvp_fn):
    """The 150 steps reach eq. 23's contact range and plastic strain, without a list overflow or an
    error bit, in one trace of the rollout."""
    _, _, (obs, _, (overflow, error, eps, distance)), traces = jvp_fn
    reach = A.contact_range(jet["cfg"])
    print(f"distance / contact range per frame: {np.round(np.asarray(distance) / reach, 3)}; eps_p {float(eps):.3g}")
    assert not bool(overflow) and int(error) == 0
    assert float(distance[0]) > reach and float(np.min(distance)) < reach
    assert float(eps) > 1e-3
    assert traces == 1


@pytest.mark.parametrize("name", NAMES)
def test_jet_derivatives_match_central_differences(jvp_fn, name):
    """d(abrasive velocity at every frame)/d log(name) by forward mode equals the central
    difference (step in the module docstring) to 1e-4 relative in the 2-norm over the frames
    (measured 1e-9 .. 1e-6), and the sensitivity is real (above 1e-6 of the velocity's norm per
    unit log)."""
    fn, theta0, (obs0, _, _), _ = jvp_fn
    tangent, zero = _tangent(name), _tangent(None)
    _, ad, _ = fn(theta0, tangent)
    h = STEP[name]
    up, _, _ = fn(dict(theta0, **{name: theta0[name] + h}), zero)
    down, _, _ = fn(dict(theta0, **{name: theta0[name] - h}), zero)
    fd = (np.asarray(up) - np.asarray(down)) / (2 * h)
    ad = np.asarray(ad)
    rel = np.linalg.norm(ad - fd) / np.linalg.norm(fd)
    print(f"{name}: |d obs/d log| {np.linalg.norm(ad):.6e}, FD {np.linalg.norm(fd):.6e}, rel err {rel:.2e}")
    assert np.linalg.norm(fd) > 1e-6 * np.linalg.norm(np.asarray(obs0))
    assert rel <= 1e-4


@pytest.fixture(scope="module")
def reverse(jet):
    """calibrate's loss at a start with μ 30 % high against the run at the scene's values, its
    reverse-mode gradient over all four names (one compiled program, shared with the fit)."""
    cfg, params, state, nbrs, save = (jet[k] for k in ("cfg", "params", "state", "nbrs", "save"))
    state = integrate.evaluate_rates(cfg, params, state, nbrs)
    target = observable(calibrate.simulate(cfg, params, state, nbrs, NF, SPF, save))
    loss = calibrate.make_loss(cfg, state, nbrs, NF, SPF, save, observable, target, NAMES)
    start = P.replace(params, "dem.friction", 1.3 * float(params.dem.friction))
    theta0 = calibrate.to_theta(start, NAMES)
    value, grads = loss.value_and_grad(theta0, start)
    return dict(loss=loss, start=start, theta0=theta0, value=float(value), grads=grads, target=target, state=state)


@pytest.mark.slow
@pytest.mark.parametrize("name", NAMES)
def test_reverse_mode_gradient_matches_central_differences(reverse, name):
    """calibrate's d loss / d log(name) (reverse mode, checkpointed) equals the central difference
    of the loss to 1e-4 relative."""
    r = reverse
    fwd = jax.jit(r["loss"])
    h = STEP[name]
    fd = (float(fwd(dict(r["theta0"], **{name: r["theta0"][name] + h}), r["start"]))
          - float(fwd(dict(r["theta0"], **{name: r["theta0"][name] - h}), r["start"]))) / (2 * h)
    g = float(r["grads"][name])
    print(f"{name}: AD {g:.10e} FD {fd:.10e} rel {abs(g - fd) / abs(fd):.2e} (loss {r['value']:.3e})")
    assert abs(g - fd) <= 1e-4 * abs(fd)


@pytest.mark.slow
def test_twin_fit_recovers_the_friction(jet, reverse):
    """From μ = 0.39 (30 % high) calibrate (Adam on log μ, step 0.08 decaying 0.85x per iteration, the
    other three names held by optax.set_to_zero) recovers μ = 0.3 of the target run to 1 %."""
    j, r = jet, reverse
    labels = {k: ("fit" if k == "dem.friction" else "fixed") for k in NAMES}
    opt = optax.multi_transform({"fit": optax.adam(optax.exponential_decay(0.08, 1, 0.85)),
                                 "fixed": optax.set_to_zero()}, labels)
    res = calibrate.calibrate(j["cfg"], r["start"], r["state"], names=NAMES, target=r["target"],
                              observable=observable, n_frames=NF, steps_per_frame=SPF, save_fn=j["save"],
                              nbrs=j["nbrs"], prepare=False, optimizer=opt, steps=30, tol=1e-14)
    mu = float(res.values["dem.friction"])
    print(f"friction {mu:.6g} after {res.n_iterations} iterations, loss {res.history['loss'][0]:.3e} -> "
          f"{res.loss:.3e}, {res.wall_s:.1f} s")
    assert mu == pytest.approx(0.3, rel=1e-2)
    assert float(res.values["coupling.cd_a"]) == pytest.approx(float(j["params"].coupling.cd_a), rel=1e-12)
