"""Running a simulation: blocks of recorded steps under a divergence guard, and the checkpointed
run loop that hands each block to its writers.

- :class:`BlockRunner` records ``observe`` every k steps in jitted blocks (``lax.scan``), evaluating
  the guard on the device at every record. It compiles once per block length, so a run compiles
  at most twice (a shorter last block), whatever its output cadence.
- :func:`run_loop` runs blocks of ``output.checkpoint_every`` steps up to a target step and calls
  each writer's ``block`` after every block, ``diverged`` when the guard stops the run and
  ``finish`` at the end (writers: :mod:`sibm.io`; the physics knows nothing of files). It
  returns an :class:`Outcome`; the CLI maps outcomes to exit codes.

A guard failure raises :class:`DivergenceError`, which names the problem and the first recorded
step where it was seen, and carries the last state that passed the check and every record up to it.
"""

import copy
import signal
import sys
import threading
import time
from enum import Enum
from typing import Callable, NamedTuple, Optional, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from sibm.integrator import State, simulate, simulate_batch
from sibm.mesh import inverted_triangles, winding_number
from sibm.solutes import CellGrid, cell_overflow


class BlockResult(NamedTuple):
    state: State  # the final state
    records: dict  # NumPy series, with "status" and "step"
    accumulated: object  # Σ accumulate(stepper, state) over the records (None without ``accumulate``)


class Guard(NamedTuple):
    """A divergence check: ``failed(system, state) -> bool`` (on the device) and what it means."""

    message: str
    failed: Callable


def finite_guard() -> Guard:
    def failed(system, s):
        return ~(jnp.all(jnp.isfinite(s.X)) & jnp.all(jnp.isfinite(s.u_hat.real)) & jnp.all(jnp.isfinite(s.u_hat.imag)))

    return Guard("a non-finite value appeared in the fluid velocity or the positions", failed)


def ball_escape_guard(center, limit: float) -> Guard:
    """A solute farther than ``limit`` from ``center`` (the well (4.8): R + 2c)."""
    center = np.asarray(center, dtype=float)
    return Guard("a solute left its confinement", lambda system, s: jnp.any(
        jnp.linalg.norm(system.split(s.X).solutes - center, axis=-1) > limit))


def membrane_escape_guard() -> Guard:
    """A solute outside the membrane (winding number below ½)."""
    def failed(system, s):
        points = system.split(s.X)
        return ~jnp.all(winding_number(points.solutes, points.membrane, system.mesh) > 0.5)

    return Guard("a solute left its confinement", failed)


def inverted_triangle_guard() -> Guard:
    return Guard("a membrane triangle inverted",
                 lambda system, s: inverted_triangles(system.split(s.X).membrane, system.mesh) > 0)


def cell_overflow_guard(cells: CellGrid) -> Guard:
    return Guard("an interaction cell overflowed (membrane vertices crowded beyond the cell list's capacity)",
                 lambda system, s: cell_overflow(system.split(s.X).membrane, cells))


def solver_guard(tolerance: float, max_iterations: int) -> Guard:
    """A step whose linear solve missed its tolerance (implicit, or multirate's fluid solve; counted in the
    state's :class:`sibm.integrator.SolverStats` since it was made, so no step goes unseen)."""
    return Guard(f"the step's linear solve did not converge (relative residual above implicit.tolerance = "
                 f"{tolerance:g} after implicit.max_iterations = {max_iterations} GMRES iterations; raise "
                 "implicit.max_iterations, or implicit.slip_substeps for the implicit step, or lower time.dt; "
                 "docs/implicit.md)",
                 lambda system, s: s.solver.failures > 0)


def guard_status(guards: Sequence[Guard]) -> Callable:
    """``status(stepper, state)``: 0 when every guard passes, else 1 + the index of the first that
    fails (the ``status`` of :class:`BlockRunner`, with ``messages`` = the guards' messages)."""
    guards = tuple(guards)

    def status(stepper, state):
        code = jnp.asarray(0)
        for index in reversed(range(len(guards))):
            code = jnp.where(guards[index].failed(stepper.system, state), index + 1, code)
        return code

    return status


class DivergenceError(RuntimeError):
    """A run stopped by the guard: ``code`` (1 + the guard's index), its ``message``, the first
    recorded ``step`` where it failed; ``last_good`` is the last state that passed it."""

    def __init__(self, code: int, message: str, step: int, time_ns: float, last_good: State, records: dict):
        self.code, self.message, self.step, self.time = code, message, step, time_ns
        self.last_good, self.records = last_good, records
        super().__init__(f"{message} at step {step} (t = {time_ns:g} ns); the last good state is step {int(last_good.step)}")


class BlockRunner:
    """Blocks of ``observe(stepper, state)`` (a dict of scalars) recorded every ``every`` steps.

    ``status(stepper, state)`` (an int on the device, 0 = sound, else an index into ``messages``
    counted from 1) is recorded with every record; the first non-zero value raises
    :class:`DivergenceError`. ``record_after`` and ``accumulate`` as in
    :func:`sibm.integrator.simulate`. The observe function is composed once here, so every call
    with the same number of records reuses one compiled program.
    """

    def __init__(self, stepper, key, observe: Callable, every: int, status: Optional[Callable] = None,
                 messages: Sequence[str] = (), accumulate: Optional[Callable] = None, record_after: bool = False):
        self.stepper, self.key, self.every, self.status = stepper, key, every, status
        self.messages, self.accumulate, self.record_after = tuple(messages), accumulate, record_after

        def observe_with_status(st, s):
            out = dict(observe(st, s))
            out["status"] = status(st, s) if status is not None else jnp.asarray(0)
            out["step"] = s.step
            return out

        self._observe = observe_with_status
        self._check = jax.jit(status) if status is not None else None

    def _simulate(self, state: State, n_records: int):
        return simulate(self.stepper, state, self.key, n_records, self.every, self._observe,
                        accumulate=self.accumulate, record_after=self.record_after)

    def __call__(self, state: State, n_records: int) -> BlockResult:
        new_state, records, block_sum = self._simulate(state, n_records)
        return self.checked(state, new_state, records, block_sum)

    def with_key(self, key) -> "BlockRunner":
        """This runner (its compiled observe and check) for another key: a replica of a batch."""
        runner = copy.copy(self)
        runner.key = key
        return runner

    def checked(self, state: State, new_state: State, records: dict, block_sum) -> BlockResult:
        """The block from ``state`` to ``new_state`` with its records, or :class:`DivergenceError`
        at the first record whose status is not 0."""
        records = jax.tree_util.tree_map(np.asarray, records)
        # record i is the state at block start + (i + offset) k; without record_after the block's
        # final state (the next block's first record) is checked too
        offset = 1 if self.record_after else 0
        statuses = records["status"]
        if not self.record_after:
            statuses = np.append(statuses, int(self._check(self.stepper, new_state)) if self._check else 0)
        bad = np.nonzero(statuses)[0]
        if bad.size:
            first = int(bad[0])
            good_records = first + offset - 1  # records' worth of steps from the block start to the last good state
            last_good = state
            if good_records > 0:
                last_good, _, _ = simulate(self.stepper, state, self.key, good_records, self.every, self._observe)
            step = int(state.step) + (first + offset) * self.every
            code = int(statuses[first])
            message = self.messages[code - 1] if code <= len(self.messages) else f"the guard returned status {code}"
            raise DivergenceError(code, message, step, step * self.stepper.dt, last_good,
                                  {k: v[:first] for k, v in records.items()})
        if block_sum is not None:
            block_sum = jax.tree_util.tree_map(np.asarray, block_sum)
        return BlockResult(new_state, records, block_sum)

    def records(self, state: State, n_records: int, per_block: int = 1000, progress: Optional["ProgressPrinter"] = None):
        """``n_records`` records in blocks of at most ``per_block``, concatenated: (final state,
        records, sum of ``accumulate`` or None)."""
        collected, total, done = {}, None, 0
        while done < n_records:
            n = min(per_block, n_records - done)
            try:
                result = self(state, n)
            except DivergenceError as error:
                error.records = _concatenate(collected, error.records)
                raise
            collected = _concatenate(collected, result.records)
            if result.accumulated is not None:
                total = result.accumulated if total is None else jax.tree_util.tree_map(np.add, total, result.accumulated)
            state, done = result.state, done + n
            if progress is not None:
                progress.update(int(state.step), result.records)
        return BlockResult(state, collected, total)


class BatchRunner:
    """Replicas of one run (the same stepper, observe and guard, each its own key) advanced together
    as one vmapped program (:func:`sibm.integrator.simulate_batch`) and each checked as
    :class:`BlockRunner` checks a run. A batch of one is that runner's own program, unchanged."""

    def __init__(self, runner: BlockRunner, keys: Sequence):
        self.runners = tuple(runner.with_key(k) for k in keys)
        self.keys = jnp.stack(list(keys))

    @classmethod
    def of(cls, sims: Sequence, every: int) -> "BatchRunner":
        """The runner of a run's or a batch's :class:`sibm.builder.Simulation` objects: the first
        one's step, observers and guard, records every ``every`` steps after each stretch of steps."""
        first = sims[0]
        template = BlockRunner(first.stepper, first.key, first.observe, every, first.status, first.messages,
                               accumulate=first.accumulate, record_after=True)
        return cls(template, [sim.key for sim in sims])

    def __call__(self, states: Sequence[State], n_records: int, active: Sequence[bool]) -> list:
        """Each replica's :class:`BlockResult`, or its :class:`DivergenceError`, or None where
        ``active`` is false (a replica that stopped: it is advanced and its block discarded)."""
        if len(self.runners) == 1:
            return [_result_or_error(lambda: self.runners[0](states[0], n_records))]
        r = self.runners[0]
        batch = jax.tree_util.tree_map(lambda *x: jnp.stack(x), *states)
        new, records, sums = simulate_batch(r.stepper, batch, self.keys, n_records, r.every, r._observe,
                                            accumulate=r.accumulate, record_after=r.record_after)
        records, sums = (jax.tree_util.tree_map(np.asarray, x) for x in (records, sums))
        out = []
        for i, runner in enumerate(self.runners):
            pick = lambda tree: jax.tree_util.tree_map(lambda v: v[i], tree)  # noqa: E731
            out.append(_result_or_error(lambda: runner.checked(states[i], pick(new), pick(records), pick(sums)))
                       if active[i] else None)
        return out


def _result_or_error(block: Callable):
    try:
        return block()
    except DivergenceError as error:
        return error


def _concatenate(collected: dict, records: dict) -> dict:
    return {k: np.concatenate([collected[k], v]) if k in collected else v for k, v in records.items()}


class ProgressPrinter:
    """One line per block on stderr: step, steps/s, ETA and the latest value of the first of
    ``shown`` that is recorded. Silent when ``enabled`` is false."""

    def __init__(self, target_step: int, first_step: int = 0, enabled: bool = True,
                 shown: Sequence[str] = ("radius", "wall_pressure", "temperature"), label: str = "step"):
        self.target, self.first, self.enabled, self.shown, self.label = target_step, first_step, enabled, shown, label
        self.start = time.perf_counter()

    def update(self, step: int, records: dict):
        if not self.enabled:
            return
        rate = (step - self.first) / max(time.perf_counter() - self.start, 1e-9)
        name = next((k for k in self.shown if k in records), None)
        value = f"  {name} = {float(records[name][-1]):.6g}" if name else ""
        print(f"{self.label} {step}/{self.target}  {rate:.1f} steps/s  ETA {(self.target - step) / max(rate, 1e-9):.0f} s{value}",
              file=sys.stderr, flush=True)


class Outcome(Enum):
    DONE = "done"
    DIVERGED = "diverged"
    INTERRUPTED = "interrupted"


class RunProgress(NamedTuple):
    """Where a run stands: the state, how many records and snapshots are written, and the sum of
    the modal temperatures over those records (for their time average, (4.7))."""

    state: State
    n_records: int
    n_snapshots: int
    modal_sum: np.ndarray


class Interrupt:
    """SIGINT sets a flag; the run loop stops after the block in progress (its checkpoint is written).
    Off the main thread (a run inside a Dask worker, :mod:`sibm.sweep`) Python cannot catch
    signals: there the run's process is stopped by its owner and resumes from its last checkpoint."""

    def __init__(self):
        self.requested = False

    def __enter__(self):
        self.installed = threading.current_thread() is threading.main_thread()
        if self.installed:
            self.previous = signal.signal(signal.SIGINT, self._handle)
        return self

    def _handle(self, *_):
        self.requested = True
        print("interrupt: finishing the current block and writing a checkpoint", file=sys.stderr, flush=True)

    def __exit__(self, *exc):
        if self.installed:
            signal.signal(signal.SIGINT, self.previous)


def run_loop(sims: Sequence, progresses: Sequence[RunProgress], target_step: int, writers: Sequence[Sequence],
             interrupt: Interrupt, show_progress: bool = False, stopped: Sequence[bool] = ()) -> list:
    """Blocks of ``output.checkpoint_every`` steps (the last may be shorter) from ``progresses`` to
    ``target_step``, recorded every ``output.every`` steps after each stretch of steps, for one run
    or the replicas of a batch (``sims``, their progress and writers, all at the same step; the
    batch as one program, :class:`BatchRunner`). After each block each of a replica's writers'
    ``block(sim, records, progress)`` is called with its updated :class:`RunProgress`; on
    divergence ``diverged(sim, error, progress)`` with its progress as of the last block (the error
    carries the records since), and that replica stops while the others go on; at the end
    ``finish(sim, progress, outcome)``. ``stopped`` marks replicas that diverged before (a batch
    resumed): they stay as they are. A stopped replica's slot in the batch is given a running
    replica's state, whose block is discarded (so it costs no more than that one). Returns each
    replica's :class:`Outcome`."""
    out = sims[0].config.output
    runner = BatchRunner.of(sims, out.every)
    progresses = list(progresses)
    active = [not s for s in stopped] or [True] * len(sims)
    outcomes = [Outcome.DONE if a else Outcome.DIVERGED for a in active]
    step = int(progresses[active.index(True)].state.step) if any(active) else target_step
    printer = ProgressPrinter(target_step, step, show_progress)
    while step < target_step and any(active):
        n = min(out.checkpoint_every, target_step - step) // out.every
        running = progresses[active.index(True)].state
        results = runner([p.state if a else running for p, a in zip(progresses, active)], n, active)
        shown = None
        for i, result in enumerate(results):
            if isinstance(result, DivergenceError):
                label = f"replica {i}: " if len(sims) > 1 else ""
                print(f"sibm: {label}run stopped: {result}; kept last_good.npz and the last checkpoint", file=sys.stderr, flush=True)
                for w in writers[i]:
                    w.diverged(sims[i], result, progresses[i])
                outcomes[i], active[i] = Outcome.DIVERGED, False
            elif result is not None:
                progresses[i] = _advanced(progresses[i], result.state, result.records, result.accumulated, out.snapshot_every)
                for w in writers[i]:
                    w.block(sims[i], result.records, progresses[i])
                step, shown = int(result.state.step), shown or result
        if shown is not None:
            printer.update(step, shown.records)
        if interrupt.requested:
            outcomes = [Outcome.INTERRUPTED if a else o for a, o in zip(active, outcomes)]
            break
    for sim, progress, outcome, ws in zip(sims, progresses, outcomes, writers):
        for w in ws:
            w.finish(sim, progress, outcome)
    return outcomes


def _advanced(progress: RunProgress, state: State, records: dict, modal, snapshot_every: int) -> RunProgress:
    n_snapshots = int(np.sum(records["step"] % snapshot_every == 0))
    modal_sum = progress.modal_sum if modal is None else progress.modal_sum + modal
    return RunProgress(state, progress.n_records + len(records["step"]), progress.n_snapshots + n_snapshots, modal_sum)
