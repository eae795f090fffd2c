"""§4.1 / Fig. 2 of Wu, Fai, Atzberger & Peskin (2015): the fluid thermometer.

The fluctuating Stokes fluid with immersed points present is run at the input temperature
T = 311.16 K; the kinetic temperature (4.5) is recorded every step and the modal temperatures
(4.7) are averaged over the run. The script prints ⟨T⟩ with its autocorrelation-corrected standard
error and writes the two panels of Fig. 2 as a PNG.

Deviations from the paper, and why:
- N = 64, L = 500 nm (Table 2's grid, same mesh width h = 7.81 nm as the paper's N = 256,
  L = 2000 nm) so that the run takes a few minutes on two CPU cores; ``--N 256 --L 2000`` is the
  paper's size.
- The immersed points are a sphere of 642 membrane markers (R = 100 nm, slip γ = 5e6) and 100
  solutes (Stokes radius 1 nm), without elastic or interaction forces: they move with the fluid,
  slip, diffuse and contribute the drift field (3.32), but the membrane mechanics and the
  solute–membrane potential enter with the coupled step of the later experiments.

Run: ``python examples/fig2_temperature.py --out fig2`` (add ``--steps``, ``--N``, ``--L``, ``--seed``).
"""

import argparse
import json
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

import sibm  # noqa: F401  (float64)
from sibm.energy import ImmersedSystem
from sibm.fluid import equilibrium_velocity
from sibm.grid import Grid, in_K, unique_mode_mask
from sibm.integrator import Fluid, make_stepper, simulate
from sibm.observables import modal_temperature, temperature
from sibm.statistics import mean_stderr
from sibm.units import BOLTZMANN, DENSITY, TEMPERATURE, VISCOSITY


def sphere_points(n, radius, center):
    """Nearly uniform points on a sphere (Fibonacci lattice)."""
    i = np.arange(n) + 0.5
    polar = np.arccos(1 - 2 * i / n)
    azimuth = np.pi * (1 + 5**0.5) * i
    unit = np.stack([np.cos(azimuth) * np.sin(polar), np.sin(azimuth) * np.sin(polar), np.cos(polar)], axis=1)
    return center + radius * unit


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--N", type=int, default=64, help="grid points per direction (default 64)")
    parser.add_argument("--L", type=float, default=500.0, help="box length in nm (default 500)")
    parser.add_argument("--steps", type=int, default=2000, help="time steps of Δt = 1 ns (default 2000)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, default=Path("fig2"), help="output folder")
    parser.add_argument("--start", choices=["equilibrium", "rest"], default="equilibrium",
                        help="initial fluid velocity: a draw from equilibrium (default) or at rest")
    parser.add_argument("--quiet", action="store_true", help="no progress lines")
    args = parser.parse_args(argv)

    # Parameters (Table 2)
    T, dt = TEMPERATURE, 1.0
    kT = BOLTZMANN * T
    grid = Grid(args.N, args.L)
    center = np.full(3, args.L / 2)
    rng = np.random.default_rng(args.seed)
    membrane = sphere_points(642, 100.0, center)
    solutes = center + rng.uniform(-50.0, 50.0, size=(100, 3))
    X = np.concatenate([membrane, solutes])
    slip_mobility = np.concatenate([np.full(642, 1 / 5e6), np.full(100, 1 / (6 * np.pi * VISCOSITY * 1.0))])

    # Problem: free points (no energy terms), each with its slip mobility
    system = ImmersedSystem(0, len(X), terms=(), mobility=jnp.asarray(slip_mobility))
    stepper = make_stepper(Fluid(grid, DENSITY, VISCOSITY, kT, grid.h), system, dt)
    key, key_initial = jax.random.split(jax.random.key(args.seed))
    u0 = None
    if args.start == "equilibrium":
        u0 = equilibrium_velocity(stepper.coefficients, key_initial, grid, DENSITY, kT)
    state = stepper.init(X, u0)

    def observe(stepper, s):
        return temperature(s.u_hat, grid, DENSITY)

    def accumulate(stepper, s):
        return modal_temperature(s.u_hat, grid, DENSITY)

    # Main loop, in blocks so that progress can be shown
    block = 100
    temperatures, modal_sum, done = [], 0.0, 0
    start = time.perf_counter()
    while done < args.steps:
        n = min(block, args.steps - done)
        state, records, acc = simulate(stepper, state, key, n, 1, observe, accumulate)
        temperatures.append(np.asarray(records))
        modal_sum = modal_sum + np.asarray(acc)
        done += n
        if not args.quiet:
            rate = done / (time.perf_counter() - start)
            print(f"step {done}/{args.steps}  {rate:.1f} steps/s  ETA {(args.steps - done) / rate:.0f} s  "
                  f"T = {float(records[-1]):.2f} K", file=sys.stderr)
    wall = time.perf_counter() - start
    series = np.concatenate(temperatures)
    if not np.all(np.isfinite(series)):
        raise SystemExit("the temperature became non-finite")

    # Analysis: skip 50 ns, ≫ the slowest relaxation time τ ≈ 8 ns at N = 64 (matters for --start rest)
    equilibration = min(50, args.steps // 4)
    est = mean_stderr(series[equilibration:])
    modal_mean = modal_sum / done
    unique = unique_mode_mask(grid)
    on_K, off_K = modal_mean[unique & in_K(grid)], modal_mean[unique & ~in_K(grid)]
    print(f"<T> = {est.mean:.4f} ± {est.stderr:.4f} K (input {T} K, {(est.mean - T) / est.stderr:+.2f} standard errors; "
          f"tau_int = {est.tau_int:.2f} steps, {est.n} samples)")
    print(f"modal temperatures: mean {off_K.mean():.3f} K off K ({off_K.size} modes), {on_K.mean():.3f} K on K "
          f"({on_K.size} modes); wall time {wall:.1f} s")

    args.out.mkdir(parents=True, exist_ok=True)
    summary = {
        "temperature": {"mean": est.mean, "stderr": est.stderr, "tau_int": est.tau_int},
        "modal_temperature_off_K": float(off_K.mean()),
        "modal_temperature_on_K": float(on_K.mean()),
        "input_temperature": T, "start": args.start, "N": args.N, "L": args.L, "steps": args.steps, "seed": args.seed,
        "wall_seconds": wall,
    }
    (args.out / "summary.json").write_text(json.dumps(summary, indent=2))
    np.save(args.out / "temperature.npy", series)
    plot(series, modal_mean[unique], T, dt, args.out / "fig2.png")
    print(f"wrote {args.out / 'fig2.png'} and {args.out / 'summary.json'}")


def plot(series, modal, T, dt, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (a, b) = plt.subplots(1, 2, figsize=(11, 4))
    t = np.arange(series.size) * dt
    a.plot(t, series, lw=0.6)
    a.axhline(T, color="k", ls="--", lw=1, label=f"input T = {T} K")
    a.set_xlabel("time (ns)")
    a.set_ylabel("temperature (4.5) (K)")
    a.set_title("(a) fluid temperature")
    a.legend()
    b.hist(modal, bins=60, color="C1")
    b.axvline(T, color="k", ls="--", lw=1)
    b.set_xlabel("modal temperature (4.7) (K)")
    b.set_ylabel("number of modes")
    b.set_title("(b) time-averaged temperatures of all Fourier modes")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


if __name__ == "__main__":
    main()
