"""The multirate step's slip substeps alone, without the fluid: their own discretization error.

The multirate step (docs/multirate.md) moves the points by n explicit slip substeps per step
with averaged noise, and by the fluid once in the middle. Take the fluid out and the substeps
are overdamped Langevin dynamics with the slip mobility, 1/γ or n nᵀ/γ, whose stationary law is
exp(−Ẽ/k_BT) when δt → 0; this script measures how far from it they are at the run's δt = Δt/n
on the run's own energy, so that a bias of the whole step can be split into the substeps' part
and the fluid's (docs/stability.md, "At 2562 vertices"). With normal slip the in-plane modes move
only as the normals tilt, slowly: start from an equilibrium state (``--from``) and read a drift
away from the reference, not a relaxed mean.

    python examples/multirate_slip_alone.py CONFIG [--from FOLDER] [--set KEY=VALUE ...]
        [--substeps N] [--ns T] [--seed S] [--metropolis]
        [--reference MC_FOLDER [--reference-after T0]]

With ``--metropolis`` the substeps are those of ``multirate.slip_metropolis`` instead
(:mod:`sibm.metropolis`): in each substep each colour class of membrane vertices (no two of them
adjacent; the solutes with one class) moves by a Langevin proposal with a Metropolis–Hastings
test of the whole class (with ``--set multirate.slip_test=point``, each vertex by its own test,
docs/multirate.md). They keep exp(−Ẽ/k_BT) exactly at any δt, so their row is the reference for
the substeps (docs/stability.md, "An exact slip part").

It starts at the positions of FOLDER's newest checkpoint (a Monte Carlo run of the same config,
for instance; without it, the config's initial positions), runs T ns of substeps (n per ns of
the config's Δt, n = multirate.slip_substeps or its default), records each energy term once per
Δt, and prints their means ± SE (autocorrelation-corrected, in k_BT) beside those of the
reference run's series from T0 on, with z. Nothing is written.
"""

import argparse
import sys
import time
from dataclasses import replace
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from sibm import io
from sibm.builder import build, start_positions
from sibm.config import ConfigError, load_config
from sibm.statistics import mean_stderr


def slip_alone(sim, X, n_steps: int, seed: int, substeps=None, report=None):
    """The energy terms (k_BT) after each of ``n_steps`` steps' worth of the multirate step's slip
    substeps alone, from X: an (n_steps, terms) array and the number of substeps per step.
    ``report(i)``, if given, is called after step i."""
    stepper = sim.stepper if substeps is None else replace(sim.stepper, slip_substeps=int(substeps))
    n, kT = stepper.slip_substeps, sim.fluid.kT
    delta = stepper.dt / n
    system = stepper.system

    @jax.jit
    def one_step(X, xi, key):
        listed = system.with_neighbour_lists(X)  # as the step builds them, once per step
        X, xi, _ = stepper.subcycle_slip(listed, X, xi, jax.random.split(key, n), 0.0, delta)
        parts = system.split(X)
        return X, xi, jnp.stack([term(parts, 0.0) for term in system.terms]) / kT

    key = jax.random.key(seed)
    X = jnp.asarray(X)
    xi = jax.random.normal(jax.random.fold_in(key, n_steps), X.shape)
    records = []
    for i in range(n_steps):
        X, xi, energies = one_step(X, xi, jax.random.fold_in(key, i))
        records.append(np.asarray(energies))
        if report is not None:
            report(i)
    return np.array(records), n


def metropolis_slip(sim, X, n_steps: int, seed: int, substeps=None, report=None):
    """As :func:`slip_alone`, with the Metropolis-adjusted substeps of
    ``multirate.slip_metropolis`` (:mod:`sibm.metropolis`; by class, or point by point with
    ``multirate.slip_test = "point"``): the energy terms (k_BT) after each step, the substeps per
    step and the fraction of moves accepted."""
    system, stepper = sim.system, sim.stepper
    n = stepper.slip_substeps if substeps is None else int(substeps)
    delta = stepper.dt / n
    moves = stepper.slip_classes.shape[1] if stepper.slip_test == "point" else stepper.slip_classes.shape[0]

    @jax.jit
    def one_step(X, key):
        X, _, accepted = stepper.metropolis_substeps(system.with_neighbour_lists(X), X, jax.random.split(key, n), 0.0,
                                                     delta)
        parts = system.split(X)
        return X, accepted, jnp.stack([term(parts, 0.0) for term in system.terms]) / sim.fluid.kT

    key, X = jax.random.key(seed), jnp.asarray(X)
    records, accepted = [], 0
    for i in range(n_steps):
        X, ok, energies = one_step(X, jax.random.fold_in(key, i))
        records.append(np.asarray(energies))
        accepted += int(ok)
        if report is not None:
            report(i)
    return np.array(records), n, accepted / (n_steps * n * moves)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("config")
    parser.add_argument("--from", dest="start_from", help="start at this run folder's checkpointed positions")
    parser.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE")
    parser.add_argument("--substeps", type=int, help="slip substeps per step (default: the run's)")
    parser.add_argument("--ns", type=float, default=100.0, help="simulated ns (default 100)")
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--metropolis", action="store_true",
                        help="the Metropolis-adjusted substeps of multirate.slip_metropolis (exact alone)")
    parser.add_argument("--reference", help="a run folder (Monte Carlo of the same energy) to compare with")
    parser.add_argument("--reference-after", type=float, default=0.0, help="ns (or moves) of the reference to skip")
    args = parser.parse_args(argv)
    try:
        cfg = load_config(args.config, args.overrides + ["time.scheme=multirate"]
                          + (["multirate.slip_metropolis=true"] if args.metropolis else []))  # its default substeps
        if args.start_from is not None:
            cfg.run.start_from = str(Path(args.start_from).resolve())  # as `sibm run --from`
        sim = build(cfg)
        X = sim.X0 if args.start_from is None else start_positions(cfg)
    except ConfigError as error:
        sys.exit(f"multirate_slip_alone: {error}")
    if args.substeps is not None and args.substeps < 1:
        parser.error(f"--substeps {args.substeps}: must be at least 1")
    n_steps = int(round(args.ns / cfg.time.dt))
    begun = time.perf_counter()
    def report(i):
        if (i + 1) % max(1, n_steps // 10) == 0:
            print(f"step {i + 1} of {n_steps}, {time.perf_counter() - begun:.0f} s", file=sys.stderr, flush=True)

    if args.metropolis:
        records, n, acceptance = metropolis_slip(sim, X, n_steps, args.seed, args.substeps, report)
        how = f"Metropolis-adjusted ({sim.stepper.slip_test} test), acceptance {acceptance:.3f}"
    else:
        records, n = slip_alone(sim, X, n_steps, args.seed, args.substeps, report)
        how = "the multirate step's substeps"
    print(f"{n_steps} steps of Δt = {cfg.time.dt:g} ns, {n} slip substeps each (δt = {cfg.time.dt / n:.3g} ns), "
          f"{how}, no fluid; {time.perf_counter() - begun:.0f} s")
    reference = None
    if args.reference is not None:
        series = io.read_series(args.reference)
        reference = {k: v[series["time"] >= args.reference_after] for k, v in series.items()}
    for j, term in enumerate(sim.system.terms):
        ours = mean_stderr(records[:, j])
        line = f"energy_{term.name:12s} {ours.mean:12.2f} ± {ours.stderr:.2f} k_BT"
        if reference is not None and f"energy_{term.name}" in reference:
            theirs = mean_stderr(reference[f"energy_{term.name}"] / sim.fluid.kT)
            z = (ours.mean - theirs.mean) / np.hypot(ours.stderr, theirs.stderr)
            line += f"   reference {theirs.mean:12.2f} ± {theirs.stderr:.2f}   z = {z:+.2f}"
        print(line)


if __name__ == "__main__":
    main()
