"""The ``jwet`` command line.

    jwet run [--theta 120] [--phi0 0.77] [--scene tiny] [--ca 0.5] [--out DIR] ...
    jwet run --restart DIR/checkpoint.h5 [--max-steps N] [--out DIR2]
    jwet pack --phi0 0.77 [--scene small] [--seed 0] [--out packing.h5]
    jwet info FILE          what a jwet file holds
    jwet upgrade FILE       convert a schema-1 checkpoint to the current schema
    jwet scenes

Every value and every input file is checked before JAX is imported (one line naming the
value, its range and where it came from; :mod:`jwet.validate`), and nothing is created for
a refused command. Turns on float64 at start (the library itself only checks it).

Exit codes (:class:`jwet.status.ExitCode`): 0 done (breakthrough, or the step cap asked
for); 2 refused input, or a run that failed (its record is written, status ``failed`` with
the reason); 3 stopped by SIGINT/SIGTERM (the record of the completed steps is written);
130 aborted by a second signal (nothing more written; files being written are removed, the
previous checkpoint stays).

Other modules add subcommands with :func:`register_command`.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import signal
import sys
import threading
import time
from pathlib import Path

from jwet import compile_cache
from jwet.status import ExitCode

# jwet.validate imports numpy (whose BLAS starts threads): imported inside the functions, so
# that main() can block the signals while the process still has a single thread


def _os_threads() -> int:
    """Threads of this process (Linux: /proc; elsewhere a guess from what is imported)."""
    try:
        return len(os.listdir("/proc/self/task"))
    except OSError:
        return 1 if not ({"numpy", "jax"} & set(sys.modules)) else 2


_SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGUSR2)


def _block_signals_if_alone():
    """Block SIGINT/SIGTERM (and the waiter's SIGUSR2) while this process has one thread, so
    that every thread started later (BLAS, XLA) blocks them too and :class:`SignalGuard`'s
    waiting thread takes them all. Returns the previous mask, or None when not done."""
    if not hasattr(signal, "pthread_sigmask") or threading.current_thread() is not threading.main_thread():
        return None
    if _os_threads() != 1:
        return None
    return signal.pthread_sigmask(signal.SIG_BLOCK, _SIGNALS)

#: Extra subcommands: (name, help, add_arguments(parser), func(args) -> int).
_EXTRA_COMMANDS: list = []


def register_command(name: str, help: str, add_arguments, func) -> None:
    """Add ``jwet NAME``: ``add_arguments(parser)`` declares its options, ``func(args)`` runs it
    and returns the exit code. Import heavy modules inside ``func`` (the checks come first)."""
    _EXTRA_COMMANDS.append((name, help, add_arguments, func))


def _enable_x64():
    os.environ.setdefault("JAX_ENABLE_X64", "1")
    import jax

    jax.config.update("jax_enable_x64", True)


# --------------------------------------------------------------------------------------
# signals


class SignalGuard:
    """SIGINT/SIGTERM during a command, by phase.

    ``setup``: the first signal interrupts (KeyboardInterrupt: nothing is written but what is
    complete). ``run``: the first signal asks the run to stop after the current coupling step
    (:attr:`stop_requested`), the record is then written. ``write``: the first signal is noted
    and the write completes. In every phase a second signal aborts at once (exit 130),
    removing the temporary files of writes in progress in ``out_dir``.

    In a fresh process (JAX not yet imported) the signals are blocked in every thread and
    taken by a waiting thread, so that a second signal ends the process even while the main
    thread is inside a compiled call that does not return. Otherwise (JAX already imported,
    e.g. ``main()`` called from Python) ordinary Python handlers, which run between bytecodes.
    """

    SIGNALS = (signal.SIGINT, signal.SIGTERM)

    def __init__(self, out_dir: Path | None = None, on_abort=None):
        self.out_dir = out_dir
        self.on_abort = on_abort      # called on abort, after the partial files are removed (e.g. an empty folder)
        self._mask = None
        self.phase = "setup"
        self.count = 0
        self.stop_requested = False
        self._saved = {}
        self._waiter = None
        self._lock = threading.Lock()

    def stop(self) -> bool:
        return self.stop_requested

    def _say(self, text):
        try:
            os.write(2, f"\njwet: {text}\n".encode())
        except OSError:
            pass

    def on_signal(self, signum, *, from_waiter=False):
        with self._lock:
            self.count += 1
            n = self.count
        name = signal.Signals(signum).name
        if n >= 2:
            self.abort(name)
        if self.phase == "setup":
            self._say(f"{name} during set-up: stopping (send it again to abort)")
            if from_waiter:
                import _thread

                _thread.interrupt_main()
                return
            raise KeyboardInterrupt
        self.stop_requested = True
        if self.phase == "run":
            self._say(f"{name}: stopping after this coupling step and writing the record (send it again to abort)")
        else:
            self._say(f"{name}: finishing the write of the record (send it again to abort)")

    def abort(self, name="signal"):
        removed = 0
        if self.out_dir is not None and self.out_dir.is_dir():
            for tmp in self.out_dir.glob(f".*.tmp-{os.getpid()}"):
                with contextlib.suppress(OSError):
                    tmp.unlink()
                    removed += 1
        gone = False
        if self.on_abort is not None:
            with contextlib.suppress(Exception):
                gone = bool(self.on_abort())
        where = ""
        if self.out_dir is not None:
            where = (f"; the empty folder {self.out_dir} was removed" if gone
                     else f"; complete files in {self.out_dir} are kept")
        self._say(f"{name} again: aborted; nothing more written"
                  + (f" ({removed} partial file(s) removed)" if removed else "") + where)
        os._exit(int(ExitCode.ABORTED))

    def __enter__(self):
        if threading.current_thread() is not threading.main_thread():
            return self
        blocked = hasattr(signal, "pthread_sigmask") and set(_SIGNALS) <= signal.pthread_sigmask(signal.SIG_BLOCK, [])
        if not blocked:
            self._mask = _block_signals_if_alone()
            blocked = self._mask is not None
        if blocked:
            quit_sig = signal.SIGUSR2
            waited = set(_SIGNALS)

            def wait():
                while True:
                    sig = signal.sigwait(waited)
                    if sig == quit_sig:
                        return
                    try:
                        self.on_signal(sig, from_waiter=True)
                    except BaseException:   # noqa: BLE001 - never let the waiter die
                        pass

            self._waiter = threading.Thread(target=wait, name="jwet-signals", daemon=True)
            self._waiter.start()
        # Python handlers too: where JAX was imported first some threads do not block the
        # signals; and a disposition inherited as "ignore" would discard them unseen
        for sig in self.SIGNALS:
            self._saved[sig] = signal.signal(sig, lambda s, f: self.on_signal(s))
        return self

    def __exit__(self, *exc):
        if self._waiter is not None:
            signal.pthread_kill(self._waiter.ident, signal.SIGUSR2)
            self._waiter.join(timeout=5)
            self._waiter = None
        if self._mask is not None:
            signal.pthread_sigmask(signal.SIG_SETMASK, self._mask)
            self._mask = None
        for sig, handler in self._saved.items():
            signal.signal(sig, handler)
        self._saved = {}
        return False


# --------------------------------------------------------------------------------------
# output places


def _check_writable_dir(path: Path, flag: str) -> None:
    """Refuse a folder that cannot be created or written (before any work is done)."""
    from jwet.validate import InputError

    if path.exists() and not path.is_dir():
        raise InputError(f"{flag} {str(path)!r} is a file, not a folder")
    parent = path
    while not parent.exists():
        parent = parent.parent
    if not parent.is_dir():
        raise InputError(f"{flag} {str(path)!r}: {str(parent)!r} is a file, so the folder cannot be made")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise InputError(f"{flag} {str(path)!r}: {str(parent)!r} is not writable")


def _check_new_file(path: Path, flag: str, overwrite: bool) -> None:
    from jwet.validate import InputError

    if path.is_dir():
        raise InputError(f"{flag} {str(path)!r} is a folder, not a file name")
    if path.exists() and not overwrite:
        raise InputError(f"{flag} {str(path)!r} exists; choose another name or add --overwrite")
    parent = path.parent if str(path.parent) else Path(".")
    try:
        _check_writable_dir(parent, flag)
    except InputError as err:            # name the path given, not only its folder
        raise InputError(f"{flag} {str(path)!r}: {str(err).removeprefix(f'{flag} ')}") from None


_RUN_FILES = ("run.h5", "checkpoint.h5")


def _fresh_dir(base: Path) -> Path:
    """``base``, or ``base_2``, ``base_3``… the first that does not exist."""
    if not base.exists():
        return base
    k = 2
    while Path(f"{base}_{k}").exists():
        k += 1
    return Path(f"{base}_{k}")


class _OutDir:
    """The output folder of a run: made only when the run starts, removed again when the run
    ends without writing anything into it."""

    def __init__(self, path: Path):
        self.path = path
        self.created = False

    def make(self):
        if not self.path.exists():
            self.path.mkdir(parents=True)
            self.created = True

    def cleanup_if_empty(self):
        if self.created and self.path.is_dir() and not any(self.path.iterdir()):
            self.path.rmdir()
            return True
        return False


# --------------------------------------------------------------------------------------
# checks of the values (no JAX)


def _check_phi0(phi0, source):
    from jwet.scene import check_phi0

    check_phi0(phi0, source=source, warn=True)


def _warn(message):
    print(f"jwet: warning: {message}", file=sys.stderr, flush=True)


@contextlib.contextmanager
def _warnings_to_stderr():
    import warnings

    from jwet.validate import OutsideCheckedRangeWarning

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", OutsideCheckedRangeWarning)
        yield
    for w in caught:
        if issubclass(w.category, OutsideCheckedRangeWarning):
            _warn(str(w.message))
        else:
            warnings.showwarning(w.message, w.category, w.filename, w.lineno)


_RUN_DEFAULTS = dict(theta=120.0, phi0=0.77, scene="tiny", seed=0, ca=0.5, invasions_per_step=1, frozen=False)


def _check_run_args(args) -> dict:
    """Check every value and input file of ``jwet run`` (no JAX). Returns the plan:
    {mode, scene, phi0, theta, ca, out, ...}."""
    from jwet.validate import InputError, check_int, check_range

    given = {k: getattr(args, k) for k in _RUN_DEFAULTS if getattr(args, k) is not None}
    check_int("--max-steps", args.max_steps, 1, None, source="the command line")
    check_int("--checkpoint-every", args.checkpoint_every, 0, None, source="the command line")
    if args.restart:
        clash = [k for k in given]
        if args.packing:
            clash.append("packing")
        if clash:
            flags = ", ".join("--" + k.replace("_", "-") for k in clash)
            raise InputError(f"{flags} cannot be given with --restart: a restart continues the checkpoint's run "
                             "with its own scene, packing, fluid and options (only --max-steps, "
                             "--checkpoint-every and --out apply)")
        info = _check_checkpoint(args.restart)
        if args.max_steps <= info["step"]:
            raise InputError(f"--max-steps {args.max_steps} is not beyond the checkpoint's coupling step "
                             f"{info['step']}: nothing to run (--max-steps counts the steps of the whole run)")
        ck = Path(args.restart)
        out = Path(args.out) if args.out else _fresh_dir(ck.parent / f"restart_step{info['step']}")
        plan = dict(mode="restart", scene=info["scene"], phi0=info["phi0"], theta=info["fluid"]["contact_angle"],
                    checkpoint=info, out=out)
    else:
        a = {**_RUN_DEFAULTS, **given}
        check_range("--theta", a["theta"], 0.0, 180.0, lo_open=True, hi_open=True, unit="deg",
                    source="the command line")
        check_range("--ca", a["ca"], 0.0, None, lo_open=True, source="the command line; Ca* <= 0 is an injection rate Q <= 0, which cannot invade")
        check_int("--seed", a["seed"], 0, None, source="the command line")
        check_int("--invasions-per-step", a["invasions_per_step"], 1, None, source="the command line")
        if args.packing:
            clash = [k for k in ("phi0", "scene", "seed") if k in given]
            if clash:
                flags = ", ".join("--" + k for k in clash)
                raise InputError(f"{flags} cannot be given with --packing: the packing file fixes its scene, "
                                 "phi0 and seed")
            info = _check_packing(args.packing)
            scene, phi0 = info["scene"], info["phi0"]
        else:
            from jwet.scene import load_scene

            scene = load_scene(a["scene"])
            phi0 = a["phi0"]
            _check_phi0(phi0, "--phi0")
        out = Path(args.out) if args.out else Path(f"run_{scene.name}_theta{a['theta']:g}_phi{phi0:.2f}")
        plan = {**a, "mode": "packing" if args.packing else "pack", "scene": scene, "phi0": phi0, "out": out}
    out = plan["out"]
    _check_writable_dir(out, "--out")
    if out.is_dir() and not args.overwrite:
        held = [n for n in _RUN_FILES if (out / n).exists()]
        if held:
            raise InputError(f"--out {str(out)!r} already holds a run ({', '.join(held)}); choose another folder "
                             "(a restart writes beside its checkpoint by default) or add --overwrite")
    return plan


def _check_checkpoint(path):
    from jwet import io

    with _warnings_to_stderr():
        return io.check_checkpoint_file(path, source="--restart")


def _check_packing(path):
    from jwet import io

    with _warnings_to_stderr():
        info = io.check_packing_file(path, source="--packing")
        _check_phi0(info["phi0"], f"--packing {path!r}")
    return info


# --------------------------------------------------------------------------------------
# commands


def cmd_pack(args) -> int:
    from jwet.scene import load_scene
    from jwet.validate import check_int, check_range

    with _warnings_to_stderr():
        _check_phi0(args.phi0, "--phi0")
    check_int("--seed", args.seed, 0, None, source="the command line")
    check_range("--friction", args.friction, 0.0, None, source="the command line")
    scene = load_scene(args.scene)
    out = Path(args.out or f"packing_{scene.name}_phi{args.phi0:.2f}_seed{args.seed}.h5")
    _check_new_file(out, "--out", args.overwrite)
    png = out.with_suffix(".png")

    _enable_x64()
    import numpy as np

    from jwet import io, plot
    from jwet.analysis import contacts
    from jwet.grains import dynamics as dyn
    from jwet.grains.packing import PackingError, pack
    from jwet.params import GrainMaterial

    material = GrainMaterial(friction=args.friction)
    n = scene.grain_count(args.phi0)
    print(f"jwet pack: scene {scene.name!r} (R_in {scene.inner_radius * 1e3:g} mm, R_out {scene.outer_radius * 1e3:g} mm), "
          f"phi0 = {args.phi0}, {n} grains, seed {args.seed}", flush=True)
    t0 = time.perf_counter()

    def progress(msg):
        print(f"  [{time.perf_counter() - t0:7.1f} s] {msg}", flush=True)

    try:
        p = pack(scene, args.phi0, seed=args.seed, material=material, progress=progress if args.verbose else None)
    except PackingError as err:
        print(f"jwet pack: {err}", file=sys.stderr)
        return int(ExitCode.FAILED)
    io.save_packing(out, p)
    print(f"  packed in {p.info['seconds']:.1f} s, {p.info['steps']} DEM steps; phi = {p.packing_fraction:.6f}; "
          f"{p.info['n_contacts']} contacts, max overlap {100 * p.info['max_overlap_over_radius']:.2f} % of a radius")
    print(f"  wrote {out}")
    if not args.no_figure:
        grains = p.grains()
        mat = material.as_arrays()
        dem = dyn.dem_for_scene(scene, p.n_grains, n_parked=0)
        state = dyn.init_state(dem, p.positions, grains, mat)
        _, _, pairs, walls = dyn.contacts_now(dem, state, grains, mat)
        z = np.asarray(contacts.contact_counts(pairs, walls))
        plot.plot_packing(p.positions, p.radii, scene, values=z, label="contacts per grain", cmap="YlGnBu",
                          vmin=0, vmax=max(6, int(z.max())),
                          title=f"{scene.name}: phi0 = {args.phi0}, N = {p.n_grains}, Z = {z.mean():.2f}", path=png)
        print(f"  wrote {png}")
    return int(ExitCode.OK)


#: A run with fewer coupling steps than this gets its regime printed as provisional.
FEW_STEPS = 10


def cmd_run(args) -> int:
    plan = _check_run_args(args)
    out = _OutDir(plan["out"])
    guard = SignalGuard(out.path, on_abort=out.cleanup_if_empty)
    try:
        with guard:
            return _run(args, plan, out, guard)
    except KeyboardInterrupt:
        removed = out.cleanup_if_empty()
        where = "nothing written" if removed or not out.path.exists() else f"complete files in {out.path} kept"
        print(f"jwet run: interrupted during set-up; {where}", file=sys.stderr)
        return int(ExitCode.STOPPED)
    except BaseException:
        out.cleanup_if_empty()
        raise


def _run(args, plan, out: _OutDir, guard: SignalGuard) -> int:
    import dataclasses
    import uuid

    _enable_x64()
    import numpy as np

    from jwet import io, plot
    from jwet.analysis.regimes import REGIMES, classify
    from jwet.coupling import simulate as sim
    from jwet.flow import interface as fi
    from jwet.grains.packing import PackingError, pack
    from jwet.status import RunStatus, exit_code

    t0 = time.perf_counter()
    run_id = uuid.uuid4().hex
    continues = None
    if plan["mode"] == "restart":
        coupled, packing, fluid, material, options = io.load_checkpoint(args.restart, source="--restart")
        options = dataclasses.replace(options, max_coupling_steps=args.max_steps)
        ck = plan["checkpoint"]
        continues = {"checkpoint": str(Path(args.restart).resolve()), "run_id": ck["run_id"], "step": coupled.step}
        prev = Path(args.restart).parent / "run.h5"
        if prev.exists():
            continues["run"] = str(prev.resolve())
        out.make()
        print(f"jwet run: restart from {args.restart} at coupling step {coupled.step}; writing into {out.path}",
              flush=True)
    else:
        if plan["mode"] == "packing":
            packing = io.load_packing(args.packing, source="--packing")
            out.make()
        else:
            scene = plan["scene"]
            print(f"jwet run: packing scene {scene.name!r} at phi0 = {plan['phi0']} (seed {plan['seed']}) ...",
                  flush=True)
            try:
                packing = pack(scene, plan["phi0"], seed=plan["seed"])
            except PackingError as err:
                print(f"jwet run: {err}", file=sys.stderr)
                return int(ExitCode.FAILED)
            out.make()
            io.save_packing(out.path / "packing.h5", packing)
        rate = fi.rate_for_capillary_number(plan["ca"], packing.scene)
        fluid = fi.paper_fluids(plan["theta"], rate)
        material = None
        options = sim.CouplingOptions(invasions_per_step=plan["invasions_per_step"],
                                      max_coupling_steps=args.max_steps, frozen=plan["frozen"])
        coupled = None
    out_dir = out.path
    scene = packing.scene
    gd = float(fluid.surface_tension) / scene.mean_diameter      # the unit of P*
    theta = float(fluid.contact_angle)
    print(f"jwet run: scene {scene.name!r}, {packing.n_grains} grains, phi0 = {packing.phi0:.3f}, theta = {theta:g} deg, "
          f"Q = {float(fluid.injection_rate):.3g} m^3/s (Ca* = {float(fi.capillary_number(fluid, scene)):.3g})",
          flush=True)
    tty = sys.stdout.isatty()

    def progress(c):
        if not args.verbose:
            return
        inv = np.asarray(c.flow.pore_state) == 2
        reach = np.linalg.norm(np.asarray(c.net.pore_coords)[inv], axis=1).max() if inv.any() else 0.0
        frac = min(reach / scene.outer_radius, 1.0)
        bar = "#" * int(30 * frac) + "-" * (30 - int(30 * frac))
        line = (f"  [{bar}] front {100 * frac:5.1f} % of R_out | step {c.step:5d} | t {float(c.flow.time):8.3g} s | "
                f"{int(c.flow.n_invaded):5d} invaded | P* {float(c.flow.inlet_pressure) / gd:7.2f} | "
                f"{time.perf_counter() - t0:6.0f} s")
        if tty:
            print("\r" + line, end="", flush=True)
        elif c.step % 10 == 0:
            print(line, flush=True)

    def checkpoint(c):
        if args.checkpoint_every and c.step % args.checkpoint_every == 0:
            io.save_checkpoint(out_dir / "checkpoint.h5", c, packing, options, run_id=run_id)

    guard.phase = "run"
    result = sim.simulate(packing, fluid, material, options, progress=progress, state=coupled,
                          checkpoint=checkpoint, stop=guard.stop, throw=False)
    guard.phase = "write"
    if tty and args.verbose:
        print()
    c = result.final
    n_steps = int(result.time.size)
    info = {"wall_time_s": time.perf_counter() - t0, "timings_s": c.timings, "retriangulations": c.retriangulations,
            "steps_in_this_leg": n_steps}
    label = None
    if n_steps:
        evidence = sim.regime_evidence(result, packing)
        label, reasons = classify(evidence, sim.regime_thresholds())
        provisional = n_steps < FEW_STEPS or result.status is not RunStatus.BREAKTHROUGH
        info.update({"regime": label, "regime_name": REGIMES[label], "reasons": reasons,
                     "regime_provisional": provisional, "evidence": dataclasses.asdict(evidence)})
    io.save_simulation(out_dir / "run.h5", result, packing, info=info, options=options, run_id=run_id,
                       continues=continues)
    written = ["run.h5"]
    if n_steps or coupled is None:
        io.save_checkpoint(out_dir / "checkpoint.h5", c, packing, options, run_id=run_id)
        written.append("checkpoint.h5")
    if n_steps:
        title = (f"{scene.name}: theta = {theta:g} deg, phi0 = {packing.phi0:.2f}: regime {label} "
                 f"({REGIMES[label]})")
        plot.plot_invasion_pattern(np.asarray(c.grain_state.position), np.asarray(c.grains.radius), scene,
                                   c.net.invasion.centres, c.flow.pore_state, title=title,
                                   path=out_dir / "morphology.png")
        plot.plot_run_signals(result, pressure_scale=gd, phi0=packing.phi0, path=out_dir / "signals.png", title=title)
        written += ["morphology.png", "signals.png"]
    print(f"  {result.status} after {c.step} coupling steps ({n_steps} in this leg), {int(c.flow.n_invaded)} pores "
          f"invaded, t = {float(c.flow.time):.4g} s, {time.perf_counter() - t0:.0f} s wall")
    if result.status is RunStatus.FAILED:
        print(f"jwet run: failed: {result.reason}", file=sys.stderr)
    if n_steps:
        print(f"  volume error {float(c.flow.volume_error()):.2e}; max grain displacement "
              f"{evidence.max_grain_displacement:.2f} d; mean P* {evidence.mean_injection_pressure_star:.2f}")
        caveat = ""
        if info["regime_provisional"]:
            caveat = (f" (provisional: from {n_steps} coupling step{'s' if n_steps != 1 else ''}, "
                      f"{result.status}; the classification is meant for a run to breakthrough)")
        print(f"  regime {label}: {REGIMES[label]}{caveat}")
        for r in reasons:
            print(f"    - {r}")
    else:
        print("  no coupling step completed: no regime")
    print(f"  wrote {out_dir}/{', '.join(written)}")
    return int(exit_code(result.status))


def cmd_scenes(args) -> int:
    from jwet.scene import SCENE_NAMES, scene_by_name

    for name in SCENE_NAMES:
        s = scene_by_name(name)
        print(f"{name:8s} R_in {s.inner_radius * 1e3:5.2f} mm  R_out {s.outer_radius * 1e3:6.2f} mm  h {s.gap * 1e6:.0f} um  "
              f"d {s.mean_diameter * 1e6:.0f} um +- {100 * s.diameter_cv:.0f} %  "
              f"N(0.68) = {s.grain_count(0.68)}, N(0.84) = {s.grain_count(0.84)}")
    return int(ExitCode.OK)


def cmd_info(args) -> int:
    from jwet import io

    for line in io.describe(args.file):
        print(line)
    return int(ExitCode.OK)


def cmd_upgrade(args) -> int:
    from jwet import io

    if args.out:
        _check_new_file(Path(args.out), "--out", args.overwrite)
    _enable_x64()
    path = io.upgrade_checkpoint(args.file, args.out)
    print(f"jwet upgrade: wrote {path} (schema {io.SCHEMA_VERSION})")
    return int(ExitCode.OK)


def cmd_vtk(args) -> int:
    from jwet import io

    pvd = io.export_vtk(args.file, args.out)
    print(f"jwet vtk: wrote {pvd} and its .vtp files (open run.pvd in ParaView)")
    return int(ExitCode.OK)


_EPILOG = ("exit codes: 0 done; 2 refused input or a failed run (its record written); "
           "3 stopped by SIGINT/SIGTERM (record written); 130 aborted by a second signal")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="jwet", description="Fluid injection into wet granular media (JAX).",
                                     epilog=_EPILOG)
    sub = parser.add_subparsers(dest="command", required=True)

    p = sub.add_parser("pack", help="make a packing at a prescribed phi0; write HDF5 and a picture", epilog=_EPILOG)
    p.add_argument("--phi0", type=float, required=True, help="packing fraction, 0.68 to 0.84 in the paper")
    p.add_argument("--scene", default="small", help="a named scene (tiny, small, medium, paper, large) or a TOML file")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--friction", type=float, default=0.3, help="grain friction coefficient (final relaxation)")
    p.add_argument("--out", help="output HDF5 path (default: packing_<scene>_phi<phi0>_seed<seed>.h5)")
    p.add_argument("--overwrite", action="store_true", help="replace an existing file")
    p.add_argument("--no-figure", action="store_true", help="do not write the PNG picture")
    p.add_argument("-q", "--quiet", dest="verbose", action="store_false", help="no progress lines")
    p.set_defaults(func=cmd_pack)

    r = sub.add_parser("run", help="inject into a packing to breakthrough: the coupled model; HDF5 and figures",
                       epilog=_EPILOG)
    d = _RUN_DEFAULTS
    r.add_argument("--theta", type=float, help=f"contact angle through the invading fluid, in (0, 180) deg "
                                                f"(default {d['theta']:g})")
    r.add_argument("--phi0", type=float, help=f"initial packing fraction (0.68 to 0.84 in the paper; default {d['phi0']})")
    r.add_argument("--scene", help="a named scene (tiny: default, small, medium, paper) or TOML")
    r.add_argument("--packing", help="an HDF5 packing file instead of making one (fixes scene, phi0, seed)")
    r.add_argument("--seed", type=int, help="packing seed (default 0)")
    r.add_argument("--ca", type=float, help=f"capillary number Ca* > 0 (default {d['ca']}, the paper's)")
    r.add_argument("--invasions-per-step", type=int, help="pores invaded between grain relaxations (default 1)")
    r.add_argument("--max-steps", type=int, default=20000,
                   help="cap on coupling steps of the whole run, >= 1 (a restart counts its checkpoint's steps)")
    r.add_argument("--frozen", action="store_true", default=None, help="hold the grains fixed (rigid flow model)")
    r.add_argument("--checkpoint-every", type=int, default=50, help="coupling steps between checkpoints (0: end only)")
    r.add_argument("--restart", help="continue from a checkpoint file (writes into a new folder beside it "
                                     "unless --out is given)")
    r.add_argument("--out", help="output folder (default run_<scene>_theta<theta>_phi<phi0>); refused when it "
                                 "already holds a run")
    r.add_argument("--overwrite", action="store_true", help="allow --out to hold a run already (replaced)")
    r.add_argument("-q", "--quiet", dest="verbose", action="store_false", help="no progress bar")
    r.set_defaults(func=cmd_run)

    s = sub.add_parser("scenes", help="list the named scenes")
    s.set_defaults(func=cmd_scenes)

    i = sub.add_parser("info", help="print what a jwet HDF5 file holds (stamp, attributes, datasets)")
    i.add_argument("file")
    i.set_defaults(func=cmd_info)

    u = sub.add_parser("upgrade", help="convert a schema-1 checkpoint to the current schema")
    u.add_argument("file")
    u.add_argument("--out", help="write here instead of replacing the file")
    u.add_argument("--overwrite", action="store_true")
    u.set_defaults(func=cmd_upgrade)

    v = sub.add_parser("vtk", help="write ParaView files (grains and pore network over time) of a run.h5")
    v.add_argument("file")
    v.add_argument("--out", help="folder (default: vtk/ beside the run file)")
    v.set_defaults(func=cmd_vtk)

    for name, help_text, add_arguments, func in _EXTRA_COMMANDS:
        x = sub.add_parser(name, help=help_text)
        add_arguments(x)
        x.set_defaults(func=func)

    from jwet.cli_plot import add_parsers as add_plot_parsers  # jwet plot, jwet animate

    add_plot_parsers(sub)
    from jwet.cli_sweep import add_parsers as add_sweep_parsers  # jwet sweep
    add_sweep_parsers(sub)
    return parser


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    # Before JAX is imported: compiled executables kept on disk for the next run
    # (jwet.compile_cache; JWET_COMPILATION_CACHE=off turns it off).
    compile_cache.configure()
    mask = _block_signals_if_alone() if args.func is cmd_run else None
    try:
        return args.func(args)
    except (ValueError, FileNotFoundError, IsADirectoryError, PermissionError) as err:
        text = str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
        print(f"jwet: {text}", file=sys.stderr)
        return int(ExitCode.FAILED)
    except KeyboardInterrupt:
        print("jwet: interrupted", file=sys.stderr)
        return int(ExitCode.STOPPED)
    finally:
        if mask is not None:
            signal.pthread_sigmask(signal.SIG_SETMASK, mask)


if __name__ == "__main__":
    sys.exit(main())
