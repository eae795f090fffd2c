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
        [--reference MC_FOLDER [--reference-after T0] [--replicas K]]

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

With ``--replicas K`` it runs K independent chains together (one ``vmap``-ed program), started at
K snapshots of the reference spread evenly from T0 on: a stationarity check. Started from the
Gibbs law, an exact kernel keeps every chain's energies at their Gibbs means at all times, so the
mean over the chains and the run is the Gibbs mean, and its SE comes from the spread of the K
chains' own means, which needs no estimate of an autocorrelation time: with normal slip the area
and in-plane modes relax over hundreds of ns, and one chain's autocorrelation-corrected SE can
then be far too small. Snapshots of a Monte Carlo run far enough apart (``output.snapshot_every``
above its correlation time) are independent draws.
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
from sibm.cache import jit
from sibm.config import ConfigError, load_config
from sibm.statistics import mean_stderr


def _compiled(one_step, X):
    """``one_step(..., key)`` jitted; for replicas (X of shape (K, points, 3)) over their leading
    axis, replica r drawing from fold_in(key, r)."""
    if X.ndim == 2:
        return jit(one_step)
    batched = jax.vmap(one_step)
    replicas = jnp.arange(X.shape[0])
    return jit(lambda *args: batched(*args[:-1], jax.vmap(lambda r: jax.random.fold_in(args[-1], r))(replicas)))


def slip_alone(sim, X, n_steps: int, seed: int, substeps=None, report=None):
    """The energy terms (k_BT) after each of ``n_steps`` steps' worth of the multirate step's slip
    substeps alone, from X: an (n_steps, terms) array and the number of substeps per step; from
    K replicas' positions (K, points, 3), an (n_steps, K, terms) array. ``report(i)``, if given,
    is called after step i."""
    stepper = sim.stepper if substeps is None else replace(sim.stepper, slip_substeps=int(substeps))
    n, kT = stepper.slip_substeps, sim.fluid.kT
    delta = stepper.dt / n
    system = stepper.system

    def one_step(X, xi, key):
        listed = system.with_neighbour_lists(X)  # as the step builds them, once per step
        X, xi, _ = stepper.subcycle_slip(listed, X, xi, jax.random.split(key, n), 0.0, delta)
        parts = system.split(X)
        return X, xi, jnp.stack([term(parts, 0.0) for term in system.terms]) / kT

    key = jax.random.key(seed)
    X = jnp.asarray(X)
    one_step = _compiled(one_step, X)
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
    ``multirate.slip_test = "point"``): the energy terms (k_BT) after each step (for replicas, as
    there), the substeps per step and the fraction of moves accepted."""
    system, stepper = sim.system, sim.stepper
    n = stepper.slip_substeps if substeps is None else int(substeps)
    delta = stepper.dt / n
    moves = stepper.slip_classes.shape[1] if stepper.slip_test == "point" else stepper.slip_classes.shape[0]

    def one_step(X, key):
        X, _, accepted = stepper.metropolis_substeps(system.with_neighbour_lists(X), X, jax.random.split(key, n), 0.0,
                                                     delta)
        parts = system.split(X)
        return X, accepted, jnp.stack([term(parts, 0.0) for term in system.terms]) / sim.fluid.kT

    key, X = jax.random.key(seed), jnp.asarray(X)
    one_step = _compiled(one_step, X)
    chains = X.shape[0] if X.ndim == 3 else 1
    records, accepted = [], 0
    for i in range(n_steps):
        X, ok, energies = one_step(X, jax.random.fold_in(key, i))
        records.append(np.asarray(energies))
        accepted += int(jnp.sum(ok))
        if report is not None:
            report(i)
    return np.array(records), n, accepted / (n_steps * n * moves * chains)


def replica_mean(records):
    """(mean, SE) of the (steps, K) ``records`` of K independent chains: the mean of the chains'
    time means and their standard deviation over √K."""
    means = np.mean(records, axis=0)
    return float(np.mean(means)), float(np.std(means, ddof=1) / np.sqrt(means.size))


def reference_snapshots(folder, after: float, count: int) -> np.ndarray:
    """``count`` snapshots of run folder ``folder`` (membrane vertices, then solutes) from time
    ``after`` on, spread evenly over them: (count, points, 3)."""
    _, snapshots, _ = io.read_trajectory(folder)
    kept = snapshots["time"] >= after
    if kept.sum() < count:
        raise ConfigError(f"--replicas {count}: {folder} holds {int(kept.sum())} snapshots from {after:g} on "
                          f"(run it with a smaller output.snapshot_every, or ask for fewer replicas)")
    parts = [snapshots[name][kept] for name in ("membrane", "solutes") if name in snapshots]
    return np.concatenate(parts, axis=1)[np.linspace(0, kept.sum() - 1, count).round().astype(int)]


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
    parser.add_argument("--replicas", type=int,
                        help="K chains at once, started at K snapshots of the reference (a stationarity check)")
    args = parser.parse_args(argv)
    if args.substeps is not None and args.substeps < 1:
        parser.error(f"--substeps {args.substeps}: must be at least 1")
    if args.replicas is not None:
        if args.replicas < 2:
            parser.error(f"--replicas {args.replicas}: must be at least 2 (the SE is their spread)")
        if args.reference is None or args.start_from is not None:
            parser.error("--replicas starts at the snapshots of --reference: give --reference and not --from")
    try:
        cfg = load_config(args.config, args.overrides + ["time.scheme=multirate"]
                          + (["multirate.slip_metropolis=true"] if args.metropolis else []))  # its default substeps
        start = args.reference if args.replicas is not None else args.start_from
        if start is not None:
            cfg.run.start_from = str(Path(start).resolve())  # as `sibm run --from`, which checks the folder's config
        sim = build(cfg)
        X = sim.X0 if start is None else start_positions(cfg)
        if args.replicas is not None:
            X = reference_snapshots(args.reference, args.reference_after, args.replicas)
    except ConfigError as error:
        sys.exit(f"multirate_slip_alone: {error}")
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
    if args.replicas is not None:
        print(f"{args.replicas} replicas from snapshots of {args.reference}; mean over the chains and the run, "
              "SE from the spread of the chains' means; in brackets the same over the run's second half")
    for j, term in enumerate(sim.system.terms):
        if args.replicas is None:
            ours = mean_stderr(records[:, j])
            ours, ours_se, late = ours.mean, ours.stderr, ""
        else:
            ours, ours_se = replica_mean(records[:, :, j])
            late = "   [{:.2f} ± {:.2f}]".format(*replica_mean(records[n_steps // 2:, :, j]))
        line = f"energy_{term.name:12s} {ours:12.2f} ± {ours_se:.2f} k_BT{late}"
        if reference is not None and f"energy_{term.name}" in reference:
            theirs = mean_stderr(reference[f"energy_{term.name}"] / sim.fluid.kT)
            z = (ours - theirs.mean) / np.hypot(ours_se, theirs.stderr)
            line += f"   reference {theirs.mean:12.2f} ± {theirs.stderr:.2f}   z = {z:+.2f}"
        print(line)


if __name__ == "__main__":
    main()
