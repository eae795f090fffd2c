"""Milliseconds per fluid step at N = 32, 64, 128 and the time of its parts.

Run: ``python benchmarks/bench_step.py`` (``--sizes 32 64``, ``--points 10000``, ``--repeat 10``).
Each number is the median over ``--repeat`` calls of a jitted function after one warm-up call.
"""

import argparse
import os
import platform

import jax

import sibm  # noqa: F401  (float64)
from sibm.bench import bench_size, table


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[32, 64, 128])
    parser.add_argument("--points", type=int, default=10_000, help="immersed points (default 10⁴)")
    parser.add_argument("--repeat", type=int, default=10)
    args = parser.parse_args()
    print(f"jax {jax.__version__} on {jax.devices()[0].platform}, {os.cpu_count()} CPUs, {platform.processor() or platform.machine()}")
    print(f"{args.points} immersed points; times in ms (median of {args.repeat})")
    print(table({N: bench_size(N, args.points, args.repeat) for N in args.sizes}, args.sizes))


if __name__ == "__main__":
    main()
