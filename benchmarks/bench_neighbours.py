"""The multirate step (or the Monte Carlo move) with and without the solutes' neighbour lists
(docs/solutes.md), on the stiff vesicle of ``bench_implicit.py``: both variants in one process, their steps interleaved, so that a
busy machine slows both alike. With ``--replicas`` the step is vmapped directly (``simulate_batch``
itself drops the lists).

Run: ``python benchmarks/bench_neighbours.py`` (``--subdivisions 4`` for 2562 vertices, ``--slip
normal``, ``--replicas 2`` for a vmapped batch, ``--scheme mc`` for the Monte Carlo move).
"""

import argparse
import os
import platform
import time
from dataclasses import replace

import jax
import jax.numpy as jnp
import numpy as np

from bench_implicit import vesicle
from sibm.builder import build
from sibm.cache import jit


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--subdivisions", type=int, default=3)
    parser.add_argument("--N", type=int, default=64)
    parser.add_argument("--slip", choices=("isotropic", "normal"), default="isotropic")
    parser.add_argument("--steps", type=int, default=6, help="timed steps per variant (default 6)")
    parser.add_argument("--scheme", choices=("multirate", "mc"), default="multirate")
    parser.add_argument("--replicas", type=int, default=1, help="replicas in one vmapped step (default 1: no vmap)")
    args = parser.parse_args()
    print(f"jax {jax.__version__} on {jax.devices()[0].platform}, {os.cpu_count()} CPUs, "
          f"{platform.processor() or platform.machine()}")
    sim = build(vesicle(args.scheme, 1.0, args.subdivisions, args.N, args.slip))
    variants = {"with lists": sim.stepper, "without": replace(sim.stepper, system=sim.system.without_neighbour_lists())}
    state, keys = sim.initial_state(), jax.random.split(sim.key, args.replicas)

    def program(stepper):
        def step(s, key, n):
            return stepper.step(s, jax.random.fold_in(key, n), jax.random.fold_in(key, n + 1))
        if args.replicas == 1:
            return jit(lambda s, k, n: step(s, k[0], n))
        return jit(jax.vmap(step, in_axes=(0, 0, None)))

    states = state if args.replicas == 1 else jax.tree_util.tree_map(lambda a: jnp.stack([a] * args.replicas), state)
    programs = {name: program(stepper) for name, stepper in variants.items()}
    for run in programs.values():
        jax.block_until_ready(run(states, keys, 0).X)
    times = {name: [] for name in programs}
    for n in range(1, args.steps + 1):
        for name, run in programs.items():
            start = time.perf_counter()
            jax.block_until_ready(run(states, keys, n).X)
            times[name].append(time.perf_counter() - start)
    print(f"{sim.system.n_membrane} vertices, {sim.system.n_solutes} solutes, N = {args.N}, {args.slip} slip, "
          f"{getattr(sim.stepper, 'slip_substeps', '–')} slip substeps, {args.replicas} replica(s); list size "
          f"{sim.system.term('interaction').params['listing']}")
    for name, t in times.items():
        print(f"  {name}: median {1e3 * np.median(t):.0f} ms per step ({', '.join(f'{1e3 * x:.0f}' for x in t)})")
    print(f"  ratio {np.median(times['without']) / np.median(times['with lists']):.2f}")


if __name__ == "__main__":
    main()
