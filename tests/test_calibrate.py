"""Calibration (jaxsph.calibrate) on a DEM-only scene: a disk thrown at 1 m/s onto a line wall.

Scene: R = 1 cm, ρ_p = 2500 kg/m³ (m = 0.785 kg/m), k_n = 1e5 N/m², e = 0.5, dt = 0.1 × the
stability bound of the stiffest value the fit starts from (k_n = 1.3e5), 6.7e-5 s: the clipped
contact (t* ≈ 7.6 ms) spans ~114 steps. 100 frames × 10 steps = 1000 steps (72 ms): approach, one
contact and the rebound flight; observable = the height of the disk centre above the wall at
every frame.

Why ``clip_attraction=True``: with restitution damping, an unclipped contact still pulls with
d_n v_n (≈ 8 × the weight here) on its last step, so each time a parameter change moves the
contact's last step by one, the rebound velocity jumps by ~1 %: the loss over k_n is a saw-tooth
with a tooth every ~1.6 % of k_n (measured: second differences 200 × their median), which
defeats a 1 % recovery. Clipped, the force reaches 0 continuously before the disk separates and
the first contact's entry does not depend on (k_n, e), so the loss is continuous and piecewise
smooth (second differences 16 × the median, the kinks of the clip).
"""
import jax.numpy as jnp
import numpy as np
import optax
import pytest

from jaxsph import calibrate, dem, integrate
from jaxsph import config as C
from jaxsph import params as P
from jaxsph.state import make_dem_state, make_state

R, WALL, RHO_P = 0.01, 0.1, 2500.0
K_TRUE, E_TRUE = 1.0e5, 0.5
START = {"dem.k_n": 1.3 * K_TRUE, "dem.restitution": 0.7 * E_TRUE}  # 30 % off each
NAMES = ("dem.k_n", "dem.restitution")
NF, SPF = 100, 10  # 1000 steps


def bounce_scene(heights=(WALL + R + 1e-4,), vy=-1.0):
    """DEM-only scene: disks (one per entry of ``heights``, each its own scene member) above the
    line wall y = WALL; returns (cfg, params, [states])."""
    dm = C.DemModel(walls=(((0.0, WALL), (0.0, 1.0)),), damping="restitution", clip_attraction=True, friction=True)
    cfg = C.SceneConfig(name="bounce", n_fluid=0, n_wall=0, dx=0.01, h=0.01, box=(1.0, 1.0), n_points=1,
                        physics=C.Physics(fluid=None, walls=None, dem=dm, gravity=True), dtype="float64")
    states = []
    for y in heights:
        d = make_dem_state([[0.5, y]], R, RHO_P, velocity=[[0.0, vy]], n_walls=1, dtype="float64")
        states.append(make_state(np.zeros((0, 2)), 0.0, np.zeros(0), np.zeros(0), dtype="float64", dem=d))
    params = P.Params(fluid=None, gravity=jnp.asarray([0.0, -9.81]), dt=jnp.asarray(1.0),
                      dem=P.dem_params(k_n=K_TRUE, restitution=E_TRUE, dtype="float64"))
    stiff = P.replace(params, "dem.k_n", START["dem.k_n"])
    dt = integrate.stable_dt(cfg, stiff, state=states[0], safety=0.1)
    return cfg, params._replace(dt=jnp.asarray(dt)), states


def save_height(params, state):
    return {"y": state.dem.position[:, 1]}


def height(frames):
    """Observable: disk-centre height above the wall [m], one value per frame."""
    return frames["y"][:, 0] - WALL


def with_values(params, values):
    for k, v in values.items():
        params = P.replace(params, k, v)
    return params


@pytest.fixture(scope="module")
def bounce():
    cfg, params, (state,) = bounce_scene()
    state, nbrs = integrate.prepare(cfg, params, state)
    frames = calibrate.simulate(cfg, params, state, nbrs, NF, SPF, save_height)
    target = height(frames)
    start = with_values(params, START)
    loss = calibrate.make_loss(cfg, state, nbrs, NF, SPF, save_height, height, target, NAMES)
    return dict(cfg=cfg, params=params, state=state, nbrs=nbrs, target=target, start=start, loss=loss)


def test_scene_resolves_one_contact(bounce):
    """The 1000 steps cover approach, one full contact and the rebound, and the contact spans
    >= 20 steps even at the stiffest start value (k_n = 1.3e5): the forward model the other
    tests differentiate is the one intended."""
    params, target = bounce["params"], np.asarray(bounce["target"])
    m = float(bounce["state"].dem.mass[0])
    zeta = float(dem.clipped_damping_ratio(E_TRUE))  # the clipped law's ζ realising e
    steps_per_contact = float(dem.clipped_contact_time(START["dem.k_n"], m, zeta)) / float(params.dt)
    print(f"steps per contact at k_n = 1.3e5: {steps_per_contact:.1f}")
    assert steps_per_contact >= 20
    assert target.min() < R * (1 - 0.1)  # penetration > 10 % of R: a real contact
    assert target[-1] > R * (1 + 0.2)  # left the wall and is flying (rebound ≈ e × 1 m/s)
    assert NF * SPF >= 1000


@pytest.fixture(scope="module")
def gradient(bounce):
    """Reverse-mode gradient of the loss at the start point, and the loss for FD: both from
    loss.value_and_grad, the compiled program calibrate runs (one compile serves this check and the
    twin experiments below)."""
    loss, start = bounce["loss"], bounce["start"]
    theta0 = calibrate.to_theta(start, NAMES)
    _, grad = loss.value_and_grad(theta0, start)
    return theta0, {k: float(v) for k, v in grad.items()}, lambda theta, p: loss.value_and_grad(theta, p)[0]


@pytest.mark.parametrize("name", NAMES)
def test_gradient_matches_finite_differences(bounce, gradient, name):
    """d loss / d log(k_n) and d loss / d log(e) through 1000 checkpointed steps equal central
    differences in log space to 1e-3 relative (measured ~1e-9); the FD is converged: steps
    1e-4 and 1e-5 agree to 1e-5 relative (truncation ∝ h², round-off ~1e-16/h)."""
    theta0, grad, loss = gradient
    start = bounce["start"]

    def fd(h):
        plus = dict(theta0, **{name: theta0[name] + h})
        minus = dict(theta0, **{name: theta0[name] - h})
        return (float(loss(plus, start)) - float(loss(minus, start))) / (2 * h)

    fd4, fd5 = fd(1e-4), fd(1e-5)
    rel = abs(grad[name] - fd5) / abs(fd5)
    print(f"{name}: AD {grad[name]:.10e}  FD(1e-5) {fd5:.10e}  FD(1e-4) {fd4:.10e}  rel err {rel:.2e}")
    assert abs(fd4 - fd5) <= 1e-5 * abs(fd5)
    assert abs(fd5) > 1e-3 * float(loss(theta0, start))  # a real sensitivity
    assert rel <= 1e-3


def test_twin_experiment_recovers_k_n_and_restitution(bounce):
    """Data made with (k_n, e) = (1e5, 0.5); the default optimiser (Adam, lr 0.05 in log space)
    started 30 % off (1.3e5, 0.35) recovers both to within 1 % (measured ~1e-6) in <= 400
    gradient evaluations."""
    b = bounce
    res = calibrate.calibrate(b["cfg"], b["start"], b["state"], names=NAMES, target=b["target"],
                              observable=height, n_frames=NF, steps_per_frame=SPF, save_fn=save_height,
                              steps=400, tol=1e-13)
    k, e = float(res.values["dem.k_n"]), float(res.values["dem.restitution"])
    print(f"adam: k_n {k:.6g} (rel {k / K_TRUE - 1:+.2e}), e {e:.6g} (rel {e / E_TRUE - 1:+.2e}), "
          f"loss {res.history['loss'][0]:.3e} -> {res.loss:.3e}, {res.n_iterations} iterations, "
          f"{res.wall_s:.2f} s (+ {res.compile_s:.2f} s first)")
    assert k == pytest.approx(K_TRUE, rel=1e-2)
    assert e == pytest.approx(E_TRUE, rel=1e-2)
    assert float(P.get(res.params, "dem.k_n")) == pytest.approx(k, rel=1e-12)
    assert res.n_iterations == len(res.history["loss"]) == len(res.history["dem.k_n"])
    assert res.history["dem.k_n"][0] == pytest.approx(START["dem.k_n"], rel=1e-12)
    assert res.loss <= 1e-6 * res.history["loss"][0]


def test_twin_experiment_lbfgs(bounce):
    """The same fit with optax.lbfgs (an optimiser taking the loss as value_fn for its line
    search) reaches 1 % in far fewer evaluations (measured ~15)."""
    b = bounce
    res = calibrate.calibrate(b["cfg"], b["start"], b["state"], names=NAMES, target=b["target"],
                              observable=height, n_frames=NF, steps_per_frame=SPF, save_fn=save_height,
                              optimizer=optax.lbfgs(), steps=60, tol=1e-13)
    k, e = float(res.values["dem.k_n"]), float(res.values["dem.restitution"])
    print(f"lbfgs: k_n {k:.6g}, e {e:.6g}, loss {res.loss:.3e}, {res.n_iterations} iterations, "
          f"converged {res.converged}")
    assert k == pytest.approx(K_TRUE, rel=1e-2)
    assert e == pytest.approx(E_TRUE, rel=1e-2)
    assert res.n_iterations <= 40


def test_checkpointed_gradient_memory_is_smaller(bounce):
    """XLA's compiled scratch memory of the gradient: checkpointing each frame's inner scan
    stores 100 frame carries instead of 1000 steps' residuals (measured ~16 kB vs ~64 kB)."""
    b = bounce
    mem = calibrate.gradient_memory(b["cfg"], b["start"], b["state"], b["nbrs"], names=NAMES, target=b["target"],
                                    observable=height, n_frames=NF, steps_per_frame=SPF, save_fn=save_height)
    print(f"gradient memory: checkpoint=True {mem[True]}, checkpoint=False {mem[False]}")
    if mem[True] is None or mem[False] is None:
        pytest.skip("this backend reports no memory_analysis()")
    assert mem[True]["temp"] > 0
    assert mem[True]["temp"] <= 0.5 * mem[False]["temp"]


def test_density_is_a_named_parameter(bounce):
    """Issue #13: the disks' density is the leaf "dem.density" (m = ρ_p π R², I = ½ m R² in the step):
    with it set to the state's ρ_p the rollout is bit-identical to the one from state.dem.mass;
    d loss / d log ρ_p through the 1000 steps (the mass sets the contact's stiffness-to-inertia and
    the dashpot of eq. 17) equals a central difference to 1e-4 relative (measured ~1e-9); and
    calibrate(names=("dem.density",)) started 20 % low recovers it to 1 % (Adam, measured 2e-3 in 30
    evaluations)."""
    b = bounce
    cfg, state, nbrs = b["cfg"], b["state"], b["nbrs"]
    params = b["params"]._replace(dem=b["params"].dem._replace(density=jnp.asarray(RHO_P)))
    assert float(P.get(params, "dem.density")) == RHO_P
    mass, inertia = dem.body_mass(params.dem, state.dem)
    np.testing.assert_array_equal(mass, state.dem.mass)
    np.testing.assert_array_equal(inertia, state.dem.inertia)
    frames = calibrate.simulate(cfg, params, state, nbrs, NF, SPF, save_height)
    np.testing.assert_array_equal(height(frames), b["target"])

    names = ("dem.density",)
    start = P.replace(params, "dem.density", 0.8 * RHO_P)
    # the gradient and the loss values in calibrate's compiled program (the fit below reuses it)
    value_and_grad = calibrate.make_loss(cfg, state, nbrs, NF, SPF, save_height, height, b["target"],
                                         names).value_and_grad
    theta0 = calibrate.to_theta(start, names)
    grad = float(value_and_grad(theta0, start)[1]["dem.density"])

    def loss(theta, p):
        return value_and_grad(theta, p)[0]

    h = 1e-5
    fd = (float(loss({"dem.density": theta0["dem.density"] + h}, start))
          - float(loss({"dem.density": theta0["dem.density"] - h}, start))) / (2 * h)
    print(f"dem.density: AD {grad:.10e}  FD {fd:.10e}  rel {abs(grad - fd) / abs(fd):.2e}")
    assert abs(fd) > 1e-3 * float(loss(theta0, start))
    assert abs(grad - fd) <= 1e-4 * abs(fd)

    res = calibrate.calibrate(cfg, start, state, names=names, target=b["target"], observable=height, n_frames=NF,
                              steps_per_frame=SPF, save_fn=save_height, steps=30, tol=1e-13)
    print(f"adam: rho_p {float(res.values['dem.density']):.6g}, {res.n_iterations} iterations, "
          f"{res.wall_s:.2f} s (+ {res.compile_s:.2f} s first)")
    assert float(res.values["dem.density"]) == pytest.approx(RHO_P, rel=1e-2)


def test_lbfgs_update_compiles_once():
    # optax.lbfgs's init state has weak-typed scalars that its update returns strong-typed; unless
    # calibrate.init_state strips them, the jitted update compiles again on the second iteration.
    import jax

    def f(theta, *_):
        return jnp.sum((theta["a"] - 1.0) ** 2), None

    opt = optax.lbfgs()
    update = calibrate._make_update(opt, f)
    theta = {"a": jnp.zeros(2, jnp.float32)}
    state = calibrate.init_state(opt, theta)
    for _ in range(3):
        loss, grad = jax.value_and_grad(lambda th: f(th)[0])(theta)
        step, state = update(grad, state, theta, float(loss), None, None, None, None, None)
        theta = optax.apply_updates(theta, step)
    assert update._cache_size() == 1  # (optax.lbfgs().init unstripped: 2, optax 0.2.x)
    assert float(jnp.max(jnp.abs(theta["a"] - 1.0))) < 1e-5  # and the fit still converges
