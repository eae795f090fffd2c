"""Throughput of batched replicas (``run.replicas`` = K): steps × replicas per second for K = 1, 2,
4, 8 copies of one system advanced as one vmapped program, with the run's records and guard.

Run: ``python benchmarks/bench_replicas.py`` (``--replicas 1 2 4 8 --N 32 --subdivisions 3
--solutes 100 --steps 20 --repeat 3``). The system is the vesicle of examples/table1_np100.toml
(explicit step) at R = 100 nm on an N³ grid of Table 2's mesh width; ``--points M`` runs the fluid
with M free points instead.
"""

import argparse
import os
import platform

import jax

import sibm  # noqa: F401  (float64)
from sibm.bench import replica_throughput, vesicle_config
from sibm.config import parse_config


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--replicas", type=int, nargs="+", default=[1, 2, 4, 8])
    parser.add_argument("--N", type=int, default=32)
    parser.add_argument("--subdivisions", type=int, default=3)
    parser.add_argument("--solutes", type=int, default=100)
    parser.add_argument("--points", type=int, help="the fluid with this many free points instead of the vesicle")
    parser.add_argument("--steps", type=int, default=20, help="steps per timed block")
    parser.add_argument("--repeat", type=int, default=3)
    args = parser.parse_args()
    if args.points is None:
        config = vesicle_config(args.N, args.subdivisions, args.solutes)
        system = f"vesicle {10 * 4**args.subdivisions + 2} vertices + {args.solutes} solutes"
    else:
        config = parse_config({"grid": {"N": args.N, "L": args.N * 500.0 / 64}, "solutes": {"count": args.points}})
        system = f"fluid + {args.points} free points"
    print(f"jax {jax.__version__} on {jax.devices()[0].platform}, {os.cpu_count()} CPUs, {platform.processor() or platform.machine()}")
    print(f"{system}, N = {args.N}, blocks of {args.steps} steps, median of {args.repeat}")
    base = None
    for k in args.replicas:
        rate = replica_throughput(config, k, args.steps, args.repeat)
        base = base or rate / k
        print(f"K = {k:3d}: {rate:9.1f} steps × replicas / s  ({rate / base:.2f} × K = 1)")


if __name__ == "__main__":
    main()
