"""Runs that never lose data and continue exactly (issue #13): an existing output is never
destroyed by a failed run, a blow-up keeps the frames before the failing step, an interrupted run
resumes from its last checkpoint and equals the uninterrupted run to round-off (float64), and a
file cut by SIGKILL / SIGTERM / SIGINT at any instant is consistent.

The reference of every comparison is the same code run without interruption: resuming rebuilds
the neighbour lists, which changes only the order of the pair sums.
"""
import os
import signal
import subprocess
import sys
import time
from xml.etree import ElementTree as ET

import h5py
import numpy as np
import pytest

from jaxsph import SimulationError, driver, integrate, io as jio, runner

FRAMES, CHUNK = 6, 2

# Small scenes in float64; each runs full, interrupted and resumed on one compiled rollout.
SCENES = {
    "dam_break": dict(dx=0.1, h_factor=1.25, alpha=0.05, dtype="float64", T_end=0.6),
    "sedimentation": dict(dx=4.0e-3, dtype="float64", t_end=0.06),
    "abrasive_impact": dict(width=1.44e-3, height=0.72e-3, dtype="float64", t_end=0.3e-6, n_frames=FRAMES),
}


def _interrupt_after(monkeypatch, calls):
    """The driver's rollout (integrate.rollout) raising KeyboardInterrupt (as Ctrl-C would) on its call
    number ``calls + 1``."""
    real = integrate.rollout
    count = {"n": 0}

    def rollout(*args, **kwargs):
        count["n"] += 1
        if count["n"] > calls:
            raise KeyboardInterrupt
        return real(*args, **kwargs)

    monkeypatch.setattr(driver, "rollout", rollout)


def _frames(path):
    data = jio.read(path)
    return data["time"], data["particles"], data["diagnostics"]


@pytest.mark.parametrize("scene", list(SCENES))
def test_resume_equals_the_uninterrupted_run(scene, tmp_path, monkeypatch):
    kw = dict(frames=FRAMES, frames_per_chunk=CHUNK, progress=False)
    full = runner.run_scene(scene, SCENES[scene], tmp_path / "full.h5", **kw)
    with monkeypatch.context() as m:
        _interrupt_after(m, 1)
        with pytest.raises(KeyboardInterrupt):
            runner.run_scene(scene, SCENES[scene], tmp_path / "cut.h5", **kw)
    assert len(jio.read(tmp_path / "cut.h5")["time"]) == CHUNK  # one committed chunk
    assert jio.read_checkpoint(tmp_path / "cut.h5").frames == CHUNK
    resumed = runner.resume(tmp_path / "cut.h5", progress=False, frames_per_chunk=CHUNK)
    assert resumed.first_frame == CHUNK

    t_full, p_full, d_full = _frames(tmp_path / "full.h5")
    t_cut, p_cut, d_cut = _frames(tmp_path / "cut.h5")
    np.testing.assert_array_equal(t_cut, t_full)
    assert set(p_cut) == set(p_full) and set(d_cut) == set(d_full)
    for group, fields in p_full.items():
        for name, want in fields.items():
            got = p_cut[group][name]
            assert got.shape == want.shape and got.dtype == want.dtype == np.asarray(got).dtype
            np.testing.assert_array_equal(got[:CHUNK], want[:CHUNK])  # the same program, bit for bit
            scale = max(np.abs(want).max(), 1e-30)
            np.testing.assert_allclose(got, want, rtol=1e-10, atol=1e-10 * scale, err_msg=f"{group}/{name}")
    for name, want in d_full.items():
        np.testing.assert_allclose(d_cut[name], want, rtol=1e-9, atol=1e-9 * max(np.abs(want).max(), 1e-30),
                                   err_msg=name)
    # the final states agree leaf by leaf (stresses, spring histories, rates)
    a = integrate.checkpoint_arrays(full.cfg, full.result.state, full.result.nbrs)
    b = integrate.checkpoint_arrays(resumed.cfg, resumed.result.state, resumed.result.nbrs)
    for name in a:
        if name.startswith("nbrs/"):
            continue
        scale = max(np.abs(a[name]).max(initial=0.0), 1e-30)
        np.testing.assert_allclose(b[name], a[name], rtol=1e-9, atol=1e-9 * scale, err_msg=name)


def test_existing_output_is_refused_and_kept_when_a_rerun_fails(tmp_path, monkeypatch):
    kw = dict(frames=FRAMES, frames_per_chunk=CHUNK, progress=False)
    out = tmp_path / "good.h5"
    runner.run_scene("dam_break", SCENES["dam_break"], out, **kw)
    before = {p: p.read_bytes() for p in jio.output_paths(out)}
    with pytest.raises(FileExistsError, match="overwrite"):
        runner.run_scene("dam_break", SCENES["dam_break"], out, **kw)
    # with overwrite, a run that fails before its first chunk leaves the old files as they were
    with monkeypatch.context() as m:
        m.setattr(driver, "rollout", lambda *a, **k: (_ for _ in ()).throw(SimulationError("boom")))
        with pytest.raises(SimulationError, match="was not written or changed"):
            runner.run_scene("dam_break", SCENES["dam_break"], out, overwrite=True, **kw)
    assert {p: p.read_bytes() for p in jio.output_paths(out)} == before
    assert not jio.partial_path(out).exists()
    # an unrelated sidecar is never overwritten, and --out must be an .h5
    (tmp_path / "notes.xdmf").write_text("mine")
    with pytest.raises(FileExistsError, match="notes.xdmf"):
        runner.run_scene("dam_break", SCENES["dam_break"], tmp_path / "notes.h5", **kw)
    with pytest.raises(ValueError, match=r"out = .*notes.txt.*\.h5"):
        runner.run_scene("dam_break", SCENES["dam_break"], tmp_path / "notes.txt", **kw)
    assert (tmp_path / "notes.xdmf").read_text() == "mine" and not (tmp_path / "notes.h5").exists()


def test_blow_up_keeps_the_frames_before_the_failing_step(tmp_path, monkeypatch):
    # hydrostatic tank without any dissipation at 4x its stable time step (check_dt bypassed):
    # it blows up within the chunk; every frame before the failing step must be in the file.
    from jaxsph import params as P, scenes

    cfg, params, state = scenes.build("hydrostatic", dx=0.1, dtype="float64")
    params = P.replace(P.replace(params, "dt", 4.0 * float(params.dt)), "fluid.alpha", 0.0)
    monkeypatch.setattr(driver, "check_dt", lambda *a, **k: None)
    out = tmp_path / "blow.h5"
    meta = {"scene": "hydrostatic"}
    spf = 10
    with jio.FrameWriter(out, meta=meta, phases=cfg.phases, dim=cfg.dim) as w:
        with pytest.raises(SimulationError) as err:
            integrate.run(cfg, params, state, n_frames=40, steps_per_frame=spf, frames_per_chunk=40,
                          writer=w, progress=False)
    message = str(err.value)
    step = int(message.split("first at step ")[1].split()[0])
    kept = (step - 1) // spf
    assert kept >= 1 and f"{kept} frame(s) before it were written" in message
    data = jio.read(out)
    assert len(data["time"]) == kept
    for fields in data["particles"].values():
        for a in fields.values():
            assert a.shape[0] == kept and np.all(np.isfinite(a))


def _check_consistent(path):
    """Every reader agrees on the committed frame count F: /time, every particle field and series
    has at least F rows (io.read returns exactly F), the XDMF describes at most F frames (never one
    that is not committed), and the checkpoint is valid at a frame <= F."""
    data = jio.read(path)
    n = len(data["time"])
    assert np.all(np.diff(data["time"]) > 0)
    for fields in data["particles"].values():
        for a in fields.values():
            assert a.shape[0] == n and np.all(np.isfinite(a))
    for a in data["diagnostics"].values():
        assert a.shape[0] == n
    xdmf = path.with_suffix(".xdmf")
    if xdmf.exists():
        grids = [g for g in ET.parse(xdmf).getroot().iter("Grid") if g.get("GridType") == "Uniform"]
        groups = len(data["particles"])
        assert len(grids) <= n * groups
    ck = jio.read_checkpoint(path)
    assert ck is None or ck.frames <= n
    return n, ck


def _jaxsph(argv, env):
    return subprocess.Popen([sys.executable, "-c", "import sys; from jaxsph.cli import console_main; "
                             "sys.exit(console_main())", *argv], env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)


def _wait(cond, proc, limit=180.0, dt=0.02):
    t0 = time.monotonic()
    while not cond() and proc.poll() is None and time.monotonic() - t0 < limit:
        time.sleep(dt)


def test_killed_runs_leave_consistent_files_and_resume(tmp_path):
    # The jaxsph command in subprocesses, killed at random instants (seeded) once their file is in
    # place; the compilation cache (a fresh folder) lets every run after the first start at once.
    env = dict(os.environ, JAXSPH_CPU_DEVICES="1", JAXSPH_COMPILATION_CACHE=str(tmp_path / "cache"))
    run = ["run", "hydrostatic", "--set", "dx=0.1", "--set", "dtype=float64", "--set", "t_end=40",
           "--frames-per-chunk", "1", "--no-progress"]
    rng = np.random.default_rng(13)
    killed = []
    for k, sig in enumerate([signal.SIGKILL, signal.SIGTERM]):  # (SIGINT: while compiling, below)
        out = tmp_path / f"k{k}.h5"
        proc = _jaxsph(run + ["--frames", "4000", "--out", str(out)], env)
        _wait(out.exists, proc)  # its first chunk is committed
        time.sleep(rng.uniform(0.0, 1.0))
        proc.send_signal(sig)
        _, err = proc.communicate(timeout=120)
        assert proc.returncode == (-signal.SIGKILL if sig == signal.SIGKILL else 128 + sig), (sig, err)
        if sig != signal.SIGKILL:
            assert "interrupted" in err and "Traceback" not in err
        n, ck = _check_consistent(out)
        assert n >= 1 and ck is not None and not jio.partial_path(out).exists()
        assert jio.read(out)["particles"]["fluid"]["position"].dtype == np.float64  # --set dtype=float64
        killed.append((out, n))
    assert any((tmp_path / "cache").iterdir())

    # Ctrl-C while the rollout compiles (another plan: not in the cache): a clean exit 130, no file
    out = tmp_path / "compiling.h5"
    proc = _jaxsph(run + ["--frames", "3999", "--out", str(out)], env)
    proc.stdout.readline()  # the run's announcement: compilation starts right after it
    time.sleep(0.3)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 130 and "interrupted" in err and "Traceback" not in err, err
    assert not out.exists() and not jio.partial_path(out).exists()

    # the SIGKILLed file opens only in SWMR read mode (io.read does that) and resumes: the
    # continuation replaces it once its first chunk is committed; kill that one too
    out, n = killed[0]
    with h5py.File(out, "r", libver="latest", swmr=True) as f:
        assert f["time"].shape[0] == n
    proc = _jaxsph(["run", "--resume", str(out), "--no-progress"], env)
    _wait(jio.partial_path(out).exists, proc)
    _wait(lambda: not jio.partial_path(out).exists(), proc)  # the continuation is in place
    time.sleep(0.3)
    proc.send_signal(signal.SIGKILL)
    proc.communicate(timeout=120)
    n2, _ = _check_consistent(out)
    assert n2 > n
