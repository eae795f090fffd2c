"""Cost per simulated nanosecond: the implicit and multirate steps at Δt = 1 ns against the
explicit step at its largest stable Δt, on a stiff vesicle (issue 11, docs/multirate.md,
docs/implicit.md).

The vesicle: 642 vertices (``--subdivisions 3``), R = 100 nm, 100 solutes, Table 2's σ and κ_s,
κ_b = 20 k_BT, slip γ = 5e6 (``--slip`` isotropic or normal), membrane confinement, N = 64,
L = 500 nm, thermal. The
explicit Δt_max is estimated here (``sibm.stability.estimate_stability``, as ``sibm check`` does)
and each step is timed over ``--steps`` jitted steps after a warm-up, with the implicit step's GMRES
iterations per step (their distribution over the timed steps) where the step solves.

Run: ``python benchmarks/bench_implicit.py`` (``--subdivisions 4`` for 2562 vertices, ``--N 32``,
``--schemes multirate``, ``--slip-substeps N``, ``--slip-metropolis``, ``--slip-test point``).
"""

import argparse
import os
import platform
import time

import jax
import numpy as np

from sibm.builder import build
from sibm.cache import jit
from sibm.config import parse_config
from sibm.stability import estimate_stability
from sibm.units import BOLTZMANN, TEMPERATURE


def vesicle(scheme: str, dt: float, subdivisions: int, N: int, slip: str, multirate=None):
    return parse_config({
        "grid": {"N": N, "L": 500.0}, "time": {"dt": dt, "steps": 1000, "scheme": scheme},
        "membrane": {"enabled": True, "subdivisions": subdivisions, "radius": 100.0,
                     "kappa_b": 20 * BOLTZMANN * TEMPERATURE, "kappa_s": 2.5871e8, "gamma": 5e6,
                     "slip": slip},
        "solutes": {"count": 100}, "confinement": {"kind": "membrane"},
        "multirate": multirate if scheme == "multirate" else {}})


def time_steps(sim, n_steps: int):
    """(seconds per step, Krylov iterations of each timed step or None, the mean slip acceptance
    or None) from the initial state."""
    step = jit(lambda state, n: sim.stepper.step(state, jax.random.fold_in(sim.key, n),
                                                     jax.random.fold_in(sim.key, n + 1)))
    state = step(sim.initial_state(), 0)
    jax.block_until_ready(state.X)
    iterations, acceptance, start = [], [], time.perf_counter()
    for n in range(1, n_steps + 1):
        state = step(state, n)
        if state.solver is not None:
            iterations.append(int(state.solver.iterations))  # a sync per step, as a run's records are not
        if state.slip_acceptance is not None:
            acceptance.append(float(state.slip_acceptance))
    jax.block_until_ready(state.X)
    return (time.perf_counter() - start) / n_steps, iterations or None, np.mean(acceptance) if acceptance else None


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--subdivisions", type=int, default=3)
    parser.add_argument("--N", type=int, default=64)
    parser.add_argument("--steps", type=int, default=10, help="timed steps per scheme (default 10)")
    parser.add_argument("--slip", choices=("isotropic", "normal"), default="isotropic")
    parser.add_argument("--schemes", nargs="+", choices=("implicit", "multirate"), default=["implicit", "multirate"])
    parser.add_argument("--slip-substeps", type=int, help="multirate.slip_substeps (default: its rule)")
    parser.add_argument("--slip-metropolis", action="store_true", help="multirate.slip_metropolis = true")
    parser.add_argument("--slip-test", choices=("class", "point"), default="class",
                        help="multirate.slip_test, with --slip-metropolis (default class)")
    args = parser.parse_args()
    multirate = {"slip_metropolis": args.slip_metropolis, "slip_test": args.slip_test}
    if args.slip_substeps is not None:
        multirate["slip_substeps"] = args.slip_substeps
    print(f"jax {jax.__version__} on {jax.devices()[0].platform}, {os.cpu_count()} CPUs, "
          f"{platform.processor() or platform.machine()}")
    def build_for(scheme, dt):
        return build(vesicle(scheme, dt, args.subdivisions, args.N, args.slip, multirate))

    explicit = build_for("explicit", 1.0)
    est = estimate_stability(explicit.stepper, explicit.X0)
    explicit = build_for("explicit", est.dt_max)
    per_step_explicit, _, _ = time_steps(explicit, args.steps)
    per_ns_explicit = per_step_explicit / est.dt_max
    print(f"{explicit.system.n_membrane} vertices, 100 solutes, N = {args.N}, {args.slip} slip")
    print(f"explicit: dt_max = {est.dt_max:.4g} ns (fastest rate {est.fastest_rate:.4g} /ns); "
          f"{1e3 * per_step_explicit:.1f} ms per step, {per_ns_explicit:.3g} s per ns")
    for scheme in args.schemes:
        sim = build_for(scheme, 1.0)
        per_step, iterations, acceptance = time_steps(sim, args.steps)
        line = f"{scheme}: dt = 1 ns, {sim.stepper.slip_substeps} slip substeps; {1e3 * per_step:.1f} ms per step"
        if acceptance is not None:
            line += (f"; Metropolis-adjusted, {sim.stepper.slip_test} test, {sim.stepper.slip_classes.shape[0]} classes, "
                     f"acceptance {acceptance:.3g}")
        if iterations is not None:
            its = np.asarray(iterations)
            line += (f"; GMRES iterations per step: mean {its.mean():.1f}, min {its.min()}, median {np.median(its):g}, "
                     f"max {its.max()}")
        print(line)
        print(f"{scheme} is {per_ns_explicit / per_step:.3g}× cheaper per simulated ns")

if __name__ == "__main__":
    main()
