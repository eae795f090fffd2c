"""Runs in a run folder: ``start`` a config in a new folder, ``resume`` a folder from its checkpoint.

The step-0 checkpoint is written before anything else, so every run folder is resumable; the
folder is locked for the life of the run (:class:`sibm.io.FolderLock`); ``resume`` validates the
folder, the checkpoint (checksum, with a fallback to the previous generation) and the config
(only ``time.steps`` and the output cadence may change) before it changes anything. A run continued
from a checkpoint is bit for bit the run that was not interrupted (the key of step n is
``fold_in(key, n)``).
"""

import sys
import tomllib
from pathlib import Path
from typing import Optional

import jax
import jax.numpy as jnp
import numpy as np

from sibm import io
from sibm.builder import Simulation, build
from sibm.config import ConfigError, RunConfig, load_config, parse_config, to_toml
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


def start(config: RunConfig, folder: Path, quiet: bool = False) -> Outcome:
    """A new run of ``config`` in ``folder``: resolved config.toml, the step-0 checkpoint, the
    trajectory with its step-0 record, then checkpointed blocks up to ``time.steps``."""
    folder = Path(folder)
    with Interrupt() as interrupt:
        sim = build(config)  # every input check (files, positions, mesh) before anything is written
        _new_folder(folder)
        with io.FolderLock(folder):
            text = to_toml(config)
            io.atomic_write_bytes(folder / io.CONFIG, lambda f: f.write(text.encode()))
            state = sim.initial_state()
            progress = RunProgress(state, 0, 0, np.zeros(sim.fluid.grid.spectral_shape))
            io.save_checkpoint(folder, io.checkpoint_arrays(progress, text))
            io.create_trajectory(folder, sim.faces)
            return _run(sim, folder, progress, text, interrupt, quiet)


def resume(folder: Path, more_steps: Optional[int] = None, quiet: bool = False) -> Outcome:
    """Continue the run in ``folder`` from its checkpoint to ``time.steps``, or ``more_steps``
    beyond the checkpoint."""
    folder = Path(folder)
    if not (folder / io.CONFIG).exists() or not any((folder / n).exists() for n in (io.CHECKPOINT, io.CHECKPOINT_PREVIOUS)):
        raise io.FolderError(f"{str(folder)!r}: not a run folder with a checkpoint (config.toml and checkpoint.npz)")
    with Interrupt() as interrupt, io.FolderLock(folder):
        config = load_config(folder / io.CONFIG)
        ck = io.load_checkpoint(folder, report=_report)
        stored = str(ck["config"])
        _check_same_run(tomllib.loads(to_toml(config)), _resolved(stored, folder), folder)
        step = int(ck["step"])
        if more_steps is not None:
            if more_steps < 1:
                raise io.FolderError(f"--steps {more_steps}: must be ≥ 1")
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
        text = to_toml(config)
        io.atomic_write_bytes(folder / io.CONFIG, lambda f: f.write(text.encode()))
        if n_records:
            io.truncate_trajectory(folder, n_records, n_snapshots)
        else:  # stopped before the step-0 record: start the trajectory again
            io.create_trajectory(folder, sim.faces)
        progress = RunProgress(state, n_records, n_snapshots, ck["modal_sum"])
        return _run(sim, folder, progress, text, interrupt, quiet)


def _resolved(config_text: str, folder: Path) -> dict:
    """The checkpoint's config with every key this version knows, defaults filled in: a key added
    since the run started (at its default) is then no difference."""
    try:
        return tomllib.loads(to_toml(parse_config(tomllib.loads(config_text))))
    except (ConfigError, tomllib.TOMLDecodeError) as error:
        raise io.FolderError(f"{str(folder / io.CHECKPOINT)!r}: its config is not valid for this version of sibm "
                             f"({error})") from None


def _check_same_run(current: dict, stored: dict, folder: Path):
    """Refuse a config.toml edited in a way the checkpoint cannot continue, naming the key."""
    for section in sorted(set(current) | set(stored)):
        a, b = current.get(section), stored.get(section)
        if not isinstance(a, dict) or not isinstance(b, dict):
            if a != b:
                raise io.FolderError(f"{str(folder / io.CONFIG)!r}: {section} = {a!r} differs from the checkpoint's {b!r}; "
                                     "only time.steps and the output cadence may change on resume")
            continue
        for key in sorted(set(a) | set(b)):
            if f"{section}.{key}" not in RESUMABLE_KEYS and a.get(key) != b.get(key):
                raise io.FolderError(f"{str(folder / io.CONFIG)!r}: {section}.{key} = {a.get(key)!r} differs from the "
                                     f"checkpoint's {b.get(key)!r}; only time.steps and the output cadence may change on resume")


def _check_trajectory(folder: Path, n_records: int, n_snapshots: int):
    try:
        series, snapshots = io.trajectory_lengths(folder)
    except (OSError, KeyError) as error:
        raise io.FolderError(f"{str(folder / io.TRAJECTORY)!r}: cannot be read ({error})") from None
    if series < n_records or snapshots < n_snapshots:
        raise io.FolderError(f"{str(folder / io.TRAJECTORY)!r}: holds {series} records and {snapshots} snapshots, "
                             f"fewer than the checkpoint's {n_records} and {n_snapshots}")


def _run(sim: Simulation, folder: Path, progress: RunProgress, text: str, interrupt: Interrupt, quiet: bool) -> Outcome:
    writers = [io.TrajectoryWriter(folder), io.CheckpointWriter(folder, text)]
    if progress.n_records == 0:  # the step-0 record
        state = progress.state
        record = jax.tree_util.tree_map(lambda v: np.asarray(v)[None], jax.jit(sim.observe)(sim.stepper, state))
        record["step"] = np.asarray(state.step)[None]
        modal = progress.modal_sum if sim.accumulate is None else np.asarray(jax.jit(sim.accumulate)(sim.stepper, state))
        progress = RunProgress(state, 1, 1, modal)
        for w in writers:
            w.block(sim, record, progress)
    show = not quiet and sys.stderr.isatty()
    outcome = run_loop(sim, progress, sim.config.time.steps, writers, interrupt, show_progress=show)
    if outcome is Outcome.INTERRUPTED:
        _report(f"interrupted; resume with `sibm resume {folder}`")
    return outcome
