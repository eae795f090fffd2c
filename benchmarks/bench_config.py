"""Milliseconds per step of any run config and of the parts of its explicit step
(:func:`sibm.bench.system_times`), and of each energy term's gradient.

Run: ``python benchmarks/bench_config.py examples/reduced/table1_np144.toml`` (``--set KEY=VALUE``,
``--repeat 7``, ``--steps 50``). Each number is a median of ``--repeat`` calls after a warm-up call.
"""

import argparse
import os

import jax

import sibm  # noqa: F401  (float64)
from sibm.bench import system_times, timed
from sibm.builder import build
from sibm.cache import jit
from sibm.config import load_config


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("config")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    parser.add_argument("--repeat", type=int, default=7)
    parser.add_argument("--steps", type=int, default=50, help="steps per timed block")
    args = parser.parse_args()
    sim = build(load_config(args.config, args.set))
    system = sim.stepper.system
    X = sim.initial_state().X
    print(f"jax {jax.__version__} on {jax.devices()[0].platform}, {os.cpu_count()} CPUs; {args.config}: "
          f"N = {sim.fluid.grid.N}, {system.n_membrane} vertices, {system.n_solutes} solutes (ms)")
    for part, ms in system_times(sim, args.repeat, args.steps).items():
        print(f"  {part:36s} {ms:8.3f}")
    for term in system.terms:
        gradient = jit(jax.grad(lambda x, term=term: term(system.split(x), 0.0)))
        print(f"  ∇ energy_{term.name:26s} {timed(gradient, X, repeat=args.repeat):8.3f}")


if __name__ == "__main__":
    main()
