"""Running blocks of steps with progress, time series on the host, and a divergence guard.

The guard is evaluated on the device at every recorded step: a non-finite value, a solute outside
its confinement, an inverted triangle or an overfull interaction cell stops the run. The run then
raises :class:`DivergenceError`, which names the problem and the first recorded step where it was
seen, and carries the last state that passed the check and every record up to it.
"""

import sys
import time
from typing import Callable, NamedTuple, Optional

import jax
import jax.numpy as jnp
import numpy as np

from sibm.integrator import Model, Setup, State, simulate
from sibm.mesh import inverted_triangles, winding_number
from sibm.model import System, SystemParams
from sibm.solutes import cell_overflow

STATUS_MESSAGES = {
    1: "a non-finite value appeared in the fluid velocity or the positions",
    2: "a solute left its confinement",
    3: "a membrane triangle inverted",
    4: "an interaction cell overflowed (membrane vertices crowded beyond the cell list's capacity)",
}


class BlockResult(NamedTuple):
    state: State  # the final state
    records: dict  # NumPy series, with "status" and "step"
    accumulated: object  # Σ accumulate(state) over the records (None without ``accumulate``)


class DivergenceError(RuntimeError):
    """A run stopped by the guard; ``last_good`` is the last state that passed it."""

    def __init__(self, status: int, step: int, time_ns: float, last_good: State, records: dict):
        self.status, self.step, self.time, self.last_good, self.records = status, step, time_ns, last_good, records
        super().__init__(f"{STATUS_MESSAGES[status]} at step {step} (t = {time_ns:g} ns); "
                         f"the last good state is step {int(last_good.step)}")


def system_status(system: Optional[System], params: Optional[SystemParams], state: State, escape_margin: float):
    """0 when the state is sound, else the code of :data:`STATUS_MESSAGES` (on the device)."""
    finite = jnp.all(jnp.isfinite(state.X)) & jnp.all(jnp.isfinite(state.u_hat.real)) & jnp.all(jnp.isfinite(state.u_hat.imag))
    status = jnp.where(finite, 0, 1)
    if system is None:
        return status
    membrane, solutes = system.split(state.X)
    if system.n_solutes and system.confinement == "sphere":
        r = jnp.linalg.norm(solutes - params.well_center, axis=-1)
        status = jnp.where((status == 0) & jnp.any(r > params.well_radius + escape_margin), 2, status)
    if system.n_solutes and system.confinement == "membrane":
        inside = winding_number(solutes, membrane, params.mesh) > 0.5
        status = jnp.where((status == 0) & ~jnp.all(inside), 2, status)
    if system.n_membrane:
        status = jnp.where((status == 0) & (inverted_triangles(membrane, params.mesh) > 0), 3, status)
    if system.cells is not None:
        status = jnp.where((status == 0) & cell_overflow(membrane, system.cells), 4, status)
    return status


def run_blocks(setup: Setup, model: Model, state: State, key, n_records: int, record_every: int,
               observe: Callable, records_per_block: int = 100, status: Optional[Callable] = None,
               quiet: bool = False, progress_name: Optional[str] = None, record_after: bool = False,
               accumulate: Optional[Callable] = None):
    """Record ``observe(state)`` (a dict of scalars) every ``record_every`` steps, ``n_records``
    times, in jitted blocks; print progress to stderr unless ``quiet``. ``record_after`` and
    ``accumulate`` (summed over the recorded states) as in :func:`sibm.integrator.simulate`.

    ``status(state)`` (an int on the device, 0 = sound) is recorded with every record; the first
    non-zero value raises :class:`DivergenceError`. Returns a :class:`BlockResult`.
    """

    def observe_with_status(s):
        out = dict(observe(s))
        out["status"] = status(s) if status is not None else jnp.asarray(0)
        out["step"] = s.step
        return out

    collected: dict = {}
    total = None
    check = jax.jit(status) if status is not None else None
    done, start = 0, time.perf_counter()
    total_steps = n_records * record_every
    while done < n_records:
        n = min(records_per_block, n_records - done)
        block_start = state
        new_state, records, block_sum = simulate(setup, model, state, key, n, record_every, observe_with_status,
                                                 accumulate=accumulate, record_after=record_after)
        records = jax.tree_util.tree_map(np.asarray, records)
        # record i is the state at block start + (i + offset) k; without record_after the block's
        # final state (the next block's first record) is checked too
        offset = 1 if record_after else 0
        statuses = records["status"]
        if not record_after:
            statuses = np.append(statuses, int(check(new_state)) if check is not None else 0)
        bad = np.nonzero(statuses)[0]
        if bad.size:
            first = int(bad[0])
            _append(collected, {k: v[:first] for k, v in records.items()})
            good_records = first + offset - 1  # records' worth of steps from the block start to the last good state
            last_good = block_start
            if good_records > 0:
                last_good, _, _ = simulate(setup, model, block_start, key, good_records, record_every, observe_with_status)
            step = int(block_start.step) + (first + offset) * record_every
            raise DivergenceError(int(statuses[first]), step, step * setup.dt, last_good, collected)
        _append(collected, records)
        if accumulate is not None:
            block_sum = jax.tree_util.tree_map(np.asarray, block_sum)
            total = block_sum if total is None else jax.tree_util.tree_map(np.add, total, block_sum)
        state = new_state
        done += n
        if not quiet:
            elapsed = time.perf_counter() - start
            rate = done * record_every / elapsed
            shown = "".join(f"  {k} = {float(v[-1]):.6g}" for k, v in records.items() if k not in ("status", "step"))[:120]
            print(f"{progress_name or 'run'}: step {int(state.step)} ({done * record_every}/{total_steps})  "
                  f"{rate:.1f} steps/s  ETA {(total_steps - done * record_every) / rate:.0f} s{shown}",
                  file=sys.stderr, flush=True)
    return BlockResult(state, collected, total)


def _append(collected: dict, records: dict):
    for k, v in records.items():
        collected[k] = np.concatenate([collected[k], v]) if k in collected else v
