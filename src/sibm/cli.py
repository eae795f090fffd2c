"""The ``sibm`` command line (also ``python -m sibm``).

Exit codes (docs/output.md): 0 done; 1 the run stopped because it diverged (the guard kept the
last good state); 2 bad input (config, file, folder, or a folder in use), nothing written; 3
``sibm check``: the time step is unstable; 4 ``sibm compare``: the two runs disagree; 5 ``sibm compare``: nothing
disagrees, but some series are too short against their correlation time to tell; 70 internal error (a bug: one line on stderr, the
traceback in sibm-error.log); 130 interrupted by SIGINT (a checkpoint was written; ``sibm resume``
continues); 141 the reader of its output went away (``sibm status DIR | head``).
"""

import argparse
import json
import os
import sys
import traceback
from pathlib import Path
from typing import Optional

from sibm.config import ConfigError, load_config

EXIT_OK, EXIT_DIVERGED, EXIT_BAD_INPUT, EXIT_UNSTABLE, EXIT_DISAGREE, EXIT_INTERNAL, EXIT_INTERRUPTED = 0, 1, 2, 3, 4, 70, 130
EXIT_INCONCLUSIVE = 5  # compare: nothing differs, but some series are too short against their correlation time
EXIT_PIPE_CLOSED = 141  # 128 + SIGPIPE, as a shell reports a command whose output pipe closed
EXIT_CODES = {"done": EXIT_OK, "diverged": EXIT_DIVERGED, "interrupted": EXIT_INTERRUPTED}


def _run(args):
    from sibm import runfolder

    overrides = list(args.set or []) + ([f"run.replicas={args.replicas}"] if args.replicas is not None else [])
    config = load_config(args.config, overrides)
    if args.start_from is not None:  # a path on the command line is taken from the working folder
        config.run.start_from = str(Path(args.start_from).resolve())
    out = Path(args.out) if args.out else Path("runs") / Path(args.config).stem
    return EXIT_CODES[runfolder.start(config, out, quiet=args.quiet).value]


def _resume(args):
    from sibm import runfolder, sweep

    if sweep.is_sweep(Path(args.dir)):
        if args.steps is not None:
            raise ConfigError(f"--steps {args.steps}: a sweep resumes each point to its time.steps; resume a point's "
                              "run folder (under runs/) to extend it")
        return _sweep_exit(sweep.run_sweep(Path(args.dir), args.scheduler, args.workers, args.quiet))
    if args.scheduler is not None or args.workers is not None:
        raise ConfigError(f"{args.dir!r}: --scheduler and --workers are for sweep folders")
    _not_a_series_folder(Path(args.dir), "holds records only: it cannot be resumed; resume the run it was exported from")
    return EXIT_CODES[runfolder.resume(Path(args.dir), args.steps, quiet=args.quiet).value]


def _one_run_folder(folder: Path, needs: tuple) -> None:
    """Refuse a batch folder (name a replica) and a folder without the files ``needs`` names."""
    from sibm import io

    if (folder / io.CONFIG).is_file():
        replicas = load_config(folder / io.CONFIG).run.replicas
        if replicas > 1:
            raise ConfigError(f"{str(folder)!r}: a batch of {replicas} replicas; name one of its replica folders")
    missing = [name for name in needs if not (folder / name).is_file()]
    if missing:
        raise ConfigError(f"{str(folder)!r}: not a run folder (no {' or '.join(missing)})")


def _new_path(path: Path, what: str) -> None:
    """Refuse a path that exists (nothing is written over) or whose folder does not."""
    if path.exists():
        raise ConfigError(f"{str(path)!r}: exists; name a new {what} (an export never replaces anything)")
    if not path.parent.is_dir():
        raise ConfigError(f"{str(path)!r}: its folder {str(path.parent)!r} does not exist")


def _export_state(args):
    """Write FOLDER's newest checkpoint's positions, config and step to a small state file."""
    from sibm import io

    folder, path = Path(args.dir), Path(args.file)
    _one_run_folder(folder, (io.CONFIG,))
    if path.suffix != ".npz":
        raise ConfigError(f"{str(path)!r}: a state file is written as .npz (numpy's archive); name it FILE.npz")
    _new_path(path, "file")
    checkpoint = io.load_checkpoint(folder, report=lambda message: print(f"sibm: {message}", file=sys.stderr))
    io.save_state(path, checkpoint)
    print(f"{path}: the positions of {len(checkpoint['X'])} points at step {int(checkpoint['step'])} of {folder} "
          f"({path.stat().st_size / 1024:.0f} KiB); start a run from it with sibm run CONFIG --from {path}")
    return EXIT_OK


def _export_series(args):
    """Write FOLDER's config and time series up to its newest checkpoint to a new folder DEST."""
    from sibm import io

    folder, dest = Path(args.dir), Path(args.dest)
    _one_run_folder(folder, (io.CONFIG, io.TRAJECTORY))
    _new_path(dest, "folder")
    n = io.export_series(folder, dest)
    size = sum(path.stat().st_size for path in dest.iterdir())
    print(f"{dest}: {n} records of {folder}'s time series, up to its newest checkpoint ({size / 1024:.0f} KiB); "
          f"sibm compare and sibm plot --reference take it as a run folder")
    return EXIT_OK


def _status(args):
    """Where runs, batches or sweeps stand: each run folder's state, step and simulated time, folder
    by folder (``--json``: one object per folder, a list of them for several)."""
    import json

    tables = [_status_table(Path(folder)) for folder in args.dirs]  # every folder checked before any is printed
    if args.json:
        objects = [{"folder": str(folder), **summary, "runs": rows} for folder, rows, summary in tables]
        print(json.dumps(objects[0] if len(objects) == 1 else objects, indent=2))
        return EXIT_OK
    for folder, rows, summary in tables:
        _print_status(folder, rows, summary)
    return EXIT_OK


def _status_table(folder: Path):
    """(folder, its runs' rows, the totals: fraction_done, steps_per_s, seconds_left) of `sibm status`."""
    import tomllib

    from sibm import io, sweep
    from sibm.config import apply_overrides
    from sibm.runfolder import replica_folders

    if sweep.is_sweep(folder):
        spec = sweep.read_spec(folder)
        base = tomllib.loads(spec["config"])
        runs = [(p["name"], folder / sweep.RUNS / p["name"], apply_overrides(base, p["overrides"])["time"])
                for p in spec["points"]]
    elif (folder / io.CONFIG).exists():
        _not_a_series_folder(folder, "holds records only: nothing runs there")
        runs = [(run.name, run, None) for run in replica_folders(folder) or [folder]]
    else:
        raise io.FolderError(f"{str(folder)!r}: not a run, batch or sweep folder (no config.toml or sweep.json)")
    rows = [_status_row(name, run, planned) for name, run, planned in runs]
    total = sum(r["steps"] for r in rows)
    fraction = sum(min(r["step"], r["steps"]) for r in rows) / total if total else 0.0
    left = sum(max(r["steps"] - r["step"], 0) for r in rows if r["state"] in ("new", "running", "unfinished"))
    rate = sum(r["steps_per_s"] or 0.0 for r in rows)
    return folder, rows, {"fraction_done": fraction, "steps_per_s": rate or None,
                          "seconds_left": left / rate if rate else None}


def _print_status(folder: Path, rows: list, summary: dict):
    """The text of `sibm status` for one folder: a line for it, then one per run."""
    fraction, rate, seconds_left = summary["fraction_done"], summary["steps_per_s"], summary["seconds_left"]
    counts = {}
    for r in rows:
        counts[r["state"]] = counts.get(r["state"], 0) + 1
    print(f"{folder}: {len(rows)} run{'s' if len(rows) > 1 else ''}: "
          + ", ".join(f"{n} {state}" for state, n in counts.items()) + f"; {100 * fraction:.1f} % of all steps"
          + (f", about {_duration(seconds_left)} left at the running runs' rate" if rate else ""))
    width = max(len(r["name"]) for r in rows)
    for r in rows:
        state = f"running (PID {r['pid']})" if r["state"] == "running" else r["state"]
        line = f"  {r['name']:<{width}}  {state:<20}"
        if r["state"] == "damaged":
            line += f"  {r['problem']}"
        elif r["checkpoint_step"] is not None:
            simulated = "" if r["monte_carlo"] else f", {r['time']:g} of {r['total_time']:g} ns"  # moves have no time
            line += (f"  step {r['step']} of {r['steps']} ({100 * r['step'] / max(r['steps'], 1):.1f} %){simulated}; "
                     f"checkpoint at step {r['checkpoint_step']}; last written {_duration(r['idle_s'])} ago")
        if r["steps_per_s"]:
            line += f"; {r['steps_per_s']:.3g} steps/s, about {_duration((r['steps'] - r['step']) / r['steps_per_s'])} left"
        print(line.rstrip())


def _status_row(name: str, run: Path, planned: Optional[dict]) -> dict:
    """One run folder's row of `sibm status`; ``planned`` the [time] table a sweep point will run
    with (for a point not started). State: done and diverged as the folder says (a batch holds its
    ended replicas' locks to its end), else running while a process holds the lock, else the folder's."""
    from sibm import io

    row = {"name": name, "state": "new", "pid": None, "step": 0, "checkpoint_step": None, "steps": 0, "time": 0.0,
           "total_time": 0.0, "idle_s": None, "steps_per_s": None, "monte_carlo": False}
    try:
        st = io.run_state(run)
    except io.FolderError as error:  # no checkpoint generation loads
        return {**row, "state": "damaged", "problem": str(error)}
    steps, dt = st.steps, st.dt
    if not steps and planned is not None:
        steps, dt = int(planned["steps"]), float(planned["dt"])
    scheme = st.scheme or (planned or {}).get("scheme")
    state = st.state if st.state in ("done", "diverged") or not st.holder else "running"
    started = st.state != "new"
    at = max(st.step, st.recorded_step or 0)
    return {**row, "state": state, "pid": st.holder, "step": at, "checkpoint_step": st.step if started else None,
            "steps": steps, "time": at * dt, "total_time": steps * dt, "idle_s": st.idle_s, "steps_per_s": st.rate,
            "monte_carlo": scheme == "mc"}


def _duration(seconds: Optional[float]) -> str:
    if seconds is None:
        return "never"
    if seconds < 120:
        return f"{seconds:.0f} s"
    return f"{seconds / 60:.0f} min" if seconds < 7200 else f"{seconds / 3600:.1f} h"


def _seeds(text: Optional[str], seed: int) -> list[int]:
    """``--seeds N``: the config's seed and the N − 1 after it; ``--seeds a,b,c``: those."""
    if text is None:
        return [seed]
    try:
        values = [int(v) for v in text.split(",")]
    except ValueError:
        raise ConfigError(f"--seeds {text!r}: a count N or a list of integer seeds a,b,c") from None
    if len(values) == 1:
        if values[0] < 1:
            raise ConfigError(f"--seeds {text!r}: a count must be ≥ 1")
        return [seed + i for i in range(values[0])]
    if len(set(values)) != len(values) or min(values) < 0:
        raise ConfigError(f"--seeds {text!r}: seeds must be distinct and ≥ 0")
    return values


def _sweep(args):
    from sibm import sweep

    if args.workers is not None and args.workers < 1:
        raise ConfigError(f"--workers {args.workers}: must be ≥ 1")
    if args.workers is not None and args.scheduler is not None:
        raise ConfigError("--workers sizes the local cluster; with --scheduler the cluster has its own workers")
    varied = [getattr(sweep, f"parse_{kind}")(item) for kind, item in args.varied]  # in the command line's order
    if not varied and args.seeds is None:
        raise ConfigError("sibm sweep: give at least one --vary KEY=v1,v2,..., --vary-log KEY=start:stop:num or --seeds")
    config = load_config(args.config, args.set)
    out = Path(args.out) if args.out else Path("sweeps") / Path(args.config).stem
    zipped_seeds = args.seeds is None and "seed" in [key for key, _ in varied]  # each point's own, from --zip
    sweep.plan(config, varied, None if zipped_seeds else _seeds(args.seeds, config.seed), out, args.zip)
    return _sweep_exit(sweep.run_sweep(out, args.scheduler, args.workers, args.quiet))


def _sweep_exit(outcomes: dict) -> int:
    """0 when every point is done; 130 when one was interrupted; else 1 (diverged or failed)."""
    values = set(outcomes.values())
    if values <= {"done"}:
        return EXIT_OK
    return EXIT_INTERRUPTED if "interrupted" in values else EXIT_DIVERGED


def _check(args):
    import time

    import jax

    from sibm.builder import build
    from sibm.cache import jit
    from sibm.integrator import advance
    from sibm.stability import estimate_stability, probe_stability

    if args.probe_steps < 0:
        raise ConfigError(f"--probe-steps {args.probe_steps}: must be 0 (no probe) or a positive number of steps")
    config = load_config(args.config, args.set)
    sim = build(config)
    print(f"config {args.config}: valid")
    print(f"grid N = {config.grid.N}, L = {config.grid.L:g} nm, h = {config.h:.4g} nm, c = {config.c:.4g} nm; "
          f"{sim.system.n_membrane} membrane vertices, {sim.system.n_solutes} solutes; dt = {config.time.dt:g} ns, "
          f"{config.time.steps} steps")
    print("energy terms: " + (", ".join(t.name for t in sim.system.terms) or "none"))
    confined = _check_vesicle(sim)
    state = sim.initial_state()
    run = jit(lambda st, s: advance(st, s, sim.key, 5))  # the run's compiler options, so the cost is the run's
    jax.block_until_ready(run(sim.stepper, state))
    t0 = time.perf_counter()
    jax.block_until_ready(run(sim.stepper, state))
    per_step = (time.perf_counter() - t0) / 5
    print(f"cost: {1e3 * per_step:.1f} ms per step here, about {per_step * config.time.steps / 60:.1f} min for the run")
    if config.time.scheme == "mc":
        return _check_monte_carlo(sim, state, args.probe_steps) if confined else EXIT_UNSTABLE
    if config.time.scheme == "implicit" and sim.system.terms:
        return _check_implicit(sim, state, args.probe_steps) if confined else EXIT_UNSTABLE
    if config.time.scheme == "multirate" and sim.system.terms:
        return _check_multirate(sim, state, args.probe_steps) if confined else EXIT_UNSTABLE
    if not sim.system.terms:
        print("stability: no forces, the fluid integrator is unconditionally stable")
        return EXIT_OK if confined else EXIT_UNSTABLE
    est = estimate_stability(sim.stepper, sim.X0)
    stable = est.stable
    print(f"stability: {_describe(est)} at the initial configuration")
    if config.fluid.thermal and args.probe_steps > 0:
        probe = probe_stability(sim.stepper, state, sim.key, args.probe_steps, sim.status, sim.messages)
        if probe.estimate is None:
            print(f"stability: UNSTABLE: a thermal probe of {probe.steps} steps diverged: {probe.divergence}")
            stable = False
        else:
            e = probe.estimate
            print(f"stability after a thermal probe of {probe.steps} steps: {_rate_limit(e)}: "
                  f"{'stable' if probe.stable else 'UNSTABLE'} at dt = {e.dt:g} ns (spectral radius {e.spectral_radius:.4f})")
            stable = stable and probe.stable
            _print_time_step_bias(config, e)
    return EXIT_OK if stable and confined else EXIT_UNSTABLE


def _print_time_step_bias(config, estimate):
    """The stationary overheating of the fastest mode, a = Δt μ_max, if it moves by slip: the
    independent noise gives its variance the factor 1/(1 − a/2), the averaged one 1 (docs/stability.md)."""
    a = config.time.dt * estimate.fastest_rate
    if not 0 < a < 2:
        return
    if config.time.slip_noise == "independent":
        print(f"accuracy: the fastest mode relaxes by a = Δt μ_max ≈ {a:.3g} per step (μ_max of the estimate above); with "
              "the independent slip noise "
              f"its stationary variance is {1 / (1 - a / 2):.3g} × the Gibbs value where slip moves it; "
              "time.slip_noise = 'averaged' samples slip modes exactly at any stable Δt (docs/stability.md)")
    else:
        print(f"accuracy: a = Δt μ_max ≈ {a:.3g}; the averaged slip noise samples slip modes at their Gibbs variance; "
              "what the fluid moves keeps the explicit step's first-order bias (docs/stability.md)")


IMPLICIT_SADDLE_LIMIT = -0.5
"""The most negative eigenvalue x of ½a (``ImplicitMargins``) ``sibm check`` accepts: a saddle
direction then grows at most 3× per (sub)step, and the singular x = −1 is twice as far."""

METROPOLIS_LOW_ACCEPTANCE, METROPOLIS_FROZEN_ACCEPTANCE = 0.5, 0.05
"""Below the first mean acceptance of the Metropolis-adjusted slip substeps over its probe,
``sibm check`` warns (the statics stay exact, but a class stands still in half its substeps);
below the second it fails: the slip barely moves."""


def _check_implicit(sim, state, probe_steps: int) -> int:
    """The stiffness the implicit step absorbs (the explicit limit), its eigenvalue margins at the
    initial configuration and after a thermal probe, and the solver's iterations over the probe;
    exit 3 when the probe diverges, a solve fails, or a margin passes ``IMPLICIT_SADDLE_LIMIT``."""
    import numpy as np

    from sibm.integrator import make_stepper
    from sibm.run import BlockRunner, DivergenceError
    from sibm.stability import estimate_stability, implicit_margins

    st, cfg = sim.stepper, sim.config
    explicit = estimate_stability(make_stepper(st.fluid, st.system, st.dt, "explicit"), sim.X0)
    print(f"implicit: fluid channel over dt = {st.dt:g} ns and {st.slip_substeps} slip substeps of "
          f"{st.dt / st.slip_substeps:g} ns, GMRES to {st.tolerance:g} in at most {st.max_iterations} iterations; "
          f"the explicit step would need: {_rate_limit(explicit)}")

    def margins(where, X):
        from scipy.sparse.linalg import ArpackError

        try:
            m = implicit_margins(st, X)
        except ArpackError as error:
            print(f"implicit: UNSTABLE: the eigenvalues of ½a {where} could not be computed ({error})")
            return False
        ok = min(m.fluid_smallest, m.slip_smallest) > IMPLICIT_SADDLE_LIMIT
        print(f"implicit: eigenvalues of ½a {where}: fluid channel [{m.fluid_smallest:.3g}, {m.fluid_largest:.3g}], "
              f"slip substep [{m.slip_smallest:.3g}, {m.slip_largest:.3g}]: "
              + ("stable" if ok else f"UNSTABLE: below {IMPLICIT_SADDLE_LIMIT:g} (the step is singular at −1; "
                                      "raise implicit.slip_substeps or lower time.dt)"))
        return ok

    stable = margins("at the initial configuration", sim.X0)
    if not (cfg.fluid.thermal and probe_steps > 0):
        return EXIT_OK if stable else EXIT_UNSTABLE
    runner = BlockRunner(st, sim.key, lambda s_, s: {"iterations": s.solver.iterations,
                                                     "residual": s.solver.residual}, 1, sim.status, sim.messages,
                         record_after=True)
    try:
        result = runner(state, probe_steps)
    except DivergenceError as error:
        print(f"implicit: UNSTABLE: a thermal probe of {probe_steps} steps stopped: {error}")
        return EXIT_UNSTABLE
    its = result.records["iterations"]
    print(f"implicit: GMRES iterations per step over a thermal probe of {probe_steps} steps: mean {np.mean(its):.1f}, "
          f"median {np.median(its):g}, max {np.max(its)}; largest relative residual {np.max(result.records['residual']):.2g}")
    stable = margins("after the probe", result.state.X) and stable
    return EXIT_OK if stable else EXIT_UNSTABLE


def _check_multirate(sim, state, probe_steps: int) -> int:
    """The stiffness the multirate step absorbs (the explicit limit), δt μ of its slip substeps
    (μ the fastest slip rate) at the initial configuration and after a thermal probe, and, with
    the fluid solve, its margins and GMRES iterations; exit 3 when the probe stops, δt μ ≥ 2 (the
    explicit substeps' limit) or a fluid margin passes ``IMPLICIT_SADDLE_LIMIT``."""
    import numpy as np

    from sibm.integrator import make_stepper, mesh_finer_than_kernel, multirate_slip_substeps
    from sibm.run import BlockRunner, DivergenceError
    from sibm.stability import estimate_stability, fastest_slip_rate, implicit_margins

    st, cfg = sim.stepper, sim.config
    delta = st.dt / st.slip_substeps
    explicit = estimate_stability(make_stepper(st.fluid, st.system, st.dt, "explicit"), sim.X0)
    corrections = (f", {st.fluid_corrections} Newton correction{'s' if st.fluid_corrections > 1 else ''} towards the "
                   f"trapezoidal rule" if st.fluid_corrections else "")
    interpolation = (", its field interpolated at X + ½ΔX" if st.midpoint_interpolation
                     else ", interpolated at X (multirate.midpoint_interpolation = false)")
    fluid = (f"the fluid with the midpoint solve (GMRES to {st.tolerance:g} in at most {st.max_iterations} iterations"
             f"{corrections}{interpolation})" if st.fluid_solve else "the explicit fluid")
    print(f"multirate: {fluid} over dt = {st.dt:g} ns and {st.slip_substeps} slip substeps of {delta:g} ns; "
          f"the explicit step would need: {_rate_limit(explicit)}")

    def predicted(X):
        """The acceptance the δt³ law predicts at X, as text."""
        from sibm.metropolis import predicted_slip_acceptance
        from sibm.stability import class_cubed_traces, point_cubed_traces

        traces = point_cubed_traces if st.slip_test == "point" else class_cubed_traces
        try:
            return f"{predicted_slip_acceptance(traces(st.system, X, st.slip_classes), delta):.3g}"
        except ValueError as error:
            return f"not predicted ({error})"

    finer = mesh_finer_than_kernel(st.system, sim.X0, st.fluid.kernel_width)
    if st.slip_metropolis:
        from sibm.metropolis import TARGET_ACCEPTANCE

        how = (f"the automatic number aims at {TARGET_ACCEPTANCE:g} at the config's initial positions"
               if cfg.multirate.slip_substeps is None else "multirate.slip_substeps is set")
        classes = f"{len(st.slip_classes)} class{'es' if len(st.slip_classes) > 1 else ''}"
        tests = ", each point tested by itself (the first stage's acceptance)" if st.slip_test == "point" else ""
        print(f"multirate: Metropolis-adjusted slip substeps over {classes}{tests}: acceptance {predicted(state.X)} "
              f"predicted at the start by the dt^3 law (docs/multirate.md); {how}")
    if st.system.slip == "normal" and finer and not st.slip_metropolis:  # the Metropolis test keeps them exact
        chosen = "the automatic number follows the isotropic rule"
        if cfg.multirate.slip_substeps is not None:
            rule = multirate_slip_substeps(st.system, sim.X0, st.dt, st.fluid.kernel_width)
            chosen = (f"multirate.slip_substeps = {st.slip_substeps} is set; the rule gives {rule}"
                      + (": FEWER, expect hot in-plane modes" if st.slip_substeps < rule else ""))
        print(f"multirate: normal slip on a mesh finer than the kernel (mean edge < c = {st.fluid.kernel_width:g} nm): "
              f"the in-plane modes move through the tilted normals, and few substeps heat them (docs/multirate.md); {chosen}")
    elif finer:
        how = ("solved, the default here" if cfg.multirate.fluid_solve is None else "solved" if st.fluid_solve
               else "EXPLICIT (multirate.fluid_solve = false): expect a hot shear energy")
        print(f"multirate: a mesh finer than the kernel (mean edge < c = {st.fluid.kernel_width:g} nm): the fluid part "
              f"is {how} (docs/stability.md)")

    def rate(where, X):
        a = delta * fastest_slip_rate(st.system, X)
        ok = a < 2.0 or st.slip_metropolis  # the Metropolis test rejects what would diverge
        verdict = "stable" if a < 2.0 else (
            "at or above 2: the stiffest mode's proposals overshoot and are rejected (raise multirate.slip_substeps)"
            if ok else "UNSTABLE: at or above 2 (raise multirate.slip_substeps)")
        print(f"multirate: slip substep dt mu = {a:.3g} {where}: {verdict}")
        if ok and st.fluid_solve:
            m = implicit_margins(st, X)
            ok = m.fluid_smallest > IMPLICIT_SADDLE_LIMIT
            print(f"multirate: eigenvalues of ½a of the fluid solve {where}: [{m.fluid_smallest:.3g}, {m.fluid_largest:.3g}]"
                  + ("" if ok else f": UNSTABLE: below {IMPLICIT_SADDLE_LIMIT:g} (lower time.dt)"))
        return ok

    stable = rate("at the initial configuration", sim.X0)
    if not (cfg.fluid.thermal and probe_steps > 0):
        return EXIT_OK if stable else EXIT_UNSTABLE
    def observe(s_, s):
        return ({"iterations": s.solver.iterations} if st.fluid_solve else {}) | (
            {"acceptance": s.slip_acceptance} if st.slip_metropolis else {})

    runner = BlockRunner(st, sim.key, observe, 1, sim.status, sim.messages, record_after=True)
    try:
        result = runner(state, probe_steps)
    except DivergenceError as error:
        print(f"multirate: UNSTABLE: a thermal probe of {probe_steps} steps stopped: {error}")
        return EXIT_UNSTABLE
    if st.fluid_solve:
        its = result.records["iterations"]
        print(f"multirate: GMRES iterations per step over a thermal probe of {probe_steps} steps: mean "
              f"{np.mean(its):.1f}, max {np.max(its)}")
    moving = True
    if st.slip_metropolis:
        accepted = result.records["acceptance"]
        mean = np.mean(accepted)
        moving = mean >= METROPOLIS_FROZEN_ACCEPTANCE
        verdict = "" if mean >= METROPOLIS_LOW_ACCEPTANCE else (
            f": LOW, below {METROPOLIS_LOW_ACCEPTANCE:g}: rejected classes stand still, which slows the slip" if moving
            else f": FROZEN, below {METROPOLIS_FROZEN_ACCEPTANCE:g}: the slip barely moves")
        print(f"multirate: Metropolis-adjusted slip substeps: acceptance {mean:.3g} (lowest step {np.min(accepted):.3g}) "
              f"over the probe, {predicted(result.state.X)} predicted where it ends{verdict}"
              + (" (raise multirate.slip_substeps)" if verdict else ""))
        if cfg.multirate.slip_substeps is not None and 0.0 < mean < 1.0:  # else the rule chose for the target
            from sibm.metropolis import TARGET_ACCEPTANCE, substeps_for_acceptance
            n = substeps_for_acceptance(st.slip_substeps, mean, TARGET_ACCEPTANCE)
            n += n % 2  # even: the fluid acts at the middle substep
            print(f"multirate: if the log-ratio's variance grows as dt^3 (docs/multirate.md), acceptance "
                  f"{TARGET_ACCEPTANCE:g} needs about {n} substeps (multirate.slip_substeps = {n}; "
                  f"now {st.slip_substeps})")
    stable = rate(f"after a thermal probe of {probe_steps} steps", result.state.X) and stable and moving
    return EXIT_OK if stable else EXIT_UNSTABLE


def _check_monte_carlo(sim, state, probe_steps: int) -> int:
    """The HMC settings and the acceptance over a probe; exit 3 when no move is accepted."""
    from sibm.mc import acceptance_rate

    st = sim.stepper
    dilation = (f"; then a dilation move, ln λ within ±{st.dilation_step:.3g}" if st.dilation_step > 0
                else "; no dilation moves")
    print(f"monte carlo: exact HMC of exp(−Ẽ/k_BT), step size {st.step_size:.4g} nm (solutes {st.solute_step_size:.4g} "
          f"nm), {st.leapfrog_steps} leapfrog steps, jitter {st.jitter:g}{dilation} (no stability limit: a too large "
          "step only lowers the acceptance)")
    if probe_steps == 0:
        return EXIT_OK
    _, rate = acceptance_rate(st, state, sim.key, probe_steps)
    hmc, dilation = float(rate.hmc), float(rate.dilation)
    advice = "" if 0.3 <= hmc <= 0.95 else "  (aim for 0.6–0.9: set mc.step_size, docs/mc.md)"
    print(f"monte carlo: HMC acceptance {hmc:.3g} over {probe_steps} moves{advice}")
    if st.dilation_step > 0:
        advice = "" if 0.2 <= dilation <= 0.9 else "  (aim for 0.3–0.7: set mc.dilation_step, docs/mc.md)"
        print(f"monte carlo: dilation acceptance {dilation:.3g}{advice}")
    return EXIT_OK if hmc > 0 else EXIT_UNSTABLE


def _check_vesicle(sim) -> bool:
    """Print the vesicle's crumpling estimate, volume relaxation time and weakest crossing barrier;
    False when the barrier cannot be expected to hold the solutes over the run."""
    import numpy as np

    from sibm import theory
    from sibm.solutes import weakest_crossing_energy

    cfg, system = sim.config, sim.system
    if not system.n_membrane:
        return True
    m, kT, n_v = cfg.membrane, cfg.kT, system.n_membrane
    excess = theory.excess_area_estimate(n_v, m.radius, kT, m.kappa_b, m.sigma)
    print(f"membrane: {n_v} vertices, kappa_b = {m.kappa_b / kT:.3g} k_BT; estimated thermal excess area "
          f"ΔA/A ≈ {excess:.3g}" + ("  WARNING: above 0.1, the membrane crumples (raise membrane.kappa_b, "
                                   "docs/theory.md)" if excess > 0.1 else ""))
    # the hard-wall equilibrium: (4.19), or the literal model's radius without the correction (docs/theory.md)
    model = "(4.19)" if m.scale_entropy_correction else "(4.19) with N_p + N_v − 1, the literal model"
    R_hard = None if m.sigma == 0 else (theory.equilibrium_radius(cfg.solutes.count, kT, m.sigma) if m.scale_entropy_correction
                                        else theory.discrete_equilibrium_radius(cfg.solutes.count, n_v, kT, m.sigma))
    R_eq = None if R_hard is None else float(theory.offset_wall_radius(R_hard, 2 * cfg.c))
    if cfg.solutes.count and R_hard is not None:
        tau_V, tau_D = theory.vesicle_relaxation_times(cfg, n_v, R_eq)  # R_eq > 2c always
        print(f"membrane: volume relaxation time τ_V = R²/(4σP) ≈ {tau_V:.4g} ns, {tau_D:.4g} ns with the solutes' "
              f"diffusion (docs/theory.md), at the expected equilibrium R ≈ {R_eq:.4g} nm ({model} with the soft wall's "
              f"offset 2c), where the slip velocity per pressure is P = {m.effective_permeability(n_v, R_eq):.4g} nm ns⁻¹ "
              "per amu nm⁻¹ ns⁻² (γ_k fixed on the initial mesh)")
    if cfg.confinement.kind != "membrane":
        return True
    # the barrier on the initial mesh and on the mesh scaled to the expected equilibrium, R_hard moved
    # out by the soft wall's offset ≈ 2c (docs/theory.md): a swelling vesicle's triangles grow, and the
    # barrier through them falls steeply
    wall = system.term("interaction").params
    X = np.asarray(sim.X0[:n_v])
    center = X.mean(axis=0)
    R0 = float(np.mean(np.linalg.norm(X - center, axis=1)))
    barriers = [weakest_crossing_energy(center + R / R0 * (X - center), system.mesh, float(wall["strength"]), cfg.c,
                                        cfg.grid.L) / kT for R in ((R0,) if R_hard is None else (R0, R_eq))]
    barrier = min(barriers)
    # crossing attempts per solute: one per Monte Carlo move; in a dynamic run one per time c²/D a solute
    # takes to diffuse across the wall's range (D = k_BT/(6πμa), the solute's Stokes–Einstein diffusivity)
    if cfg.time.scheme == "mc":
        attempts, per = cfg.time.steps, "move"
    else:
        crossing_time = cfg.c**2 / theory.stokes_diffusivity(kT, cfg.fluid.mu, cfg.solutes.stokes_radius)
        attempts, per = max(1.0, cfg.time.steps * cfg.time.dt / crossing_time), f"c²/D = {crossing_time:.3g} ns"
    needed = float(np.log(cfg.solutes.count * attempts))
    held = barrier > needed
    scaled = ("(no tension: no equilibrium radius to scale to)" if R_hard is None else
              f"and {barriers[1]:.3g} k_BT scaled to the expected equilibrium R ≈ {R_eq:.4g} nm ({model} with the soft "
              "wall's offset 2c)")
    print(f"confinement: the weakest crossing (the centre of the largest triangle) costs {barriers[0]:.3g} k_BT on the "
          f"initial mesh (R = {R0:.4g} nm) {scaled}; {'enough' if held else 'TOO LOW'}: N_p × attempts × "
          f"exp(−barrier/k_BT) must stay below 1, with one attempt per {per} ({attempts:.3g} per solute), i.e. barrier > "
          f"{needed:.3g} k_BT (refine the mesh or raise solutes.barrier_kT; thermal roughness opens some triangles further)")
    return held


def _describe(est) -> str:
    verdict = "stable" if est.stable else "UNSTABLE"
    return f"spectral radius of the linearized step {est.spectral_radius:.4f} at dt = {est.dt:g} ns: {verdict}; {_rate_limit(est)}"


def _rate_limit(est) -> str:
    if est.fastest_rate > 0:
        return f"fastest relaxation rate {est.fastest_rate:.4g} /ns, largest stable dt ≈ {est.dt_max:.4g} ns"
    return "no restoring force on the structure, so it sets no limit on dt"


def _plot(args):
    from sibm import io
    from sibm.plots import plot_run, plot_sweep
    from sibm.sweep import is_sweep

    folder = Path(args.dir)
    reference = None if args.reference is None else Path(args.reference)
    if reference is not None:
        if not (reference / "trajectory.h5").exists():
            raise ConfigError(f"--reference {str(reference)!r}: no trajectory.h5 there (give a run folder)")
        try:
            io.read_trajectory(reference)
        except OSError as error:
            raise ConfigError(f"--reference {str(reference / 'trajectory.h5')!r}: cannot be read ({error})") from None
    if is_sweep(folder):
        if reference is not None:
            raise ConfigError(f"--reference: {str(folder)!r} is a sweep; a reference is drawn beside one vesicle run")
        try:
            paths = plot_sweep(folder)
        except ValueError as error:
            raise ConfigError(str(error)) from None
        for path in paths:
            print(f"wrote {path}")
        return EXIT_OK
    from sibm.runfolder import replica_folders

    for run in replica_folders(folder) or [folder]:  # a batch: each replica's figures in its folder
        if not (run / "trajectory.h5").exists():
            raise ConfigError(f"{str(run)!r}: no trajectory.h5 to plot")
        _not_a_series_folder(run, "has no snapshots to draw; plot the run it was exported from, or give it as --reference")
        try:
            paths = plot_run(run, reference)
        except OSError as error:  # h5py reports a damaged file as OSError
            raise ConfigError(f"{str(run / 'trajectory.h5')!r}: cannot be read ({error})") from None
        except ValueError as error:
            raise ConfigError(str(error)) from None
        for path in paths:
            print(f"wrote {path}")
    return EXIT_OK


def _positive(name, value):
    import math

    if not math.isfinite(value) or value <= 0:
        raise ConfigError(f"{name} {value!r}: must be a positive finite number")


def _theory(args):
    import numpy as np

    from sibm import theory, units

    if args.particles < 1:
        raise ConfigError(f"--particles {args.particles}: must be ≥ 1")
    if args.vertices is not None and args.vertices < 4:
        raise ConfigError(f"--vertices {args.vertices}: a closed mesh has at least 4 vertices")
    _positive("--sigma", args.sigma)
    _positive("--T", args.T)
    kT = units.BOLTZMANN * args.T
    n = args.particles
    result = {"particles": n, "T": args.T, "sigma": args.sigma}
    if args.dimers:
        if n % 2:
            raise ConfigError(f"--particles {n}: --dimers needs an even number (N/2 dimers)")
        if args.spring_k is None:
            raise ConfigError("--dimers: needs --spring-k K (amu ns⁻²)")
        _positive("--spring-k", args.spring_k)
        R = theory.dimer_equilibrium_radius(n // 2, args.spring_k, kT, args.sigma)
        length = theory.fig8_length(n, kT, args.sigma)
        result.update(dimers=n // 2, spring_k=args.spring_k, wall="hard",
                      pressure=theory.dimer_pressure(n // 2, R, args.spring_k, kT),
                      fig8_axis=theory.dimer_stiffness_axis(args.spring_k, kT, length), fig8_length=float(length))
    else:
        if args.spring_k is not None:
            raise ConfigError(f"--spring-k {args.spring_k}: needs --dimers")
        R = float(theory.equilibrium_radius(n, kT, args.sigma))
        result["pressure"] = float(theory.equilibrium_pressure(n, kT, args.sigma))
    result.update(radius=float(R), volume=float(4 * np.pi / 3 * R**3))
    if args.vertices is not None:
        result["vertices"] = args.vertices
        result["radius_literal_model"] = float(theory.discrete_equilibrium_radius(n, args.vertices, kT, args.sigma))
    if args.json:
        print(json.dumps(result))
    else:
        units_of = {"radius": "nm", "volume": "nm³", "pressure": "amu nm⁻¹ ns⁻²", "radius_literal_model": "nm",
                    "fig8_length": "nm", "sigma": "amu ns⁻²", "T": "K", "spring_k": "amu ns⁻²"}
        for key, value in result.items():
            print(f"{key}: {value:.8g} {units_of.get(key, '')}".rstrip() if isinstance(value, float) else f"{key}: {value}")
    return EXIT_OK


def _equilibrated_run(folder: Path, after: Optional[float]):
    """A run folder's observables after its equilibration (``output.equilibration``, or ``after``)."""
    from sibm import io

    if not (folder / io.TRAJECTORY).exists() or not (folder / io.CONFIG).exists():
        raise ConfigError(f"{str(folder)!r}: not a run folder (needs {io.TRAJECTORY} and {io.CONFIG}; "
                          "for a batch, name one replica's folder)")
    after = load_config(folder / io.CONFIG).output.equilibration if after is None else after
    return io.equilibrated_series(io.complete_series(folder), after), after


def _not_a_series_folder(folder: Path, why: str) -> None:
    """Refuse a series folder (``sibm export-series``) where a run folder is needed, saying ``why``."""
    from sibm import io

    try:
        source = io.series_source(folder)
    except OSError:  # no trajectory.h5, or a damaged one: reported where it is read
        return
    if source is not None:
        raise ConfigError(f"{str(folder)!r}: a series folder (sibm export-series of {source}) {why}")


def _run_identity(folder: Path) -> str:
    """Which run a folder's records are: a series folder's source (``sibm export-series``), else the folder."""
    from sibm import io

    try:
        return io.series_source(folder) or str(folder.resolve())
    except OSError:  # no trajectory.h5, or a damaged one: reported when it is read
        return str(folder.resolve())


def _compare(args):
    import numpy as np

    from sibm.statistics import chains_spread, compare, fewest_effective_samples

    if not args.max_z > 0 or not 0 <= args.min_p < 1 or not args.min_samples > 0:
        raise ConfigError(f"--max-z {args.max_z} --min-p {args.min_p} --min-samples {args.min_samples}: "
                          "need max-z > 0, 0 ≤ min-p < 1 and min-samples > 0")
    run_folders, ref_folders = [args.run] + (args.pool_run or []), [args.reference] + (args.pool_reference or [])
    sources = [_run_identity(Path(folder)) for folder in run_folders + ref_folders]
    if len(sources) > 2 and len(set(sources)) < len(sources):  # two folders are not pooled: a run against itself is allowed
        raise ConfigError(f"{', '.join(run_folders + ref_folders)}: a run named twice (the same folder, or a series "
                          "folder and the run it was exported from, or two exports of one run) would be pooled as two "
                          "independent chains (its SE shrunk by √2); name each run once")
    runs = [_equilibrated_run(Path(folder), args.after) for folder in run_folders]
    refs = [_equilibrated_run(Path(folder), args.reference_after) for folder in ref_folders]
    run_after, ref_after = runs[0][1], refs[0][1]
    common = [name for name in runs[0][0] if all(name in series for series, _ in runs + refs)]
    names = args.series or common
    unknown = [name for name in names if name not in common]
    if unknown:
        raise ConfigError(f"--series {', '.join(unknown)}: not recorded by every run compared "
                          f"(all have: {', '.join(common)})")
    rows, skipped = {}, {}
    for name in names:
        a, b = [series[name] for series, _ in runs], [series[name] for series, _ in refs]
        sizes = [x.size for x in a + b]
        if min(sizes) < 2 or not all(np.all(np.isfinite(x)) for x in a + b):
            skipped[name] = (f"{' and '.join(map(str, sizes))} records after equilibration" if min(sizes) < 2
                             else "non-finite values")
            continue
        c = compare(a, b)
        spread = max(chains_spread(a), chains_spread(b))
        within = bool(abs(c.z) <= args.max_z and c.ks.p_value >= args.min_p and spread <= args.max_z)
        effective = min(c.effective_samples, fewest_effective_samples(a), fewest_effective_samples(b))
        verdict = "too short" if effective < args.min_samples else "agrees" if within else "differs"
        rows[name] = {"run": {"mean": c.a.mean, "stderr": c.a.stderr, "n": c.a.n, "tau_int": c.a.tau_int},
                      "reference": {"mean": c.b.mean, "stderr": c.b.stderr, "n": c.b.n, "tau_int": c.b.tau_int},
                      "z": c.z if np.isfinite(c.z) else None, "ks_statistic": c.ks.statistic, "ks_p_value": c.ks.p_value,
                      "effective_samples": effective if np.isfinite(effective) else None, "chains_z": spread if np.isfinite(spread) else None,
                      "chains_agree": bool(spread <= args.max_z), "verdict": verdict,
                      "agree": verdict == "agrees"}
    if args.series and skipped:
        raise ConfigError("; ".join(f"--series {name}: cannot be compared ({why})" for name, why in skipped.items()))
    if not rows:
        raise ConfigError(f"nothing to compare after the equilibration ({run_after:g} and {ref_after:g}): "
                          "set --after / --reference-after")
    agree = all(row["agree"] for row in rows.values())
    differs = [name for name, row in rows.items() if row["verdict"] == "differs"]
    short = [name for name, row in rows.items() if row["verdict"] == "too short"]
    c_z = lambda row: np.inf if row["z"] is None else row["z"]  # noqa: E731  (both SEs zero, the means differ)
    if args.json:
        print(json.dumps({"run": args.run, "reference": args.reference, "pool_run": args.pool_run or [],
                          "pool_reference": args.pool_reference or [], "after": run_after, "reference_after": ref_after,
                          "max_z": args.max_z, "min_p": args.min_p, "min_samples": args.min_samples, "series": rows,
                          "not_compared": skipped, "differs": differs, "too_short": short, "agree": agree,
                          "verdict": "agree" if agree else "disagree" if differs else "inconclusive"}))
    else:
        print(f"{' + '.join(run_folders)} (time ≥ {run_after:g}) against {' + '.join(ref_folders)} (time ≥ {ref_after:g}); means ± SE "
              f"(autocorrelation-corrected), z = difference / combined SE, Kolmogorov–Smirnov D and p on effective sizes, "
              f"n/τ the smaller effective size")
        print(f"{'series':<22} {'run':>26} {'reference':>26} {'z':>7} {'D':>6} {'p':>8} {'n/τ':>7}")
        mark = {"agrees": "", "differs": "DIFFERS", "too short": "TOO SHORT"}
        for name, row in rows.items():
            r, f = row["run"], row["reference"]
            print(f"{name:<22} {r['mean']:>14.6g} ± {r['stderr']:<9.3g} {f['mean']:>14.6g} ± {f['stderr']:<9.3g} "
                  f"{c_z(row):>7.2f} {row['ks_statistic']:>6.3f} {row['ks_p_value']:>8.2g} {np.inf if row['effective_samples'] is None else row['effective_samples']:>7.1f}  "
                  f"{mark[row['verdict']]}")
        for name, why in skipped.items():
            print(f"{name:<22} not compared: {why}")
        apart = [name for name, row in rows.items() if row["verdict"] == "differs" and not row["chains_agree"]]
        if apart:
            print(f"DIFFERS among the pooled chains: {', '.join(apart)} (a chain's mean lies more than {args.max_z:g} "
                  "combined SEs from the others'; they do not sample one law, or one has not relaxed)")
        if short:
            print(f"TOO SHORT: {', '.join(short)} hold fewer than {args.min_samples:g} effective samples (n/τ_int) in one "
                  "of the runs, so their SEs run low and z means little; run longer, or take the SE from the relaxation "
                  "time (sibm.statistics.relaxation_stderr, docs/mc.md)")
        print(f"agree: every |z| ≤ {args.max_z:g} and p ≥ {args.min_p:g}" if agree
              else f"DISAGREE: some |z| > {args.max_z:g} or p < {args.min_p:g}, or pooled chains apart (marked DIFFERS)" if differs
              else "INCONCLUSIVE: nothing differs, but some series are too short to tell (marked TOO SHORT)")
    return EXIT_OK if agree else EXIT_DISAGREE if differs else EXIT_INCONCLUSIVE


def _parameters(args):
    from sibm.config import parameters_markdown

    print(parameters_markdown(), end="")
    return EXIT_OK


def _bench(args):
    import os

    import jax

    for N in args.sizes:
        if N < 8 or N % 2:
            raise ConfigError(f"--sizes {N}: grid sizes must be even integers ≥ 8")
    if args.points < 0 or args.repeat < 1:
        raise ConfigError(f"--points {args.points} --repeat {args.repeat}: need points ≥ 0 and repeat ≥ 1")
    from sibm.bench import bench_size, table

    print(f"jax {jax.__version__} on {jax.devices()[0].platform}, {os.cpu_count()} CPUs; {args.points} points; ms")
    print(table({N: bench_size(N, args.points, args.repeat) for N in args.sizes}, args.sizes))
    return EXIT_OK


def parser():
    from sibm import units
    from sibm.statistics import MIN_EFFECTIVE_SAMPLES

    p = argparse.ArgumentParser(prog="sibm", description="Stochastic immersed boundary method (Wu, Fai, Atzberger & Peskin 2015).",
                                epilog="exit codes: 0 done, 1 diverged, 2 bad input, 3 unstable (check), 4 disagree (compare), 5 inconclusive (compare), 70 internal error, 130 interrupted, 141 output pipe closed")
    sub = p.add_subparsers(dest="command", required=True)

    def common(q, config=True):
        if config:
            q.add_argument("config", help="TOML configuration file")
            q.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE", help="override a key")
        q.add_argument("--quiet", action="store_true", help="no progress display")

    def cluster_options(q):
        q.add_argument("--scheduler", metavar="ADDRESS", help="a running Dask scheduler (default: a local cluster)")
        q.add_argument("--workers", type=int, help="processes of the local cluster (default: half the cores, at least 1)")

    q = sub.add_parser("run", help="run a configuration into a run folder")
    common(q)
    q.add_argument("--out", help="run folder (default runs/<config name>)")
    q.add_argument("--from", dest="start_from", metavar="FOLDER|FILE", help="start from the positions of this run "
                   "folder's newest checkpoint, for instance a Monte Carlo run's, or of a state file from sibm "
                   "export-state (run.start_from)")
    q.add_argument("--replicas", type=int, metavar="K", help="K independent copies as one batched program "
                   "(sets run.replicas; one run folder each under --out, and ensemble.json)")
    q.set_defaults(func=_run)
    q = sub.add_parser("check", help="validate a configuration; print the stability and cost estimates")
    common(q)
    q.add_argument("--probe-steps", type=int, default=20, metavar="N",
                   help="thermal steps run before a second stability estimate (default 20; 0: none)")
    q.set_defaults(func=_check)
    q = sub.add_parser("resume", help="continue a run from its last checkpoint, or a sweep where it stopped")
    q.add_argument("dir")
    q.add_argument("--steps", type=int, help="run this many more steps (default: up to time.steps)")
    common(q, config=False)
    cluster_options(q)
    q.set_defaults(func=_resume)
    q = sub.add_parser("export-state", help="write a run folder's newest positions to a small file that sibm run "
                       "--from takes (24 bytes per point, without the checkpoint's fluid: to keep or carry a run's state)")
    q.add_argument("dir", help="run folder")
    q.add_argument("file", help="the state file to write, FILE.npz")
    q.set_defaults(func=_export_state)
    q = sub.add_parser("export-series", help="write a run folder's config and time series (no snapshots, no "
                       "checkpoint) to a new folder that sibm compare takes: to keep a run's records where its folder "
                       "does not survive")
    q.add_argument("dir", help="run folder")
    q.add_argument("dest", help="the folder to write (must not exist)")
    q.set_defaults(func=_export_series)
    q = sub.add_parser("status", help="where a run, a batch or a sweep stands (read only; a running one may be inspected)")
    q.add_argument("dirs", nargs="+", metavar="dir", help="run folders, batch folders or sweep folders")
    q.add_argument("--json", action="store_true",
                   help="print one JSON object per folder (fraction_done and one entry per run), a list for several")
    q.set_defaults(func=_status)
    q = sub.add_parser("sweep", help="one run per value of the varied keys (and per seed), on Dask (docs/sweep.md)")
    common(q)
    q.add_argument("--vary", action="append", dest="varied", default=[], type=lambda item: ("vary", item),
                   metavar="KEY=V1,V2,...", help="values of a config key")
    q.add_argument("--vary-log", action="append", dest="varied", type=lambda item: ("vary_log", item),
                   metavar="KEY=START:STOP:NUM", help="NUM values from START to STOP equally spaced in log")
    q.add_argument("--zip", action="store_true", help="vary the keys together, the i-th value of each (all need as "
                   "many values), instead of over every combination")
    q.add_argument("--seeds", metavar="N|A,B,...", help="N seeds from the config's, or these seeds (default: the config's)")
    q.add_argument("--out", help="sweep folder (default sweeps/<config name>)")
    cluster_options(q)
    q.set_defaults(func=_sweep)
    q = sub.add_parser("plot", help="make the figure for a run folder or a sweep folder")
    q.add_argument("dir")
    q.add_argument("--reference", metavar="RUN", help="a vesicle run's exact equilibrium to draw beside it: the "
                   "radius (mean ± SE after its output.equilibration) of RUN, e.g. its Monte Carlo run")
    q.set_defaults(func=_plot)
    q = sub.add_parser("theory", help="theoretical equilibrium radius, volume and pressure (4.19)-(4.20), and of dimers")
    q.add_argument("--particles", type=int, required=True, help="number of solutes N_p")
    q.add_argument("--sigma", type=float, default=units.SURFACE_TENSION, help="surface tension, amu ns^-2 (Table 2)")
    q.add_argument("--T", type=float, default=units.TEMPERATURE, help="temperature, K (Table 2)")
    q.add_argument("--vertices", type=int, help="membrane vertices N_v: also radius_literal_model, the radius of "
                   "the literal model (membrane.scale_entropy_correction = false), whose N_v − 1 degrees of freedom of "
                   "scale push like particles (docs/theory.md); radius is (4.19), the equilibrium of the corrected model")
    q.add_argument("--dimers", action="store_true", help="N/2 dimers of zero-rest-length springs (3.12), hard wall "
                   "(docs/theory.md); needs --spring-k")
    q.add_argument("--spring-k", type=float, help="dimer spring stiffness K, amu ns^-2")
    q.add_argument("--json", action="store_true", help="print one JSON object (keys include radius in nm, volume in nm³)")
    q.set_defaults(func=_theory)
    q = sub.add_parser("compare", help="do two runs sample one equilibrium? (a dynamic run against its Monte Carlo "
                       "reference, docs/mc.md)")
    q.add_argument("run", help="run folder")
    q.add_argument("reference", help="run folder to compare with (for instance the same config with time.scheme = mc)")
    q.add_argument("--pool-run", action="append", metavar="FOLDER",
                   help="another run folder, an independent chain of the run's law, pooled with it (repeat; "
                        "its records after --after or its own equilibration)")
    q.add_argument("--pool-reference", action="append", metavar="FOLDER",
                   help="the same for the reference (for instance a second Monte Carlo run with another seed)")
    q.add_argument("--series", action="append", metavar="NAME", help="a recorded series (repeat; default: all that every folder records)")
    q.add_argument("--after", type=float, help="drop the run's records before this time (default its output.equilibration)")
    q.add_argument("--reference-after", type=float, help="the same for the reference")
    q.add_argument("--max-z", type=float, default=3.0, help="largest |difference| in combined SEs that agrees (default 3)")
    q.add_argument("--min-p", type=float, default=0.01, help="smallest Kolmogorov–Smirnov p-value that agrees (default 0.01)")
    q.add_argument("--min-samples", type=float, default=MIN_EFFECTIVE_SAMPLES,
                   help=f"fewest effective samples n/τ_int a series needs in each folder compared to be judged (default {MIN_EFFECTIVE_SAMPLES:g}; "
                        "fewer: TOO SHORT)")
    q.add_argument("--json", action="store_true", help="print one JSON object")
    q.set_defaults(func=_compare)
    q = sub.add_parser("parameters", help="print docs/parameters.md: every config key, its meaning and default")
    q.set_defaults(func=_parameters)
    q = sub.add_parser("bench", help="ms per step at standard sizes")
    q.add_argument("--sizes", type=int, nargs="+", default=[32, 64])
    q.add_argument("--points", type=int, default=742)
    q.add_argument("--repeat", type=int, default=5)
    q.set_defaults(func=_bench)
    return p


def _error_log(args) -> Path:
    """Where an internal error's traceback goes: the run folder when there is one, else the cwd."""
    folder = getattr(args, "dir", None) or getattr(args, "out", None)
    if folder and Path(folder).is_dir():
        return Path(folder) / "sibm-error.log"
    return Path("sibm-error.log")


COMPILING_COMMANDS = ("run", "check", "resume", "sweep")
"""The commands that build and step a run, for which JAX's compilation cache is turned on (sibm.cache)."""


def main(argv=None) -> int:
    args = parser().parse_args(argv)
    if args.command in COMPILING_COMMANDS:
        from sibm.cache import enable_compilation_cache

        enable_compilation_cache()
    try:
        return args.func(args)
    except ConfigError as error:
        print(f"sibm: error: {error}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except KeyboardInterrupt:
        print("sibm: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
    except BrokenPipeError:  # `sibm status DIR | head`: not a bug, and nothing more to say
        try:  # the interpreter flushes stdout at exit: point it at /dev/null first
            os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        except (OSError, ValueError, AttributeError):
            pass
        return EXIT_PIPE_CLOSED
    except Exception as error:  # a bug: one line here, the traceback in a log file
        log = _error_log(args)
        try:
            log.write_text(traceback.format_exc())
            where = f"traceback in {log}"
        except OSError:
            where = "traceback could not be written"
        print(f"sibm: internal error: {type(error).__name__}: {error} ({where}); please report it", file=sys.stderr)
        return EXIT_INTERNAL


if __name__ == "__main__":
    sys.exit(main())
