"""Milliseconds per SIBM step and of its parts (used by ``sibm bench`` and ``benchmarks/``)."""

import time

import jax
import jax.numpy as jnp
import numpy as np

from sibm.coupling import interpolate, make_stencil, spread
from sibm.energy import ImmersedSystem
from sibm.fluid import draw_noise, fluid_step
from sibm.grid import Grid, to_physical, to_spectral
from sibm.integrator import Fluid, advance, make_stepper
from sibm.units import BOLTZMANN, DENSITY, TEMPERATURE, VISCOSITY


def timed(fn, *args, repeat):
    """Median wall time of ``fn(*args)`` in ms over ``repeat`` calls after a warm-up call."""
    jax.block_until_ready(fn(*args))
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        jax.block_until_ready(fn(*args))
        times.append(time.perf_counter() - t0)
    return 1e3 * float(np.median(times))


def bench_size(N, n_points, repeat, steps_per_call=10, parts=True):
    """Times at grid size N with ``n_points`` free immersed points (L = N × 7.8125 nm, Table 2 fluid)."""
    L = N * 500.0 / 64
    grid = Grid(N, L)
    kT = BOLTZMANN * TEMPERATURE
    rng = np.random.default_rng(0)
    key = jax.random.key(0)
    X = jnp.asarray(rng.uniform(0, L, size=(n_points, 3)))
    F = jnp.asarray(rng.normal(size=(n_points, 3)))
    field = jnp.asarray(rng.normal(size=(3,) + grid.physical_shape))
    field_hat = to_spectral(field, grid)
    c = grid.h
    system = ImmersedSystem(0, n_points, terms=(), mobility=jnp.full(n_points, 1e-7))  # free points, no forces
    stepper = make_stepper(Fluid(grid, DENSITY, VISCOSITY, kT, c), system, 1.0)
    coefficients = stepper.coefficients
    noise = draw_noise(coefficients, key, grid)
    state = stepper.init(X)
    run = jax.jit(lambda s: advance(stepper, s, key, steps_per_call))
    out = {"step (total)": timed(run, state, repeat=repeat) / steps_per_call}
    if parts:
        out.update({
            "forward FFT, 3 fields": timed(jax.jit(lambda f: to_spectral(f, grid)), field, repeat=repeat),
            "inverse FFT, 3 fields": timed(jax.jit(lambda f: to_physical(f, grid)), field_hat, repeat=repeat),
            "noise (Ξ̂ and the c₂ draw)": timed(jax.jit(lambda k: draw_noise(coefficients, k, grid)), key, repeat=repeat),
            "fluid update (3.52)-(3.60)": timed(jax.jit(lambda u, f, w: fluid_step(coefficients, u, f, w)),
                                                field_hat, field_hat, noise, repeat=repeat),
            "stencil": timed(jax.jit(lambda x: make_stencil(x, grid, c)), X, repeat=repeat),
            "spread + drift": timed(jax.jit(lambda x, f: spread(make_stencil(x, grid, c), f, grid, kT)), X, F, repeat=repeat),
            "interpolate": timed(jax.jit(lambda x, u: interpolate(make_stencil(x, grid, c), u, grid)), X, field, repeat=repeat),
        })
    return out


def table(rows: dict, sizes) -> str:
    names = list(next(iter(rows.values())))
    lines = [f"{'part':28s}" + "".join(f"{'N=' + str(N):>10s}" for N in sizes)]
    for name in names:
        lines.append(f"{name:28s}" + "".join(f"{rows[N][name]:10.2f}" for N in sizes))
    return "\n".join(lines)
