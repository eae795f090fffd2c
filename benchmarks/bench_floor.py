"""The SIBM step against its floor on this machine: one forward and one inverse real FFT of three
N³ fields (SciPy, all cores) plus NumPy's SFC64 normals for the step's count, measured in the
same run as the step and its parts; and the cost of the forces against vertices and solutes.

Run: ``python benchmarks/bench_floor.py`` (``--sizes 32 64 128``, ``--repeat 5``, ``--no-scaling``).
Systems: the fluid with 742 free points; the vesicle of examples/table1_np100.toml (R = 100 nm,
κ_b = 20 k_BT, Table 2's σ and κ_s, normal slip, membrane confinement) with 642 and 2562 vertices
and 100 solutes. Each number is a median of ``--repeat`` calls after a warm-up call; the step is
timed over a fused block of ``--steps`` steps. Targets (issue 14): the 2562-vertex vesicle step at
N = 64 at most 1.5× the floor, its forces at most 10 % of the step.
"""

import argparse
import os
import platform

import jax
import numpy as np

import sibm  # noqa: F401  (float64)
from sibm.bench import floor_times, free_points, system_times, timed, vesicle
from sibm.cache import jit

SYSTEMS = {"fluid + 742 points": lambda N: free_points(N, 742),
           "vesicle 642 + 100 solutes": lambda N: vesicle(N, 3, 100),
           "vesicle 2562 + 100 solutes": lambda N: vesicle(N, 4, 100)}


POINTS = {"fluid + 742 points": 742, "vesicle 642 + 100 solutes": 742, "vesicle 2562 + 100 solutes": 2662}


def step_against_floor(args):
    # every floor first, before any JAX work: XLA's worker threads may still spin right after it
    # and slow SciPy and NumPy (seen once, not reproduced: docs/performance.md)
    floors = {(N, n): floor_times(N, n, args.repeat) for N in args.sizes for n in sorted(set(POINTS.values()))}
    for name, make in SYSTEMS.items():
        print(f"\n## {name} (ms; ratio to the floor's part)")
        for N in args.sizes:
            sim = make(N)
            parts = system_times(sim, args.repeat, args.steps)
            floor = floors[N, len(sim.X0)]
            total_floor = sum(floor.values())
            fft_floor = floor["forward FFT, 3 fields"] + floor["inverse FFT, 3 fields"]
            noise_floor = next(v for k, v in floor.items() if k.startswith("normals"))
            print(f"N = {N}: step {parts['step (total)']:.2f} ms = {parts['step (total)'] / total_floor:.2f} × the floor "
                  f"{total_floor:.2f} ms ({', '.join(f'{k} {v:.2f}' for k, v in floor.items())})")
            against = {"FFT pair, 3 fields": fft_floor, "noise": noise_floor}
            for part, ms in parts.items():
                if part == "step (total)":
                    continue
                if part.startswith("fluid fused"):
                    alone = sum(parts[k] for k in ("FFT pair, 3 fields", "noise", "fluid update"))
                    print(f"  {part:22s} {ms:9.2f}  {100 * ms / parts['step (total)']:5.1f} % of the step  "
                          f"(its parts alone: {alone:.2f})")
                    continue
                ratio = f"  {ms / against[part]:.2f} × its floor" if part in against else ""
                print(f"  {part:22s} {ms:9.2f}  {100 * ms / parts['step (total)']:5.1f} % of the step{ratio}")


def forces_scaling(args):
    """ms of −∇Ẽ against vertices (100 solutes) and solutes (2562 vertices), with the fitted exponent."""
    print("\n## forces −∇Ẽ against the system size (N = 32; ms, fitted exponent of t ∝ n^a)")
    for label, sizes, make in (("vertices", (642, 2562, 10242), lambda n: vesicle(32, {642: 3, 2562: 4, 10242: 5}[n], 100)),
                               ("solutes", (100, 300, 1000), lambda n: vesicle(32, 4, n))):
        times = []
        for n in sizes:
            sim = make(n)
            X = sim.initial_state().X
            times.append(timed(jit(lambda x, s=sim: s.stepper.system.forces(x, 0.0)), X, repeat=args.repeat))
        slope = np.polyfit(np.log(sizes), np.log(times), 1)[0]
        print(f"{label}: " + ", ".join(f"{n}: {t:.3f}" for n, t in zip(sizes, times)) + f"; exponent {slope:.2f}")


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[32, 64, 128])
    parser.add_argument("--repeat", type=int, default=5)
    parser.add_argument("--steps", type=int, default=20, help="steps per timed block")
    parser.add_argument("--no-scaling", action="store_true", help="skip the forces' scaling with system size")
    args = parser.parse_args()
    print(f"jax {jax.__version__} on {jax.devices()[0].platform}, {os.cpu_count()} CPUs, {platform.processor() or platform.machine()}")
    step_against_floor(args)
    if not args.no_scaling:
        forces_scaling(args)


if __name__ == "__main__":
    main()
