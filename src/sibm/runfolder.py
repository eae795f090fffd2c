"""Runs in a run folder: ``start`` a config in a new folder, ``resume`` a folder from its checkpoint.

The step-0 checkpoint is written before anything else, so every run folder is resumable; the
folder is locked for the life of the run (:class:`sibm.io.FolderLock`); ``resume`` validates the
folder, the checkpoint (checksum, with a fallback to the previous generation) and the config
(only ``time.steps`` and the output cadence may change) before it changes anything. A run continued
from a checkpoint is bit for bit the run that was not interrupted (the key of step n is
``fold_in(key, n)``).

A batch (``run.replicas`` = K > 1) is a folder with the batch's config.toml, K ordinary run folders
``replica_000`` … (each resumable alone, its config naming its ``run.replica_index``) and
ensemble.json; its replicas are advanced as one vmapped program (:class:`sibm.run.BatchRunner`).
"""

import sys
import tomllib
from contextlib import ExitStack
from pathlib import Path
from typing import NamedTuple, Optional

import jax
import jax.numpy as jnp
import numpy as np

from sibm import io
from sibm.builder import Simulation, build, with_step_defaults
from sibm.config import ConfigError, RunConfig, load_config, parse_config, replica_configs, to_toml
from sibm.run import Interrupt, Outcome, RunProgress, run_loop

RESUMABLE_KEYS = ("time.steps", "output.every", "output.snapshot_every", "output.checkpoint_every",
                  "output.equilibration")
"""Keys of config.toml that may differ from the checkpoint's config when a run is resumed."""


def _report(message: str):
    print(f"sibm: {message}", file=sys.stderr, flush=True)


def _new_folder(folder: Path):
    """Create ``folder`` for a new run: refuse a run folder, a file, a non-empty folder, or one
    that cannot be created."""
    try:
        _check_new_folder(folder)
        folder.mkdir(parents=True, exist_ok=True)
        (folder / io.LOCK).touch()
    except OSError as error:
        raise io.FolderError(f"--out {str(folder)!r}: cannot be written ({error.strerror or error})") from None


def _check_new_folder(folder: Path):
    if (folder / io.CONFIG).exists():
        raise io.FolderError(f"--out {str(folder)!r}: already holds a run; use `sibm resume {folder}` or another --out")
    if folder.exists() and not folder.is_dir():
        raise io.FolderError(f"--out {str(folder)!r}: exists and is not a folder")
    if folder.is_dir() and any(folder.iterdir()):
        raise io.FolderError(f"--out {str(folder)!r}: a non-empty folder that is not a run; choose an empty or new folder")


class _Run(NamedTuple):
    """One run (or replica) ready to go: its simulation, folder, progress and resolved config text."""

    sim: Simulation
    folder: Path
    progress: RunProgress
    text: str


def replica_folder(folder: Path, index: int) -> Path:
    """The run folder of replica ``index`` of the batch in ``folder``."""
    return Path(folder) / f"replica_{index:03d}"


def replica_folders(folder: Path) -> list[Path]:
    """The replicas' run folders when ``folder`` is a batch (``run.replicas`` > 1), else []."""
    folder = Path(folder)
    if (folder / io.TRAJECTORY).exists() or not (folder / io.CONFIG).exists():
        return []
    count = load_config(folder / io.CONFIG).run.replicas
    return [replica_folder(folder, k) for k in range(count)] if count > 1 else []


def start(config: RunConfig, folder: Path, quiet: bool = False) -> Outcome:
    """A new run of ``config`` in ``folder``: resolved config.toml (with the step's defaults derived
    from the initial positions: :func:`sibm.builder.with_step_defaults`), the step-0 checkpoint, the
    trajectory with its step-0 record, then checkpointed blocks up to ``time.steps``. With
    ``run.replicas`` = K > 1, ``folder`` holds the batch's config.toml and K run folders
    (:func:`replica_folder`), advanced together, and ensemble.json at the end."""
    folder = Path(folder)
    with Interrupt() as interrupt, ExitStack() as locks:
        configs = replica_configs(config)
        sims = [build(c) for c in configs]  # every input check (files, positions, mesh) before anything is written
        _check_batchable(sims)
        texts = [to_toml(with_step_defaults(sim.config, sim.stepper)) for sim in sims]
        states = [sim.initial_state() for sim in sims]  # and run.start_from's folder
        _new_folder(folder)
        locks.enter_context(io.FolderLock(folder))
        runs = []
        for index, (sim, text, state) in enumerate(zip(sims, texts, states)):
            sub = folder if len(sims) == 1 else replica_folder(folder, index)
            if sub != folder:
                _new_folder(sub)
                locks.enter_context(io.FolderLock(sub))
            _write_config(sub, text)
            progress = RunProgress(state, 0, 0, np.zeros(sim.fluid.grid.spectral_shape))
            io.save_checkpoint(sub, io.checkpoint_arrays(progress, text))
            io.create_trajectory(sub, sim.faces)
            runs.append(_Run(sim, sub, progress, text))
        if len(sims) > 1:  # last: a batch folder with a config.toml has all its replicas
            _write_config(folder, to_toml(with_step_defaults(config, sims[0].stepper)))  # replicas share one step
        return _run(runs, folder, interrupt, quiet)


def resume(folder: Path, more_steps: Optional[int] = None, quiet: bool = False) -> Outcome:
    """Continue the run in ``folder`` from its checkpoint to ``time.steps``, or ``more_steps``
    beyond the checkpoint; a batch (``run.replicas`` > 1) continues all its replicas together."""
    folder = Path(folder)
    with Interrupt() as interrupt, ExitStack() as locks:
        if not (folder / io.CONFIG).exists():
            raise io.FolderError(f"{str(folder)!r}: not a run folder with a checkpoint (config.toml and checkpoint.npz)")
        if more_steps is not None and more_steps < 1:
            raise io.FolderError(f"--steps {more_steps}: must be ≥ 1")
        config = load_config(folder / io.CONFIG)
        if config.run.replicas == 1:
            run = _continue(folder, more_steps, None, locks)
            _make_ready(run)
            return _run([run], folder, interrupt, quiet)
        locks.enter_context(io.FolderLock(folder))
        runs, stopped = _continue_batch(folder, config, more_steps, locks)
        data = config.model_dump()
        data["time"]["steps"] = runs[0].sim.config.time.steps
        _write_config(folder, to_toml(parse_config(data)))
        return _run(runs, folder, interrupt, quiet, stopped)


def _continue_batch(folder: Path, config: RunConfig, more_steps: Optional[int], locks: ExitStack):
    """The replicas of the batch in ``folder`` (validated, then made ready) and which of them had
    diverged (they stay stopped). The running ones must be at one step; the target is the batch's
    ``time.steps``, or ``more_steps`` beyond that step."""
    K = config.run.replicas
    missing = [k for k in range(K) if not (replica_folder(folder, k) / io.CONFIG).exists()]
    if missing or (replica_folder(folder, K) / io.CONFIG).exists():
        found = len(list(folder.glob("replica_*")))
        raise io.FolderError(f"{str(folder / io.CONFIG)!r}: run.replicas = {K}, but the folder holds {found} replica "
                             f"folder(s); a batch cannot change its number of replicas")
    stopped = [(replica_folder(folder, k) / io.LAST_GOOD).exists() for k in range(K)]
    if all(stopped):
        raise io.FolderError(f"{str(folder)!r}: every replica of the batch diverged (each has {io.LAST_GOOD}); nothing to resume")
    steps = [int(io.load_checkpoint(replica_folder(folder, k), report=_report)["step"]) for k in range(K)]
    running = sorted({s for s, d in zip(steps, stopped) if not d})
    if len(running) > 1:
        raise io.FolderError(f"{str(folder)!r}: its running replicas' checkpoints are at different steps "
                             f"({', '.join(map(str, steps))}); resume them one by one")
    data = config.model_dump()
    if more_steps is not None:
        data["time"]["steps"] = running[0] + more_steps
    runs = [_continue(replica_folder(folder, k), None, c, locks)
            for k, c in enumerate(replica_configs(parse_config(data)))]
    _check_batchable([r.sim for r in runs])
    for r in runs:
        _make_ready(r)
    return runs, stopped


def _continue(folder: Path, more_steps: Optional[int], batch: Optional[RunConfig], locks: ExitStack) -> _Run:
    """The run in ``folder`` as of its checkpoint, validated (nothing written: :func:`_make_ready`),
    to go on to ``time.steps``, or ``more_steps`` beyond the checkpoint. For a replica,
    ``batch`` is its config as the batch's config.toml says it: it must be the same run, and its
    ``time.steps`` and output cadence are the batch's."""
    if not (folder / io.CONFIG).exists() or not any((folder / n).exists() for n in (io.CHECKPOINT, io.CHECKPOINT_PREVIOUS)):
        raise io.FolderError(f"{str(folder)!r}: not a run folder with a checkpoint (config.toml and checkpoint.npz)")
    locks.enter_context(io.FolderLock(folder))
    config = load_config(folder / io.CONFIG)
    if batch is not None:
        _check_same_run(tomllib.loads(to_toml(batch)), tomllib.loads(to_toml(config)), folder.parent,
                        f"{folder.name}/{io.CONFIG}'s")
        config = batch
    ck = io.load_checkpoint(folder, report=_report)
    stored = _resolved(str(ck["config"]), folder)
    if config.time.scheme == "multirate" and config.multirate.fluid_solve is None and int(ck["n_records"]):
        config = _fluid_solve_as_started(config, folder)
        if stored["multirate"].get("fluid_solve") is None:
            stored["multirate"]["fluid_solve"] = config.multirate.fluid_solve
    if config.time.scheme == "multirate" and config.multirate.midpoint_interpolation is None and int(ck["n_records"]):
        config = _midpoint_interpolation_as_started(config)
        if stored["multirate"].get("midpoint_interpolation") is None:
            stored["multirate"]["midpoint_interpolation"] = False
    if config.time.scheme == "multirate" and config.multirate.slip_metropolis is None and int(ck["n_records"]):
        config = _slip_metropolis_as_started(config, folder)
        if stored["multirate"].get("slip_metropolis") is None:
            stored["multirate"]["slip_metropolis"] = config.multirate.slip_metropolis
    _check_same_run(tomllib.loads(to_toml(config)), stored, folder)
    step = int(ck["step"])
    if more_steps is not None:
        data = config.model_dump()
        data["time"]["steps"] = step + more_steps
        config = parse_config(data)  # the cross-key checks on the new length
    sim = build(config)
    state = sim.stepper.init(jnp.asarray(ck["X"]), jnp.asarray(ck["u_hat"]))._replace(step=jnp.asarray(ck["step"]))
    if state.X.shape != sim.X0.shape or state.u_hat.shape != (3,) + sim.fluid.grid.spectral_shape:
        raise io.FolderError(f"{str(folder / io.CHECKPOINT)!r}: its state does not fit config.toml "
                             f"(positions {state.X.shape}, expected {sim.X0.shape})")
    n_records, n_snapshots = int(ck["n_records"]), int(ck["n_snapshots"])
    if n_records:
        _check_trajectory(folder, n_records, n_snapshots)
    return _Run(sim, folder, RunProgress(state, n_records, n_snapshots, ck["modal_sum"]), to_toml(config))


def _fluid_solve_as_started(config, folder: Path):
    """``config`` with multirate.fluid_solve as the run in ``folder`` started: solved if and only
    if its trajectory records the solver's iterations. For a folder written before the key was
    recorded in config.toml (2026-12-20, when its default grew to meshes finer than the kernel),
    so that it goes on with its own step."""
    data = config.model_dump()
    data["multirate"]["fluid_solve"] = "solver_iterations" in io.series_names(folder)
    return parse_config(data)


def _midpoint_interpolation_as_started(config):
    """``config`` with multirate.midpoint_interpolation = false: a folder written before the key
    was recorded (2026-12-21, when the default became true for the fluid solve on a mesh finer than
    the kernel) interpolated at X."""
    data = config.model_dump()
    data["multirate"]["midpoint_interpolation"] = False
    return parse_config(data)


def _slip_metropolis_as_started(config, folder: Path):
    """``config`` with multirate.slip_metropolis as the run in ``folder`` started: adjusted if and
    only if its trajectory records the acceptance. For a folder written before the key was
    recorded (2026-12-21, when it became the default for normal slip on a mesh finer than the
    kernel)."""
    data = config.model_dump()
    data["multirate"]["slip_metropolis"] = "slip_acceptance" in io.series_names(folder)
    return parse_config(data)


def _make_ready(run: _Run):
    """Write a validated run's config.toml and cut its trajectory back to its checkpoint."""
    _write_config(run.folder, run.text)
    if run.progress.n_records:
        io.truncate_trajectory(run.folder, run.progress.n_records, run.progress.n_snapshots)
    else:  # stopped before the step-0 record: start the trajectory again
        io.create_trajectory(run.folder, run.sim.faces)


def _write_config(folder: Path, text: str):
    io.atomic_write_bytes(folder / io.CONFIG, lambda f: f.write(text.encode()))


def _check_batchable(sims):
    """Replicas run as one program need one step: refuse replicas whose steps differ (a default
    derived from the initial positions, such as mc.step_size, can differ between replicas)."""
    first = sims[0].stepper
    leaves, tree = jax.tree_util.tree_flatten(first)
    for index, sim in enumerate(sims[1:], 1):
        other, other_tree = jax.tree_util.tree_flatten(sim.stepper)
        if other_tree != tree or not all(np.array_equal(np.asarray(a), np.asarray(b)) for a, b in zip(leaves, other)):
            raise ConfigError(f"run.replicas = {len(sims)}: replica {index}'s step differs from replica 0's (a default "
                              "that depends on the initial positions, such as mc.step_size or mc.dilation_step or "
                              "implicit.slip_substeps or multirate.slip_substeps); set it in the config")


def _resolved(config_text: str, folder: Path) -> dict:
    """The checkpoint's config with every key this version knows, defaults filled in: a key added
    since the run started (at its default) is then no difference."""
    try:
        return tomllib.loads(to_toml(parse_config(tomllib.loads(config_text))))
    except (ConfigError, tomllib.TOMLDecodeError) as error:
        raise io.FolderError(f"{str(folder / io.CHECKPOINT)!r}: its config is not valid for this version of sibm "
                             f"({error})") from None


def _check_same_run(current: dict, stored: dict, folder: Path, other: str = "the checkpoint's"):
    """Refuse ``folder``'s config.toml edited in a way the checkpoint (or, for a batch, a replica:
    ``other``) cannot continue, naming the key."""
    for section in sorted(set(current) | set(stored)):
        a, b = current.get(section), stored.get(section)
        if not isinstance(a, dict) or not isinstance(b, dict):
            if a != b:
                raise io.FolderError(f"{str(folder / io.CONFIG)!r}: {section} = {a!r} differs from {other} {b!r}; "
                                     "only time.steps and the output cadence may change on resume")
            continue
        for key in sorted(set(a) | set(b)):
            if f"{section}.{key}" not in RESUMABLE_KEYS and a.get(key) != b.get(key):
                raise io.FolderError(f"{str(folder / io.CONFIG)!r}: {section}.{key} = {a.get(key)!r} differs from "
                                     f"{other} {b.get(key)!r}; only time.steps and the output cadence may change on resume")


def _check_trajectory(folder: Path, n_records: int, n_snapshots: int):
    try:
        series, snapshots = io.trajectory_lengths(folder)
    except (OSError, KeyError) as error:
        raise io.FolderError(f"{str(folder / io.TRAJECTORY)!r}: cannot be read ({error})") from None
    if series < n_records or snapshots < n_snapshots:
        raise io.FolderError(f"{str(folder / io.TRAJECTORY)!r}: holds {series} records and {snapshots} snapshots, "
                             f"fewer than the checkpoint's {n_records} and {n_snapshots}")


def _run(runs: list, folder: Path, interrupt: Interrupt, quiet: bool, stopped=()) -> Outcome:
    """Run ``runs`` (one, or a batch's replicas, of which ``stopped`` diverged before) to their
    ``time.steps``; a batch writes ensemble.json in ``folder`` at the end. The outcome:
    interrupted, else diverged if any replica diverged, else done."""
    writers = []
    first = runs[0].sim  # the replicas' observers are the same (one config): compile them once
    observe = jax.jit(first.observe)
    accumulate = None if first.accumulate is None else jax.jit(first.accumulate)
    for index, r in enumerate(runs):
        writers.append([io.TrajectoryWriter(r.folder), io.CheckpointWriter(r.folder, r.text)])
        if r.progress.n_records == 0:  # the step-0 record
            sim, state = r.sim, r.progress.state
            record = jax.tree_util.tree_map(lambda v: np.asarray(v)[None], observe(sim.stepper, state))
            record["step"] = np.asarray(state.step)[None]
            modal = r.progress.modal_sum if accumulate is None else np.asarray(accumulate(sim.stepper, state))
            runs[index] = r._replace(progress=RunProgress(state, 1, 1, modal))
            for w in writers[-1]:
                w.block(sim, record, runs[index].progress)
    show = not quiet and sys.stderr.isatty()
    outcomes = run_loop([r.sim for r in runs], [r.progress for r in runs], runs[0].sim.config.time.steps, writers,
                        interrupt, show_progress=show, stopped=stopped)
    if len(runs) > 1:
        io.write_ensemble_summary(folder, [r.folder for r in runs], [o.value for o in outcomes])
    outcome = next((o for o in (Outcome.INTERRUPTED, Outcome.DIVERGED) if o in outcomes), Outcome.DONE)
    if outcome is Outcome.INTERRUPTED:
        _report(f"interrupted; resume with `sibm resume {folder}`")
    return outcome
