"""The command line: list, run, validate's output and exit status, argument errors.

Commands run in-process through ``jaxsph.cli.main(argv)`` (compilation is shared with the rest
of the session); one test checks ``python -m jaxsph.cli`` in a subprocess.
"""
import json
import os
import signal
import math
import subprocess
import sys
import time

import pytest

from jaxsph import cli, io as jio, scenes

HYDRO_KEYS = set(scenes.get("hydrostatic").DEFAULTS)


def test_list_names_every_scene_and_its_keys(capsys):
    assert cli.main(["list"]) == 0
    out = capsys.readouterr().out
    for name in scenes.names():
        mod = scenes.get(name)
        assert f"{name}: " in out
        assert mod.__doc__.strip().splitlines()[0] in out
        for key in mod.DEFAULTS:
            assert f"{key}=" in out


@pytest.mark.parametrize("argv", [["run", "no_such_scene"], ["validate", "no_such_scene"],
                                  ["validate", "hydrostatic", "no_such_scene"]])
def test_unknown_scene_lists_valid_scenes(argv, capsys):
    assert cli.main(argv) == 2
    err = capsys.readouterr().err
    assert "no_such_scene" in err and "Traceback" not in err
    for name in scenes.names():
        assert name in err


def test_unknown_set_key_lists_valid_keys(capsys):
    assert cli.main(["run", "hydrostatic", "--set", "bogus=1", "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert "bogus" in err and "Traceback" not in err
    for key in HYDRO_KEYS:
        assert key in err


@pytest.mark.parametrize("pair", ["dx", "=3", "dx=abc", "layers=2.5", "lid=maybe"])
def test_malformed_set_values_exit_2(pair, capsys):
    scene = "dam_break" if pair.startswith("lid") else "hydrostatic"
    assert cli.main(["run", scene, "--set", pair, "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert err.strip() and "Traceback" not in err


def test_bad_frame_options_exit_2(capsys):
    assert cli.main(["run", "hydrostatic", "--frames-per-chunk", "0", "--no-progress"]) == 2
    assert cli.main(["run", "hydrostatic", "--set", "dx=0.1", "--frames", "0", "--no-progress"]) == 2
    assert "Traceback" not in capsys.readouterr().err


def test_unstable_run_exits_1_with_the_message(monkeypatch, tmp_path, capsys):
    from jaxsph import SimulationError, driver

    def unstable(*args, **kwargs):
        raise SimulationError("hydrostatic: non-finite value first at step 7, particle 3 (fluid #3)")

    monkeypatch.setattr(driver, "run", unstable)
    out = tmp_path / "u.h5"
    assert cli.main(["run", "hydrostatic", "--set", "dx=0.1", "--out", str(out), "--no-progress"]) == 1
    err = capsys.readouterr().err
    assert "step 7" in err and str(out) in err and "Traceback" not in err


def test_invalid_value_from_builder_exits_2(capsys):
    # parses (str default) but the config rejects it: the builder's ValueError is printed cleanly
    assert cli.main(["run", "hydrostatic", "--set", "eos=no_such_eos", "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert "no_such_eos" in err and "Traceback" not in err


@pytest.mark.parametrize("text, default, expected", [
    ("0.05", 0.02, 0.05), ("1", 0.02, 1.0), ("3", 3, 3), ("4.0", 3, 4), ("1e3", 3, 1000),
    ("true", False, True), ("False", True, False), ("0", True, False), ("molteni", None, "molteni"),
    ("None", "molteni", None), ("none", 0.1, None), ("1e-4", None, 1e-4), ("7", None, 7),
    ("tait", "linear", "tait"),
])
def test_parse_value_uses_the_default_type(text, default, expected):
    got = cli.parse_value(text, default)
    assert got == expected and type(got) is type(expected)


def test_parse_sets():
    defaults = scenes.get("dam_break").DEFAULTS
    got = cli.parse_sets("dam_break", defaults, ["dx=0.04", "lid=false", "density_diffusion=None", "T_end=2"])
    assert got == {"dx": 0.04, "lid": False, "density_diffusion": None, "T_end": 2.0}
    assert isinstance(got["T_end"], float)
    with pytest.raises(cli.UsageError, match="valid"):
        cli.parse_sets("dam_break", defaults, ["nope=1"])


def test_run_plan_passes_plan_keys_and_frames():
    mod = scenes.get("dam_break")
    cfg, params, _ = mod.build(dx=0.1)
    assert cli._run_plan(mod, cfg, params, {"T_end": 1.0, "dx": 0.1}) == mod.run_plan(cfg, params, T_end=1.0)
    nf, spf = mod.run_plan(cfg, params, T_end=1.0)
    nf2, spf2 = cli._run_plan(mod, cfg, params, {"T_end": 1.0}, n_frames=2)
    assert nf2 == 2 and abs(nf2 * spf2 - nf * spf) <= nf2
    with pytest.raises(cli.UsageError):
        cli._run_plan(mod, cfg, params, {}, n_frames=0)


def test_run_hydrostatic_writes_h5_xdmf_png(tmp_path, capsys):
    out = tmp_path / "tmp" / "x.h5"
    assert {"dx", "t_end"} <= HYDRO_KEYS
    argv = ["run", "hydrostatic", "--set", "dx=0.05", "--set", "t_end=0.2", "--out", str(out), "--no-progress"]
    assert cli.main(argv) == 0
    stdout = capsys.readouterr().out
    for suffix in (".h5", ".xdmf", ".png"):
        path = out.with_suffix(suffix)
        assert path.is_file() and path.stat().st_size > 0, path
        assert str(path) in stdout or path.name in stdout
    assert out.with_suffix(".png").read_bytes()[:4] == b"\x89PNG"
    assert "particle-steps/s" in stdout

    data = jio.read(out)
    cfg, params, _ = scenes.build("hydrostatic", dx=0.05)
    n_frames, _ = scenes.get("hydrostatic").run_plan(cfg, params, t_end=0.2)
    assert len(data["time"]) == n_frames > 0
    assert set(data["particles"]) == {"fluid", "wall"}
    assert data["particles"]["fluid"]["position"].shape == (n_frames, cfg.n_fluid, 2)
    assert data["particles"]["wall"]["density"].shape == (n_frames, cfg.n_wall)
    assert data["diagnostics"]["kinetic_energy"].shape == (n_frames,)
    meta = data["meta"]
    assert meta["scene"] == "hydrostatic" and meta["overrides"] == {"dx": 0.05, "t_end": 0.2}
    assert meta["version"] and meta["config"]["n_fluid"] == cfg.n_fluid


FAKE_METRICS = [
    {"case": "fake", "metric": "error_a", "value": 0.01, "reference": 0.0, "rel_error": 0.01, "tolerance": 0.03,
     "pass": True, "particles": 200, "steps": 1000, "wall_s": 1.5, "source": "made up"},
    {"case": "fake", "metric": "count_b", "value": 3.0, "reference": 0, "rel_error": 3.0, "tolerance": 0,
     "pass": False, "particles": 200, "steps": 1000, "wall_s": 1.5, "source": "made up, extra key",
     "extra": [1, 2]},
]


def test_print_metrics_json_one_object_per_line(capsys):
    cli.print_metrics_json(FAKE_METRICS)
    lines = capsys.readouterr().out.splitlines()
    assert [json.loads(line) for line in lines] == FAKE_METRICS
    assert lines == [json.dumps(m) for m in FAKE_METRICS]


def test_table_and_exit_code():
    table = cli.format_table(FAKE_METRICS)
    assert "PASS" in table and "FAIL" in table and "error_a" in table and "count_b" in table
    assert cli.validation_exit_code(FAKE_METRICS[:1]) == 0
    assert cli.validation_exit_code(FAKE_METRICS) == 1
    assert cli.validation_exit_code(FAKE_METRICS[:1], errors=["fake"]) == 1
    assert cli.validation_exit_code([]) == 0


@pytest.mark.parametrize("metrics, status", [(FAKE_METRICS[:1], 0), (FAKE_METRICS, 1)])
@pytest.mark.parametrize("as_json", [True, False])
def test_validate_command_with_a_fake_scene(monkeypatch, capsys, metrics, status, as_json):
    calls = []

    def fake_validate(size="ci"):
        calls.append(size)
        return [dict(m) for m in metrics]

    monkeypatch.setattr(scenes.get("hydrostatic"), "validate", fake_validate)
    argv = ["validate", "hydrostatic", "--size", "full"] + (["--json"] if as_json else [])
    assert cli.main(argv) == status
    assert calls == ["full"]
    out = capsys.readouterr().out
    if as_json:
        assert [json.loads(line) for line in out.splitlines()] == metrics
    else:
        assert "error_a" in out and f"{sum(m['pass'] for m in metrics)}/{len(metrics)} metrics pass" in out


def test_validate_counts_a_simulation_error_as_failure(monkeypatch, capsys):
    from jaxsph import SimulationError

    def broken(size="ci"):
        raise SimulationError("hydrostatic: non-finite value first at step 3")

    monkeypatch.setattr(scenes.get("hydrostatic"), "validate", broken)
    assert cli.main(["validate", "hydrostatic", "--json"]) == 1
    captured = capsys.readouterr()
    assert captured.out == "" and "non-finite" in captured.err


@pytest.mark.parametrize("argv", [["bench", "--sizes", "abc"], ["bench", "--sizes", "0"],
                                  ["bench", "--steps", "0"]])
def test_bench_argument_errors_exit_2(argv, capsys):
    assert cli.main(argv) == 2
    assert "Traceback" not in capsys.readouterr().err


BENCH_KEYS = {"case", "particles", "total_particles", "steps", "wall_s", "compile_s", "particle_steps_per_s",
              "dtype", "backend", "device", "K", "rebuilds", "forces_ms_per_step", "rebuild_ms"}


def test_bench_tiny_case_prints_one_json_line(capsys):
    # 200 fluid particles (dx = 0.1 L), 5 steps per chunk: checks the record, not the speed
    assert cli.main(["bench", "--sizes", "200", "--steps", "5", "--force-calls", "2", "--rebuild-calls", "2"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert len(lines) == 1
    record = json.loads(lines[0])
    assert BENCH_KEYS <= set(record)
    assert record["case"] == "dam_break" and record["particles"] == 200 and record["steps"] == 5
    assert record["total_particles"] > record["particles"] and record["dtype"] == "float32"
    assert record["wall_s"] > 0 and record["particle_steps_per_s"] == pytest.approx(200 * 5 / record["wall_s"],
                                                                                     rel=1e-2)
    assert record["K"] > 0 and record["rebuilds"] >= 0 and record["forces_ms_per_step"] > 0
    assert record["rebuild_ms"] > 0 and "error" not in record and "overflow" not in record


def test_bench_dx_for_sizes():
    from jaxsph import bench

    assert [round(bench.dx_for(n), 6) for n in (5000, 20000, 80000)] == [0.02, 0.01, 0.005]


def test_module_entry_point():
    # one subprocess (importing jax dominates): `python -m jaxsph.cli` reaches main and exits cleanly
    proc = subprocess.run([sys.executable, "-m", "jaxsph.cli", "run", "nope"], capture_output=True, text=True,
                          timeout=300)
    assert proc.returncode == 2, proc.stderr
    assert "valid" in proc.stderr and "Traceback" not in proc.stderr
    for name in scenes.names():
        assert name in proc.stderr


def test_ci_runs_exactly_the_readme_test_command():
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    ci = [line for line in (root / ".ci" / "run").read_text().splitlines()
          if line.strip() and not line.startswith("#")]
    readme = (root / "README.md").read_text()
    command = ci[-1]
    assert "pytest" in command and "pip install -e \".[test]\"" in command
    assert f"\n{command}\n" in readme, command
    assert "set -euo pipefail" in ci


def test_device_count_above_the_cores_warns():
    import os

    cores = len(os.sched_getaffinity(0))
    told = []
    env = {"JAXSPH_CPU_DEVICES": str(cores + 62)}
    assert cli.use_cpu_cores(env, warn=told.append) == cores + 62
    assert len(told) == 1 and f"JAXSPH_CPU_DEVICES = {cores + 62}" in told[0] and f"{cores} usable" in told[0]
    told.clear()
    assert cli.use_cpu_cores({"JAXSPH_CPU_DEVICES": str(cores)}, warn=told.append) == cores and not told


def test_compilation_cache_folder(tmp_path):
    from pathlib import Path

    assert cli.compilation_cache_dir({"XDG_CACHE_HOME": str(tmp_path)}) == tmp_path / "jaxsph"
    assert cli.compilation_cache_dir({cli.CACHE_ENV: str(tmp_path / "c")}) == tmp_path / "c"
    for off in ("0", "off", "false", "no", ""):
        assert cli.compilation_cache_dir({cli.CACHE_ENV: off}) is None
    assert cli.compilation_cache_dir({"HOME": "/nowhere"}).name == "jaxsph"
    assert isinstance(cli.compilation_cache_dir({}), Path)


def test_run_refuses_existing_outputs_and_bad_suffix(tmp_path, capsys):
    (tmp_path / "x.png").write_bytes(b"mine")
    assert cli.main(["run", "hydrostatic", "--set", "dx=0.1", "--out", str(tmp_path / "x.h5"), "--no-progress"]) == 2
    assert cli.main(["run", "hydrostatic", "--set", "dx=0.1", "--out", str(tmp_path / "y.txt"), "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert "x.png" in err and "--overwrite" in err and "must end in .h5" in err and "Traceback" not in err
    assert (tmp_path / "x.png").read_bytes() == b"mine" and not (tmp_path / "x.h5").exists()
    assert cli.main(["run", "--resume", str(tmp_path / "none.h5"), "--no-progress"]) == 2
    assert cli.main(["run", "--no-progress"]) == 2
    assert "no such file" in capsys.readouterr().err


def test_bench_solid_case_and_bad_cases(capsys):
    # the rings at dx = 5 mm (a few hundred particles), 3 steps a chunk: checks the record, not the speed
    assert cli.main(["bench", "--cases", "colliding_rings", "--set", "dx=5e-3", "--steps", "3",
                     "--force-calls", "1"]) == 0
    record = json.loads(capsys.readouterr().out.splitlines()[-1])
    assert record["case"] == "colliding_rings" and record["steps"] == 3 and record["particles"] > 0
    assert record["particle_steps_per_s"] == pytest.approx(record["particles"] * 3 / record["wall_s"], rel=1e-2)
    assert record["forces_ms_per_step"] > 0 and "error" not in record
    # each active stage timed alone on its real input in a compiled loop, less the empty loop
    from jaxsph import physics, scenes

    cfg, _, _ = scenes.build("colliding_rings", dx=5e-3)
    assert list(record["stage_ms"]) == list(physics.active_stages(cfg))
    assert all(math.isfinite(v) for v in record["stage_ms"].values()) and record["stage_ms"]["solid"] > 0
    assert record["rhs_ms"] > 0
    assert cli.main(["bench", "--cases", "nope"]) == 2
    assert cli.main(["bench", "--cases", "colliding_rings", "--set", "bogus=1"]) == 2
    assert "valid" in capsys.readouterr().err


# A run whose shutdown never finishes (a stand-in for an interrupt that lands inside a library
# holding a lock the shutdown waits on): console_main must still exit, with 128 + the signal.
_STUCK_SHUTDOWN = """
import sys, time
from jaxsph import cli
def stuck(argv=None):
    try:
        print("ready", flush=True)
        time.sleep(300)
    except KeyboardInterrupt:
        time.sleep(300)
cli.main = stuck
sys.exit(cli.console_main())
"""


@pytest.mark.parametrize("second", [None, signal.SIGINT], ids=["grace_runs_out", "second_interrupt"])
def test_an_interrupt_whose_shutdown_hangs_still_exits(second):
    grace = 1.0 if second is None else 120.0
    env = dict(os.environ, JAXSPH_CPU_DEVICES="1", JAXSPH_SHUTDOWN_GRACE=str(grace))
    proc = subprocess.Popen([sys.executable, "-c", _STUCK_SHUTDOWN], env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    assert proc.stdout.readline().strip() == "ready"
    t0 = time.monotonic()
    proc.send_signal(signal.SIGTERM)
    if second is not None:
        time.sleep(0.3)
        proc.send_signal(second)
    _, err = proc.communicate(timeout=60)
    waited = time.monotonic() - t0
    assert proc.returncode == 128 + signal.SIGTERM, err
    assert "interrupted" in err and "Traceback" not in err, err
    if second is None:
        assert "did not close within 1 s" in err and grace <= waited < grace + 20.0, (waited, err)
    else:
        assert "second interrupt" in err and waited < 20.0, (waited, err)


@pytest.mark.parametrize("text", ["0", "-3", "soon"])
def test_bad_shutdown_grace_exits_2(text, monkeypatch, capsys):
    monkeypatch.setenv("JAXSPH_SHUTDOWN_GRACE", text)
    assert cli.console_main() == cli.EXIT_USAGE
    assert f"JAXSPH_SHUTDOWN_GRACE = {text!r}" in capsys.readouterr().err
