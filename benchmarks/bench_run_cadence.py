"""Wall time of a whole run against its output cadence: the same vesicle run with checkpoints
(and snapshots) every 40 steps and every 400, back to back, and the number of compilations of the
block program in each. A run should compile its block once, so the cadence costs only its I/O.

Run: ``python benchmarks/bench_run_cadence.py`` (``--steps 400 --subdivisions 4 --N 64``).
The vesicle is docs/validation/table1_np100_attempt.toml's (2562 vertices, 100 solutes, membrane
confinement, normal slip, κ_s = 0.01 × Table 2) with κ_b = 20 k_BT (Table 2's 0.02 k_BT crumples the
mesh and stops the run by 65 ns) at Δt = 0.25 ns.
"""

import argparse
import os
import platform
import tempfile
import time
from pathlib import Path

import jax

import sibm  # noqa: F401  (float64)
from sibm import runfolder
from sibm.config import load_config
from sibm.integrator import simulate

CONFIG = Path(__file__).resolve().parents[1] / "docs" / "validation" / "table1_np100_attempt.toml"


def timed_run(args, cadence: int, folder: Path):
    overrides = [f"time.steps={args.steps}", f"time.dt={args.dt}", f"grid.N={args.N}", f"membrane.kappa_b={args.kappa_b}",
                 f"membrane.subdivisions={args.subdivisions}", "output.every=20", "output.equilibration=0.0",
                 f"output.snapshot_every={cadence}", f"output.checkpoint_every={cadence}"]
    config = load_config(CONFIG, overrides)
    compiled = simulate._cache_size()
    t0 = time.perf_counter()
    outcome = runfolder.start(config, folder, quiet=True)
    return time.perf_counter() - t0, simulate._cache_size() - compiled, outcome.value


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=400)
    parser.add_argument("--dt", type=float, default=0.25)
    parser.add_argument("--N", type=int, default=64)
    parser.add_argument("--kappa-b", type=float, default=5.1742e7, help="bending modulus (default 20 k_BT)")
    parser.add_argument("--subdivisions", type=int, default=4)
    parser.add_argument("--cadences", type=int, nargs="+", default=[40, 400])
    args = parser.parse_args()
    print(f"jax {jax.__version__} on {jax.devices()[0].platform}, {os.cpu_count()} CPUs, {platform.processor() or platform.machine()}")
    print(f"vesicle {CONFIG.name}: {args.steps} steps, dt = {args.dt} ns, N = {args.N}, subdivisions {args.subdivisions}, "
          f"kappa_b = {args.kappa_b:g}")
    with tempfile.TemporaryDirectory() as tmp:
        for cadence in args.cadences:
            seconds, compilations, outcome = timed_run(args, cadence, Path(tmp) / f"every{cadence}")
            print(f"checkpoints every {cadence:4d} steps: {seconds:7.1f} s, {compilations} compilation(s) of the block, {outcome}")


if __name__ == "__main__":
    main()
