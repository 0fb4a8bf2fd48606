"""Command line: ``jaxsph list | run | validate | bench``.

::

    jaxsph list
    jaxsph run dam_break --set dx=0.01 --set T_end=3 --out runs/db.h5
    jaxsph validate [SCENE ...] [--json] [--size ci|full]
    jaxsph bench [--sizes 5000,20000] [--steps N] [--dtype float32]

``--set key=value`` accepts the keys of the scene's ``DEFAULTS``; each value is parsed with
the type of its default (bool, int, float, str; ``None`` gives None). Bad input (an unknown
scene or key, a value that does not parse) prints one line to stderr and exits with status 2
(set ``JAXSPH_DEBUG=1`` for the traceback); a run that goes unstable exits with status 1.
"""
from __future__ import annotations

import argparse
import signal
import json
import os
import sys
import threading
import time
from pathlib import Path

import numpy as np

EXIT_OK, EXIT_FAIL, EXIT_USAGE = 0, 1, 2

_TRUE = {"1", "true", "yes", "on", "y", "t"}
_FALSE = {"0", "false", "no", "off", "n", "f"}


class UsageError(ValueError):
    """Bad command-line input; main() prints it to stderr and exits with status 2."""


# ---- --set parsing --------------------------------------------------------------------

def parse_value(text: str, default):
    """Parse ``text`` with the type of ``default`` (bool/int/float/str); ``None`` -> None.

    A key whose default is None takes a number if ``text`` parses as one, else the string.
    """
    if text.strip().lower() == "none":
        return None
    if isinstance(default, bool):  # before int: bool is an int subclass
        low = text.strip().lower()
        if low in _TRUE:
            return True
        if low in _FALSE:
            return False
        raise ValueError(f"expected a boolean (true/false), got {text!r}")
    if isinstance(default, int):
        try:
            return int(text)
        except ValueError:
            f = float(text)  # accept "3.0" and "1e3" for integers when exact
            if not f.is_integer():
                raise ValueError(f"expected an integer, got {text!r}") from None
            return int(f)
    if isinstance(default, float):
        return float(text)
    if default is None:
        for cast in (int, float):
            try:
                return cast(text)
            except ValueError:
                pass
        return text
    return text


def parse_sets(scene_name: str, defaults: dict, pairs) -> dict:
    """``["key=value", ...]`` -> overrides dict; unknown keys raise UsageError listing the valid ones."""
    out = {}
    for pair in pairs or ():
        key, sep, text = pair.partition("=")
        key = key.strip()
        if not sep or not key:
            raise UsageError(f"--set {pair!r}: expected key=value")
        if key not in defaults:
            raise UsageError(f"{scene_name}: unknown --set key {key!r}; valid: {sorted(defaults)}")
        try:
            out[key] = parse_value(text, defaults[key])
        except ValueError as e:
            raise UsageError(f"--set {key}={text}: {e}") from None
    return out


def _scene(name):
    from . import scenes

    try:
        return scenes.get(name)
    except ValueError as e:
        raise UsageError(str(e)) from None


def _first_line(doc) -> str:
    return (doc or "").strip().splitlines()[0].strip() if (doc or "").strip() else ""


# ---- list -----------------------------------------------------------------------------

def cmd_list(args, out=None) -> int:
    from . import scenes

    out = out or sys.stdout
    for name in scenes.names():
        mod = scenes.get(name)
        print(f"{name}: {_first_line(mod.__doc__)}", file=out)
        sets = " ".join(f"{k}={v!r}" if isinstance(v, str) else f"{k}={v}" for k, v in mod.DEFAULTS.items())
        print(f"    --set keys (defaults): {sets}", file=out)
    return EXIT_OK


# ---- run ------------------------------------------------------------------------------

def _run_plan(mod, cfg, params, overrides, n_frames=None):
    """:func:`jaxsph.runner.run_plan` with a bad ``--frames`` as a usage error."""
    from . import runner

    if n_frames is not None and n_frames < 1:
        raise UsageError(f"--frames {n_frames}: must be >= 1")
    return runner.run_plan(mod, cfg, params, overrides, n_frames)


def figure(cfg, frames: dict, series: dict, title: str = ""):
    """Figure: last-frame snapshot coloured by |v| (host side) and the scalar time series. With an
    inlet pool (frames["role"]) the parked fluid slots (role 2) are not drawn; a DEM disk is drawn
    as a circle from frames["dem_position"] (or, in awj_impact's frames, "abrasive_position" with
    the scene's radius)."""
    from matplotlib.figure import Figure

    from . import plotting
    from .state import PARKED

    has_series = bool(series)
    fig = Figure(figsize=(12, 4.5) if has_series else (6.5, 4.5), layout="constrained")
    ax1 = fig.add_subplot(1, 2, 1) if has_series else fig.add_subplot(1, 1, 1)
    position = np.asarray(frames["position"][-1])
    speed = np.linalg.norm(np.asarray(frames["velocity"][-1]), axis=-1)
    shown = np.asarray(frames["role"][-1]) != PARKED if "role" in frames else np.ones(len(position), bool)
    snap = {name: {"position": position[a:b][shown[a:b]], "|v| [m/s]": speed[a:b][shown[a:b]]}
            for name, (a, b) in cfg.phases.items()}
    t = np.asarray(frames["time"])
    plotting.plot_phases(snap, "|v| [m/s]" if "fluid" in snap else None, ax=ax1,
                         title=f"{title} t = {t[-1]:.4g} s".strip())
    ax1.set_xlabel("x [m]")
    ax1.set_ylabel("y [m]")
    if "dem_position" in frames:
        from matplotlib.patches import Circle

        xy = np.asarray(frames["dem_position"][-1])
        radii = np.asarray(frames["dem_radius"][-1]) if "dem_radius" in frames else np.full(len(xy), 2.0 * cfg.dx)
        for (x, y), r in zip(xy, radii):
            ax1.add_patch(Circle((x, y), r, fill=False, color="k", lw=1.2))
    elif cfg.n_dem and "abrasive_position" in frames:
        from matplotlib.patches import Circle

        x, y = np.asarray(frames["abrasive_position"][-1])
        ax1.add_patch(Circle((x, y), cfg.extra("radius", 2.0 * cfg.dx), fill=False, color="k", lw=1.2))
    if has_series:
        ax2 = fig.add_subplot(1, 2, 2)
        if "dem_velocity" in series:
            v = np.asarray(series["dem_velocity"])
            plotting.plot_series(t, {f"disk {i} v_y": v[:, i, 1] for i in range(min(v.shape[1], 8))}, ax=ax2,
                                 ylabel="DEM disk v_y [m/s]")
        elif "kinetic_energy" in series:
            plotting.plot_series(t, {"kinetic energy": series["kinetic_energy"]}, ax=ax2,
                                 ylabel="fluid kinetic energy [J/m]")
        else:
            plotting.plot_series(t, {k: v for k, v in series.items() if np.ndim(v) == 1}, ax=ax2)
    return fig


def cmd_run(args, out=None) -> int:
    import jax

    from . import diagnostics, driver, plotting, runner

    out = out or sys.stdout
    if args.frames_per_chunk < 1:
        raise UsageError(f"--frames-per-chunk {args.frames_per_chunk}: must be >= 1")
    if args.frames is not None and args.frames < 1:
        raise UsageError(f"--frames {args.frames}: must be >= 1")

    def announce(cfg, params, n_frames, spf, first_frame=0):
        counts = " + ".join(f"{b - a} {name}" for name, (a, b) in cfg.phases.items())
        if cfg.n_dem:
            counts += f" + {cfg.n_dem} DEM"
        what = (f"frames {first_frame + 1}-{n_frames} of {n_frames} x {spf} steps (resumed)" if first_frame else
                f"{n_frames} frames x {spf} steps = {n_frames * spf} steps")
        print(f"{cfg.name}: {counts} particles, dt = {float(params.dt):.4g} s, {what} "
              f"(t_end = {n_frames * spf * float(params.dt):.4g} s) on {jax.default_backend()}", file=out)
        out.flush()

    t0 = time.perf_counter()
    common = dict(frames_per_chunk=args.frames_per_chunk, progress=not args.no_progress, announce=announce)
    if args.resume is not None:
        if args.out is not None and Path(args.out) != Path(args.resume):
            raise UsageError(f"--out {args.out} with --resume {args.resume}: a resumed run continues its own file")
        if args.frames is not None or args.overwrite:
            raise UsageError("--frames / --overwrite: a resumed run keeps the file's plan and file")
        mod = _scene(args.scene) if args.scene else None
        overrides = parse_sets(args.scene, mod.DEFAULTS, args.set) if mod is not None else {}
        if args.set and mod is None:
            raise UsageError("--set with --resume needs the scene name (jaxsph run SCENE --resume FILE)")
        run = runner.resume(args.resume, scene=args.scene, overrides=overrides, **common)
    else:
        if not args.scene:
            raise UsageError("run: the scene name is missing (jaxsph list shows them)")
        mod = _scene(args.scene)
        overrides = parse_sets(args.scene, mod.DEFAULTS, args.set)
        run = runner.run_scene(args.scene, overrides, args.out, overwrite=args.overwrite, frames=args.frames,
                               **common)
    total_s = time.perf_counter() - t0
    res, path, cfg = run.result, run.path, run.cfg

    png = path.with_suffix(".png")
    # a scene may draw its own figure (awj_impact: the paper's Fig. 7 snapshots); else the generic one
    from . import scenes

    draw = getattr(scenes.SCENES.get(cfg.name), "figure", figure)
    fig = draw(cfg, res.frames, driver.split_frames(cfg, res.frames)[1], title=cfg.name)
    plotting.savefig(fig, png)

    steps = (run.n_frames - run.first_frame) * run.steps_per_frame
    print(f"wrote {path} ({path.with_suffix('.xdmf').name} for ParaView) and {png}", file=out)
    note = diagnostics.describe_bodies_out(cfg, res.state)
    if note:
        print(note, file=out)
    if res.timed_steps > 0:
        rate = cfg.n_fluid * res.timed_steps / res.wall_s
        print(f"throughput: {rate:.4g} fluid particle-steps/s ({cfg.n_sph * res.timed_steps / res.wall_s:.4g} "
              f"counting all SPH particles) over {res.timed_steps} steps on compiled code in {res.wall_s:.3g} s; "
              f"chunks that compiled {res.compile_s:.3g} s ({res.recomputed_chunks} recomputed after a "
              f"neighbour-list overflow); total {total_s:.3g} s", file=out)
    else:
        rate = cfg.n_fluid * steps / max(res.wall_s + res.compile_s, 1e-12)
        print(f"throughput: {rate:.4g} fluid particle-steps/s including compilation ({steps} steps in "
              f"{res.wall_s + res.compile_s:.3g} s: every chunk compiled); total {total_s:.3g} s", file=out)
    return EXIT_OK


# ---- validate -------------------------------------------------------------------------

def print_metrics_json(metrics, out=None) -> None:
    """One JSON object per metric, exactly the metric dict, one per line."""
    out = out or sys.stdout
    for m in metrics:
        print(json.dumps(m), file=out)


def _fmt(v) -> str:
    if isinstance(v, bool):
        return str(v)
    if isinstance(v, float):
        return f"{v:.4g}"
    return str(v)


def format_table(metrics) -> str:
    """Readable table of metric dicts."""
    cols = ["case", "metric", "value", "reference", "rel_error", "tolerance", "pass", "particles", "steps",
            "wall_s"]
    rows = [[("PASS" if m.get("pass") else "FAIL") if c == "pass" else _fmt(m.get(c, "")) for c in cols]
            for m in metrics]
    widths = [max(len(c), *(len(r[i]) for r in rows)) if rows else len(c) for i, c in enumerate(cols)]
    lines = ["  ".join(c.ljust(w) for c, w in zip(cols, widths)),
             "  ".join("-" * w for w in widths)]
    lines += ["  ".join(v.ljust(w) for v, w in zip(r, widths)) for r in rows]
    return "\n".join(lines)


def validation_exit_code(metrics, errors=()) -> int:
    """1 if any metric failed (or a scene raised), else 0."""
    return EXIT_FAIL if errors or any(not m.get("pass", False) for m in metrics) else EXIT_OK


def cmd_validate(args, out=None) -> int:
    from . import scenes
    from .driver import SimulationError

    out = out or sys.stdout
    names = args.scenes or scenes.names()
    mods = [(name, _scene(name)) for name in names]  # check every name before running anything
    metrics, errors = [], []
    for name, mod in mods:
        t0 = time.perf_counter()
        try:
            result = mod.validate(size=args.size)
        except SimulationError as e:
            errors.append(name)
            print(f"jaxsph validate: {name}: simulation failed: {e}", file=sys.stderr)
            continue
        metrics.extend(result)
        if args.json:
            print_metrics_json(result, out)
            out.flush()
        else:
            print(f"{name}: {len(result)} metric(s) in {time.perf_counter() - t0:.1f} s", file=sys.stderr)
    if not args.json:
        print(format_table(metrics), file=out)
        n_fail = sum(not m["pass"] for m in metrics)
        print(f"\n{len(metrics) - n_fail}/{len(metrics)} metrics pass"
              + (f"; scene(s) that failed to run: {', '.join(errors)}" if errors else ""), file=out)
    return validation_exit_code(metrics, errors)


# ---- bench ----------------------------------------------------------------------------

def cmd_bench(args, out=None) -> int:
    from . import bench

    return bench.run(args, out=out)


# ---- main -----------------------------------------------------------------------------

def build_parser() -> argparse.ArgumentParser:
    from . import __version__, bench

    parser = argparse.ArgumentParser(prog="jaxsph", description="Differentiable JAX SPH solver.")
    parser.add_argument("--version", action="version", version=f"jaxsph {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, metavar="{list,run,validate,bench}")

    p = sub.add_parser("list", help="scenes and their --set keys")
    p.set_defaults(func=cmd_list)

    p = sub.add_parser("run", help="run a scene, write SCENE.h5 + .xdmf + .png")
    p.add_argument("scene", nargs="?", help="scene name (optional with --resume: the file names it)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override a scene default (repeatable); see `jaxsph list`")
    p.add_argument("--out", default=None, help="output .h5 path (default: SCENE.h5 in the current folder); "
                   "an existing output is refused unless --overwrite")
    p.add_argument("--overwrite", action="store_true",
                   help="replace existing outputs (only once the new run has its first complete chunk)")
    p.add_argument("--resume", default=None, metavar="FILE.h5",
                   help="continue the run in FILE.h5 from its last complete chunk, with its own settings")
    p.add_argument("--frames", type=int, default=None,
                   help="number of output frames over the scene's run (default: the scene's plan)")
    p.add_argument("--frames-per-chunk", type=int, default=10, help="frames per compiled scan chunk")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_run)

    p = sub.add_parser("validate", help="run validation cases; exit 1 if any metric fails")
    p.add_argument("scenes", nargs="*", metavar="SCENE", help="default: all scenes")
    p.add_argument("--json", action="store_true", help="one JSON object per metric per line")
    p.add_argument("--size", choices=("ci", "full"), default="ci")
    p.set_defaults(func=cmd_validate)

    p = sub.add_parser("bench", help="dam-break throughput benchmark (JSON lines)")
    bench.add_arguments(p)
    p.set_defaults(func=cmd_bench)
    return parser


HOST_DEVICES_FLAG = "--xla_force_host_platform_device_count"


def use_cpu_cores(environ=None, warn=None) -> int:
    """Before JAX starts: one XLA host device per usable CPU core (``XLA_FLAGS``), so that the pair
    loops split their rows over the cores (physics.map_rows; XLA:CPU runs each loop on one
    thread). ``JAXSPH_CPU_DEVICES`` overrides the count (1: off); a device count already in
    ``XLA_FLAGS`` is left alone. Has no effect once JAX's backends have started. Returns the
    count asked for (0 if left alone). ``warn(message)`` is told when the count asked for exceeds
    the usable cores (the devices then share cores: 64 on 2 cores ran the hydrostatic tank 130x
    slower)."""
    env = os.environ if environ is None else environ
    flags = env.get("XLA_FLAGS", "")
    if HOST_DEVICES_FLAG in flags:
        return 0
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
    asked = env.get("JAXSPH_CPU_DEVICES", "").strip()
    if asked:
        if not (asked.isdigit() and int(asked) >= 1):  # "0", "-2", "two"
            raise ValueError(f"JAXSPH_CPU_DEVICES = {asked!r}: must be an integer >= 1")
        n = int(asked)
        if n > cores and warn is not None:
            warn(f"JAXSPH_CPU_DEVICES = {n} is more than the {cores} usable CPU core(s): the devices share "
                 f"cores and every step pays {n} partial loops and a {n}-way sum (much slower; use <= {cores})")
    else:
        n = cores
    if n > 1:
        env["XLA_FLAGS"] = f"{flags} {HOST_DEVICES_FLAG}={n}".strip()
    return n


CACHE_ENV = "JAXSPH_COMPILATION_CACHE"


def compilation_cache_dir(environ=None) -> Path | None:
    """Folder of JAX's persistent compilation cache for the ``jaxsph`` command: ``$JAXSPH_COMPILATION_CACHE``
    if set (``0``/``off``/``false``/``no``/empty: no cache), else ``$XDG_CACHE_HOME/jaxsph`` (default
    ``~/.cache/jaxsph``)."""
    env = os.environ if environ is None else environ
    value = env.get(CACHE_ENV)
    if value is not None:
        return None if value.strip().lower() in _FALSE | {""} else Path(value).expanduser()
    base = env.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "jaxsph"


def use_compilation_cache(path=None, environ=None) -> Path | None:
    """Switch on JAX's persistent compilation cache (before the first compilation), so that a second
    run of the same scene and sizes loads its compiled programs instead of compiling them again.
    ``path``: the folder (default :func:`compilation_cache_dir`). Returns the folder, or None when
    switched off. Also for notebooks: ``jaxsph.cli.use_compilation_cache()``."""
    import jax

    folder = Path(path) if path is not None else compilation_cache_dir(environ)
    if folder is None:
        return None
    folder.mkdir(parents=True, exist_ok=True)
    jax.config.update("jax_compilation_cache_dir", str(folder))
    # Every program, however quick to compile: a scene's many small host-side programs
    # (allocation, rates) add up to seconds.
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
    return folder


def _interrupt(signum, frame):
    """SIGINT and SIGTERM: a KeyboardInterrupt at the next Python instruction (a chunk's file
    write holds them until it is committed, jaxsph.io)."""
    raise KeyboardInterrupt(signal.Signals(signum).name)


SHUTDOWN_GRACE_S = 30.0  # default of JAXSPH_SHUTDOWN_GRACE


def _shutdown_grace() -> float:
    """Seconds an interrupted run may take to close its output (``JAXSPH_SHUTDOWN_GRACE``)."""
    text = os.environ.get("JAXSPH_SHUTDOWN_GRACE", "")
    try:
        grace = float(text) if text else SHUTDOWN_GRACE_S
    except ValueError:
        grace = -1.0
    if not grace > 0.0:
        raise UsageError(f"JAXSPH_SHUTDOWN_GRACE = {text!r}: must be a number of seconds > 0")
    return grace


def _hard_exit(signum, why: str):
    # os.write, not print: the main thread may be stuck holding sys.stderr's lock
    os.write(2, f"jaxsph: interrupted; {why}\n".encode())
    os._exit(128 + signum)


def console_main() -> int:
    """The ``jaxsph`` command: SIGTERM handled like SIGINT, :func:`use_cpu_cores`, the persistent
    compilation cache, then :func:`main`. (``main`` itself leaves the environment alone, so calling
    it from Python, e.g. in tests, changes no device count.) An interrupt exits with status
    128 + signal number (130 for Ctrl-C, 143 for SIGTERM) once the output file is closed, without
    the interpreter's teardown (which can crash while XLA's threads still run).

    The exit is bounded: if closing takes longer than ``JAXSPH_SHUTDOWN_GRACE`` seconds (30 by
    default), or a second interrupt comes, the process exits at once with the same status. That
    loses nothing a SIGKILL would not: every chunk is committed to the file before the next one
    starts and a chunk's write holds the signals (jaxsph.io). Why: the KeyboardInterrupt lands at
    whatever Python instruction runs next, possibly inside a library holding a lock that the
    shutdown then waits on; a SIGTERMed test run once hung there for 120 s (not reproduced in 28
    tries, idle or loaded)."""
    got = {}
    try:
        grace = _shutdown_grace()
    except UsageError as e:
        print(f"jaxsph: error: {e}", file=sys.stderr)
        return EXIT_USAGE

    def interrupt(signum, frame):
        if "signal" in got:
            _hard_exit(got["signal"], "a second interrupt: exiting without closing the output")
        got["signal"] = signum
        timer = threading.Timer(grace, _hard_exit, (signum, f"the output did not close within {grace:g} s "
                                                            "(JAXSPH_SHUTDOWN_GRACE): exiting without it; "
                                                            "every committed chunk is in the file"))
        timer.daemon = True
        timer.start()
        _interrupt(signum, frame)

    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, interrupt)
    try:
        try:
            use_cpu_cores(warn=lambda m: print(f"jaxsph: warning: {m}", file=sys.stderr))
        except ValueError as e:
            print(f"jaxsph: error: {e}", file=sys.stderr)
            return EXIT_USAGE
        try:
            use_compilation_cache()
        except (OSError, ValueError) as e:  # an unwritable cache folder costs time, not the run
            print(f"jaxsph: warning: no compilation cache ({e})", file=sys.stderr)
        status, told = main(), True  # main prints its own "interrupted"
    except KeyboardInterrupt:
        status, told = 130, False
    if got:  # interrupted, wherever it landed (an import can swallow a KeyboardInterrupt)
        if not (told and status == 130):
            print("jaxsph: interrupted", file=sys.stderr)
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(128 + got["signal"])
    return status


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return args.func(args)
    except UsageError as e:
        print(f"jaxsph {args.command}: error: {e}", file=sys.stderr)
        return EXIT_USAGE
    except (ValueError, FileExistsError) as e:  # scene builders, config validation, outputs that exist
        if os.environ.get("JAXSPH_DEBUG"):
            raise
        print(f"jaxsph {args.command}: error: {e}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        print("jaxsph: interrupted", file=sys.stderr)
        return 130
    except Exception as e:  # noqa: BLE001 - SimulationError and friends: one clean line
        from .driver import SimulationError

        if isinstance(e, SimulationError):
            print(f"jaxsph {args.command}: simulation failed: {e}", file=sys.stderr)
            return EXIT_FAIL
        raise


if __name__ == "__main__":
    sys.exit(console_main())
