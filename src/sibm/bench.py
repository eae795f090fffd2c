"""Milliseconds per SIBM step and of its parts (used by ``sibm bench`` and ``benchmarks/``), and
the floor of a step on this machine: SciPy's FFTs of the three velocity fields and NumPy's
normals for the same count (``benchmarks/bench_floor.py``, docs/performance.md)."""

import os
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from sibm.builder import build
from sibm.cache import jit
from sibm.config import load_config, parse_config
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
    run = jit(lambda s: advance(stepper, s, key, steps_per_call))
    out = {"step (total)": timed(run, state, repeat=repeat) / steps_per_call}
    if parts:
        out.update({
            "forward FFT, 3 fields": timed(jit(lambda f: to_spectral(f, grid)), field, repeat=repeat),
            "inverse FFT, 3 fields": timed(jit(lambda f: to_physical(f, grid)), field_hat, repeat=repeat),
            "noise (Ξ̂ and the c₂ draw)": timed(jit(lambda k: draw_noise(coefficients, k, grid)), key, repeat=repeat),
            "fluid update (3.52)-(3.60)": timed(jit(lambda u, f, w: fluid_step(coefficients, u, f, w)),
                                                field_hat, field_hat, noise, repeat=repeat),
            "stencil": timed(jit(lambda x: make_stencil(x, grid, c)), X, repeat=repeat),
            "spread + drift": timed(jit(lambda x, f: spread(make_stencil(x, grid, c), f, grid, kT)), X, F, repeat=repeat),
            "interpolate": timed(jit(lambda x, u: interpolate(make_stencil(x, grid, c), u, grid)), X, field, repeat=repeat),
        })
    return out


def table(rows: dict, sizes) -> str:
    names = list(next(iter(rows.values())))
    lines = [f"{'part':28s}" + "".join(f"{'N=' + str(N):>10s}" for N in sizes)]
    for name in names:
        lines.append(f"{name:28s}" + "".join(f"{rows[N][name]:10.2f}" for N in sizes))
    return "\n".join(lines)


VESICLE_CONFIG = Path(__file__).resolve().parents[2] / "examples" / "table1_np100.toml"
"""The vesicle of the benchmarks (κ_b = 20 k_BT, Table 2's σ and κ_s, normal slip, membrane
confinement); its size, solutes and grid are set by :func:`vesicle`. In a source checkout (the
benchmarks run from one; an installed wheel has no examples/)."""


def vesicle_config(N: int, subdivisions: int, n_solutes: int, config: Path = VESICLE_CONFIG):
    """The config of :func:`vesicle`."""
    return load_config(config, [f"grid.N={N}", f"grid.L={N * 500.0 / 64}", f"membrane.subdivisions={subdivisions}",
                                "membrane.radius=100.0", f"solutes.count={n_solutes}"])


def vesicle(N: int, subdivisions: int, n_solutes: int, config: Path = VESICLE_CONFIG):
    """The :class:`sibm.builder.Simulation` of a vesicle of radius 100 nm (12·4^k + 2 vertices at
    ``subdivisions`` k) with ``n_solutes`` confined solutes on an N³ grid of Table 2's mesh width
    (L = N × 7.8125 nm; the vesicle needs N ≥ 32)."""
    return build(vesicle_config(N, subdivisions, n_solutes, config))


def normals_per_step(N: int, n_points: int) -> int:
    """Normal draws of one explicit step: two divergence-free white noises of two complex scalar
    fields each on the half spectrum (:func:`sibm.fluid.draw_noise`), and 3 per immersed point."""
    return 8 * N * N * (N // 2 + 1) + 3 * n_points


def floor_times(N: int, n_points: int, repeat: int) -> dict:
    """The floor of one step, ms: SciPy's forward and inverse real FFT of three N³ fields (all
    cores) and NumPy's SFC64 normals for :func:`normals_per_step`; median of ``repeat``."""
    import scipy.fft

    rng = np.random.default_rng(0)
    field = rng.normal(size=(3, N, N, N))
    field_hat = scipy.fft.rfftn(field, axes=(1, 2, 3))
    workers = os.cpu_count()
    generator = np.random.Generator(np.random.SFC64(0))
    count = normals_per_step(N, n_points)
    return {
        "forward FFT, 3 fields": timed(lambda: scipy.fft.rfftn(field, axes=(1, 2, 3), workers=workers), repeat=repeat),
        "inverse FFT, 3 fields": timed(lambda: scipy.fft.irfftn(field_hat, s=(N, N, N), axes=(1, 2, 3), workers=workers),
                                       repeat=repeat),
        f"normals ({count:.3g})": timed(lambda: generator.standard_normal(count), repeat=repeat),
    }


def system_times(sim, repeat: int, steps: int = 20) -> dict:
    """One step of ``sim`` (its scheme's ``step``, ``steps`` fused under ``lax.fori_loop``) and
    the parts of the explicit step, ms, median of ``repeat``: forces −∇Ẽ, stencil, spread + drift,
    the FFT pair, the noise, the fluid update, interpolation, the slip update, and the fluid's part
    fused as in the step (noise, forward FFT, update, inverse FFT), which the step's total minus the
    sum of the parts cannot be told apart from without."""
    stepper, fluid, grid = sim.stepper, sim.fluid, sim.fluid.grid
    state, key = sim.initial_state(), jax.random.key(0)
    X, c = state.X, fluid.kernel_width
    run = jit(lambda s: advance(stepper, s, key, steps))
    stencil = jit(lambda x: make_stencil(x, grid, c))(X)
    F = jit(lambda x: stepper.system.forces(x, 0.0))(X)
    field = to_physical(state.u_hat, grid)
    noise = draw_noise(stepper.coefficients, key, grid)
    return {
        "step (total)": timed(run, state, repeat=repeat) / steps,
        "forces −∇Ẽ": timed(jit(lambda x: stepper.system.forces(x, 0.0)), X, repeat=repeat),
        "stencil": timed(jit(lambda x: make_stencil(x, grid, c)), X, repeat=repeat),
        "spread + drift": timed(jit(lambda st, f: spread(st, f, grid, fluid.kT)), stencil, F, repeat=repeat),
        "FFT pair, 3 fields": timed(jit(lambda f: to_physical(to_spectral(f, grid), grid)), field, repeat=repeat),
        "noise": timed(jit(lambda k: draw_noise(stepper.coefficients, k, grid)), key, repeat=repeat),
        "fluid update": timed(jit(lambda u, w: fluid_step(stepper.coefficients, u, u, w)), state.u_hat, noise,
                              repeat=repeat),
        "interpolate": timed(jit(lambda st, u: interpolate(st, u, grid)), stencil, field, repeat=repeat),
        "fluid fused (noise, FFTs, update)": timed(jit(lambda u, f, k: fluid_step(
            stepper.coefficients, u, to_spectral(f, grid), draw_noise(stepper.coefficients, k, grid))[1]), state.u_hat,
            field, key, repeat=repeat),
        "slip update": timed(jit(lambda x, k, f: stepper.slip_update(x, jax.random.normal(k, x.shape), f,
                                                                      stepper.dt)[0]), X, key, F, repeat=repeat),
    }


def free_points(N: int, n_points: int):
    """The fluid with ``n_points`` free solutes (no forces) as a :class:`sibm.builder.Simulation`,
    L = N × 7.8125 nm."""
    return build(parse_config({"grid": {"N": N, "L": N * 500.0 / 64}, "solutes": {"count": n_points}}))


def replica_throughput(config, replicas: int, steps: int, repeat: int) -> float:
    """Steps × replicas per second of ``replicas`` copies of ``config`` advanced as one batch
    (:class:`sibm.run.BatchRunner`, records every ``steps`` steps as a run would), median of
    ``repeat`` blocks of ``steps`` steps after a warm-up block."""
    from sibm.config import replica_configs
    from sibm.run import BatchRunner

    data = config.model_dump()
    data["run"] = {"replicas": replicas, "replica_index": None}
    sims = [build(c) for c in replica_configs(parse_config(data))]
    runner = BatchRunner.of(sims, steps)
    states, active = [sim.initial_state() for sim in sims], [True] * replicas
    ms = timed(lambda: runner(states, 1, active), repeat=repeat)
    return replicas * steps / (ms / 1e3)
