"""Milliseconds per fluid step at N = 32, 64, 128 and the time of its parts.

Run: ``python benchmarks/bench_step.py`` (``--sizes 32 64``, ``--points 10000``, ``--repeat 20``).
Each number is the median over ``--repeat`` calls of a jitted function after one warm-up call.
"""

import argparse
import os
import platform
import time

import jax
import jax.numpy as jnp
import numpy as np

import sibm  # noqa: F401  (float64)
from sibm.coupling import interpolate, make_stencil, spread
from sibm.fluid import draw_noise, fluid_coefficients, fluid_step
from sibm.grid import Grid, to_physical, to_spectral
from sibm.integrator import Model, Setup, advance, initial_state
from sibm.units import BOLTZMANN, DENSITY, TEMPERATURE, VISCOSITY


def timed(fn, *args, repeat):
    jax.block_until_ready(fn(*args))
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        jax.block_until_ready(fn(*args))
        times.append(time.perf_counter() - t0)
    return 1e3 * float(np.median(times))


def bench_size(N, n_points, repeat, steps_per_call=10):
    L = N * 500.0 / 64  # Table 2's mesh width h = 7.81 nm
    grid = Grid(N, L)
    kT = BOLTZMANN * TEMPERATURE
    rng = np.random.default_rng(0)
    key = jax.random.key(0)
    X = jnp.asarray(rng.uniform(0, L, size=(n_points, 3)))
    F = jnp.asarray(rng.normal(size=(n_points, 3)))
    field = jnp.asarray(rng.normal(size=(3,) + grid.physical_shape))
    field_hat = to_spectral(field, grid)
    c = grid.h
    setup = Setup(grid=grid, dt=1.0, kT=kT, kernel_width=c)
    model = Model(fluid_coefficients(grid, DENSITY, VISCOSITY, kT, 1.0), jnp.full(n_points, 1e-7))
    noise = draw_noise(model.fluid, key, grid)
    state = initial_state(grid, X)

    run = jax.jit(lambda s: advance(setup, model, s, key, steps_per_call))
    parts = {
        "step (total)": timed(run, state, repeat=repeat) / steps_per_call,
        "forward FFT, 3 fields": timed(jax.jit(lambda f: to_spectral(f, grid)), field, repeat=repeat),
        "inverse FFT, 3 fields": timed(jax.jit(lambda f: to_physical(f, grid)), field_hat, repeat=repeat),
        "noise (Ξ̂ and the c₂ draw)": timed(jax.jit(lambda k: draw_noise(model.fluid, k, grid)), key, repeat=repeat),
        "fluid update (3.52)-(3.60)": timed(jax.jit(lambda u, f, w: fluid_step(model.fluid, u, f, w)),
                                            field_hat, field_hat, noise, repeat=repeat),
        "stencil": timed(jax.jit(lambda x: make_stencil(x, grid, c)), X, repeat=repeat),
        "spread + drift": timed(jax.jit(lambda x, f: spread(make_stencil(x, grid, c), f, grid, kT)), X, F, repeat=repeat),
        "interpolate": timed(jax.jit(lambda x, u: interpolate(make_stencil(x, grid, c), u, grid)), X, field, repeat=repeat),
    }
    return parts


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[32, 64, 128])
    parser.add_argument("--points", type=int, default=10_000, help="immersed points (default 10⁴)")
    parser.add_argument("--repeat", type=int, default=10)
    args = parser.parse_args()
    print(f"jax {jax.__version__} on {jax.devices()[0].platform}, {os.cpu_count()} CPUs, {platform.processor() or platform.machine()}")
    print(f"{args.points} immersed points; times in ms (median of {args.repeat})")
    rows = {N: bench_size(N, args.points, args.repeat) for N in args.sizes}
    names = list(next(iter(rows.values())))
    print(f"{'part':28s}" + "".join(f"{'N=' + str(N):>10s}" for N in args.sizes))
    for name in names:
        print(f"{name:28s}" + "".join(f"{rows[N][name]:10.2f}" for N in args.sizes))


if __name__ == "__main__":
    main()
