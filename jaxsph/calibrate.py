"""Gradient-based calibration of named params with optax.

The differentiable path is :func:`jaxsph.integrate.rollout` itself: reverse mode goes through the
outer and inner ``lax.scan`` of the leapfrog, and with ``checkpoint=True`` (the default here) the
inner scan of each frame is wrapped in ``jax.checkpoint``, so the backward pass stores one carry
per *frame* and recomputes the steps of one frame at a time: memory grows with ``n_frames``, not
with ``n_frames × steps_per_frame`` (:func:`gradient_memory` measures both).

Parameters are addressed by their dotted names (``"dem.k_n"``, ``"dem.restitution"``,
``"coupling.cd"``, ``"fluid.mu"``, see :mod:`jaxsph.params`). The optimiser works on
``theta = {name: log(value)}``: positivity is enforced by the log map *here only*; the params
tree itself always holds physical values.

Loss (:func:`make_loss`)::

    L(θ) = mean((observable(frames(θ)) − target)²) / scale,   scale = mean(target²) by default

i.e. the squared error relative to the target's mean square: dimensionless, independent of the
units of the observable, L = 1 for the trivial prediction 0. Subtract a baseline in
``observable`` (e.g. the wall height from a disk height) if the signal of interest rides on a
large offset.

Example::

    res = calibrate(cfg, params, state, names=("dem.k_n", "dem.restitution"), target=data,
                    observable=lambda fr: fr["dem_position"][:, 0, 1], n_frames=100,
                    steps_per_frame=10, save_fn=integrate.default_save)
    res.params, res.values, res.history["loss"]

The time step ``params.dt`` is not recomputed while ``dem.k_n`` or a sound speed changes; choose
it for the stiffest value the fit may visit (``stability.check_dt`` on ``res.params`` tells).
"""
from __future__ import annotations

import math
import time as _time
from typing import Callable, NamedTuple, Optional

import jax
import jax.numpy as jnp
import numpy as np

from . import integrate, neighbors
from . import params as P
from .driver import SimulationError

DEFAULT_LEARNING_RATE = 0.05  # Adam step in log space: ≈ 5 % change of a parameter per iteration at most
DEFAULT_STEPS = 300
DEFAULT_TOL = 1e-12


# ---- forward model -----------------------------------------------------------------

def simulate(cfg, params, state, nbrs, n_frames: int, steps_per_frame: int,
             save_fn: Callable = integrate.default_save, checkpoint: bool = True) -> dict:
    """Frames of ``integrate.rollout`` (the per-frame ``save_fn`` outputs plus ``"time"``, leading
    axis n_frames); differentiable in ``params`` and ``state``."""
    _, _, frames = integrate.rollout(cfg, params, state, nbrs, n_frames, steps_per_frame, save_fn, checkpoint)
    return frames


# ---- log-space parameters ------------------------------------------------------------

def to_theta(params, names) -> dict:
    """``{name: log(value)}`` of the named leaves (host side); ValueError naming a leaf that is not
    strictly positive (log space needs it)."""
    theta = {}
    for name in names:
        leaf = P.get(params, name)
        v = np.asarray(leaf)
        if not np.all(np.isfinite(v)) or np.any(v <= 0):
            raise ValueError(f"params.{name} = {v.tolist()}: calibration works in log space and needs a "
                             f"finite value > 0 (fit a positive quantity, e.g. |g| rather than g_y)")
        theta[name] = jnp.log(jnp.asarray(leaf))
    return theta


def from_theta(params, theta: dict):
    """``params`` with each named leaf replaced by ``exp(theta[name])`` (traceable)."""
    for name, value in theta.items():
        params = P.replace(params, name, jnp.exp(value))
    return params


def values_of(theta: dict) -> dict:
    """Physical values ``{name: exp(theta[name])}`` as numpy (host side)."""
    return {k: np.exp(np.asarray(v)) for k, v in theta.items()}


# ---- loss ------------------------------------------------------------------------------

def _relative_mse(pred, target, scale):
    pred = jnp.asarray(pred)
    target = jnp.asarray(target, pred.dtype)
    if pred.shape != target.shape:
        raise ValueError(f"observable(frames) has shape {pred.shape}, target has shape {target.shape}: must match")
    if scale is None:
        scale = jnp.mean(target ** 2)
    return jnp.mean((pred - target) ** 2) / scale


_OBJECTIVES: dict = {}


def _objective(cfg, n_frames, steps_per_frame, save_fn, observable, names, checkpoint):
    """``f(theta, params, state, nbrs, target, scale) -> (loss, (error bits, overflow))``, one
    function object per static key so jax's jit cache compiles each calibration problem once per
    process. The initial rates are re-evaluated with the traced params (one right-hand side), so
    that the first half-kick follows θ too (``integrate.prepare`` evaluated them for fixed params)."""
    key = (cfg, n_frames, steps_per_frame, save_fn, observable, tuple(names), bool(checkpoint))
    f = _OBJECTIVES.get(key)
    if f is None:
        def f(theta, params, state, nbrs, target, scale):
            p = from_theta(params, theta)
            state = integrate.evaluate_rates(cfg, p, state, nbrs)
            final, final_nbrs, frames = integrate.rollout(cfg, p, state, nbrs, n_frames, steps_per_frame, save_fn,
                                                          checkpoint)
            loss = _relative_mse(observable(frames), target, scale)
            return loss, (final.error, neighbors.overflowed(final_nbrs))

        _OBJECTIVES[key] = f
    return f


_VALUE_AND_GRAD: dict = {}


def _value_and_grad(f):
    """jit(value_and_grad(f, has_aux=True)) cached per objective (state, nbrs and target are
    arguments, not closure constants: no large constants in the compiled program)."""
    g = _VALUE_AND_GRAD.get(f)
    if g is None:
        g = _VALUE_AND_GRAD[f] = jax.jit(jax.value_and_grad(f, has_aux=True))
    return g


def make_loss(cfg, state, nbrs, n_frames: int, steps_per_frame: int, save_fn: Callable, observable: Callable,
              target, names, checkpoint: bool = True, scale=None) -> Callable:
    """``loss(theta, params) -> scalar``: the relative mean squared error (module docstring) of
    ``observable(frames)`` against ``target`` after a rollout from ``state``/``nbrs`` with
    ``params`` whose leaves ``names`` are replaced by ``exp(theta[name])`` (the initial rates of
    ``state`` are re-evaluated with those params, so a state prepared for other values is fine).

    observable: ``frames -> array`` (frames as :func:`simulate` returns them), traceable, with the
        shape of ``target``. Use a module-level function (or one object reused) so repeated calls
        hit the compile cache.
    scale: normaliser of the squared error (default ``mean(target²)``).
    Differentiate with ``jax.grad(loss)(theta, params)``, or ``loss.value_and_grad(theta, params)``
    (the compiled program of :func:`calibrate`); ``theta`` from :func:`to_theta`.
    """
    names = tuple(names)
    f = _objective(cfg, n_frames, steps_per_frame, save_fn, observable, names, checkpoint)
    target = jnp.asarray(target)

    def loss(theta, params):
        missing = set(names) ^ set(theta)
        if missing:
            raise ValueError(f"theta: keys {sorted(theta)} must be exactly the calibrated names {list(names)}")
        return f(theta, params, state, nbrs, target, scale)[0]

    def value_and_grad(theta, params):
        """``(loss, d loss / d theta)`` in the compiled program :func:`calibrate` uses for the same
        problem (one compile serves a gradient check and the fit)."""
        (value, _), grads = _value_and_grad(f)(theta, params, state, nbrs, target, scale)
        return value, grads

    loss.names = names
    loss.value_and_grad = value_and_grad
    return loss


# ---- calibration loop --------------------------------------------------------------------

class CalibrationResult(NamedTuple):
    """Outcome of :func:`calibrate`.

    params        the params at the iterate with the lowest loss
    values        ``{name: value}`` of that iterate (numpy)
    loss          its loss
    history       ``{"loss": [n], name: [n, ...]}``: loss and values at every evaluated iterate
    n_iterations  gradient evaluations done (= len(history["loss"]))
    converged     the loss reached ``tol``
    wall_s        wall time of the loop, first (compiling) evaluation excluded
    compile_s     wall time of the first evaluation (trace + compile + one run)
    """

    params: object
    values: dict
    loss: float
    history: dict
    n_iterations: int
    converged: bool
    wall_s: float
    compile_s: float


def init_state(optimizer, theta):
    """``optimizer.init(theta)`` with every leaf strong-typed. optax's init leaves weak-typed
    scalars (optax.lbfgs's counters and step sizes) that its update returns strong-typed, so the
    jitted update traced and compiled a second time on the second iteration (6–8 s on 2 cores)."""
    return jax.tree_util.tree_map(lambda x: jnp.asarray(x, dtype=x.dtype) if hasattr(x, "dtype") else x,
                                  optimizer.init(theta))


def _make_update(optimizer, f):
    """Jitted optimiser step. Optimisers taking extra arguments (``optax.lbfgs``'s line search)
    get ``value``, ``grad`` and ``value_fn`` (the loss of θ, traced into the same program)."""
    import optax

    extra = isinstance(optimizer, optax.GradientTransformationExtraArgs)

    def update(grads, opt_state, theta, loss, params, state, nbrs, target, scale):
        if not extra:
            return optimizer.update(grads, opt_state, theta)

        def value_fn(th):
            return f(th, params, state, nbrs, target, scale)[0]

        return optimizer.update(grads, opt_state, theta, value=loss, grad=grads, value_fn=value_fn)

    return jax.jit(update)


def calibrate(cfg, params, state, *, names, target, observable: Callable, n_frames: int, steps_per_frame: int,
              save_fn: Callable = integrate.default_save, nbrs=None, optimizer=None, steps: int = DEFAULT_STEPS,
              tol: float = DEFAULT_TOL, checkpoint: bool = True, scale=None, prepare: bool = True,
              callback: Optional[Callable] = None) -> CalibrationResult:
    """Fit the leaves ``names`` of ``params`` so that ``observable(frames)`` matches ``target``.

    One compiled ``value_and_grad`` of the loss (:func:`make_loss`) through the (checkpointed)
    rollout; the optax loop runs on the host, at most ``steps`` gradient evaluations, stopping
    early once the loss is <= ``tol``. ``optimizer``: any ``optax.GradientTransformation`` acting
    on ``theta = {name: log value}``; default ``optax.adam(0.05)``.

    ``state`` is the initial state; with ``prepare=True`` (default) the neighbour lists are
    allocated by ``integrate.prepare``; with ``prepare=False`` pass ``nbrs`` yourself (e.g. with
    headroom: the differentiable rollout cannot reallocate an overflowing list mid-run). The
    initial rates are re-evaluated inside the loss with the traced params.

    A non-finite loss, an error bit in the final state (NaN, particle left the box) or a
    neighbour-list overflow raises :class:`jaxsph.driver.SimulationError` naming the iteration
    and the values.
    ``callback(iteration, loss, values)`` is called after every evaluation (host side).
    """
    import optax

    names = tuple(names)
    if not names:
        raise ValueError("names: give at least one parameter to calibrate, e.g. ('dem.k_n',)")
    if steps < 1:
        raise ValueError(f"steps = {steps}: must be >= 1")
    if prepare:
        state, nbrs = integrate.prepare(cfg, params, state)
    if optimizer is None:
        optimizer = optax.adam(DEFAULT_LEARNING_RATE)
    theta = to_theta(params, names)
    target = jnp.asarray(target)
    f = _objective(cfg, n_frames, steps_per_frame, save_fn, observable, names, checkpoint)
    vg = _value_and_grad(f)
    update = _make_update(optimizer, f)
    opt_state = init_state(optimizer, theta)

    losses, values = [], {k: [] for k in names}
    best = (math.inf, theta)
    converged = False
    compile_s = wall = 0.0
    for it in range(steps):
        t0 = _time.perf_counter()
        (loss, (error, overflow)), grads = vg(theta, params, state, nbrs, target, scale)
        loss = float(loss)
        elapsed = _time.perf_counter() - t0
        if it == 0:
            compile_s = elapsed
            t_loop = _time.perf_counter()
        vals = values_of(theta)
        if not math.isfinite(loss) or int(error):
            raise SimulationError(
                f"calibrate: iteration {it}: loss = {loss}, error bits = {int(error)} at "
                f"{ {k: v.tolist() for k, v in vals.items()} } (unstable run: reduce dt or the learning rate)")
        if bool(overflow):
            raise SimulationError(
                f"calibrate: iteration {it}: a neighbour list overflowed during the rollout at "
                f"{ {k: v.tolist() for k, v in vals.items()} }; the differentiable rollout cannot reallocate: "
                f"pass nbrs allocated with more capacity (integrate.prepare(cfg, params, state, capacity=K)) "
                f"and prepare=False")
        losses.append(loss)
        for k in names:
            values[k].append(vals[k])
        if callback is not None:
            callback(it, loss, vals)
        if loss < best[0]:
            best = (loss, theta)
        if loss <= tol:
            converged = True
            break
        updates, opt_state = update(grads, opt_state, theta, loss, params, state, nbrs, target, scale)
        theta = optax.apply_updates(theta, updates)
    wall = _time.perf_counter() - t_loop
    best_loss, best_theta = best
    history = {"loss": np.asarray(losses)}
    history.update({k: np.asarray(v) for k, v in values.items()})
    return CalibrationResult(params=from_theta(params, best_theta), values=values_of(best_theta), loss=best_loss,
                             history=history, n_iterations=len(losses), converged=converged, wall_s=wall,
                             compile_s=compile_s)


# ---- memory of the gradient -----------------------------------------------------------------

def gradient_memory(cfg, params, state, nbrs, *, names, target, observable: Callable, n_frames: int,
                    steps_per_frame: int, save_fn: Callable = integrate.default_save,
                    checkpoints=(True, False), scale=None) -> dict:
    """Compiled memory of the loss gradient for each ``checkpoint`` flag: ``{flag: stats}`` where
    stats is a dict of byte counts ``temp`` (scratch: the stored residuals of the backward pass),
    ``argument``, ``output`` and ``total`` (their sum), from XLA's
    ``jit(...).lower(...).compile().memory_analysis()``; ``None`` where the backend reports no
    memory analysis. Compiles (does not run) one program per flag."""
    names = tuple(names)
    theta = to_theta(params, names)
    target = jnp.asarray(target)
    out = {}
    for flag in checkpoints:
        f = _objective(cfg, n_frames, steps_per_frame, save_fn, observable, names, flag)
        compiled = _value_and_grad(f).lower(theta, params, state, nbrs, target, scale).compile()
        try:
            m = compiled.memory_analysis()
        except (NotImplementedError, AttributeError, RuntimeError):
            m = None
        if m is None:
            out[flag] = None
            continue
        stats = {k: int(getattr(m, f"{k}_size_in_bytes", 0) or 0) for k in ("temp", "argument", "output")}
        stats["total"] = sum(stats.values())
        out[flag] = stats
    return out
