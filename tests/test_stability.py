"""The stability estimate puts the boundary between a Δt that runs and one that diverges."""

from dataclasses import replace

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from sibm.fluid import fluid_coefficients
from sibm.grid import Grid
from sibm.integrator import Model, Setup, initial_state, simulate
from sibm.membrane import reference_geometry
from sibm.mesh import icosphere
from sibm.model import System, SystemParams
from sibm.run import DivergenceError, run_blocks, system_status
from sibm.stability import estimate_stability, probe_stability
from sibm.units import BENDING_MODULUS, BOLTZMANN, DENSITY, SHEAR_MODULUS, TEMPERATURE, VISCOSITY

KT = BOLTZMANN * TEMPERATURE
GRID = Grid(16, 125.0)
GAMMA = 6 * np.pi * VISCOSITY * 1.0


def _dimers():
    """Stiff dimers: the slip channel, relative coordinate relaxing at 2K/γ, so Δt_max ≈ γ/K = 1 ns."""
    n = 10
    system = System(n_membrane=0, n_solutes=2 * n, kernel_width=GRID.h, L=GRID.L)
    params = SystemParams(spring_pairs=jnp.asarray(np.arange(2 * n).reshape(n, 2)), spring_k=GAMMA)
    rng = np.random.default_rng(0)
    X = np.repeat(rng.uniform(0, GRID.L, (n, 3)), 2, axis=0) + rng.normal(size=(2 * n, 3))
    return system, params, jnp.full(2 * n, 1 / GAMMA), X, X.mean(axis=0)


def _membrane():
    """Table 2's shear modulus on a 162-vertex sphere without slip: the fluid-mediated channel."""
    V, mesh = icosphere(2)
    Z = GRID.L / 2 + 30.0 * V
    system = System(n_membrane=len(V), n_solutes=0, kernel_width=GRID.h, L=GRID.L)
    params = SystemParams(mesh=mesh, reference=reference_geometry(jnp.asarray(Z), mesh),
                          kappa_b=BENDING_MODULUS, kappa_s=SHEAR_MODULUS)
    X = Z + 0.3 * np.random.default_rng(1).normal(size=Z.shape)
    return system, params, jnp.zeros(len(V)), X, Z


def _deviation_growth(system, params, mobility, X, reference, dt, steps=300):
    setup = Setup(grid=GRID, dt=dt, kT=KT, kernel_width=GRID.h, thermal=False, force=system)
    model = Model(fluid_coefficients(GRID, DENSITY, VISCOSITY, KT, dt), mobility, params)

    def deviation(s):
        d = s.X - reference
        return jnp.max(jnp.abs(d - jnp.mean(d, axis=0)))

    _, rec, _ = simulate(setup, model, initial_state(GRID, X), jax.random.key(0), steps // 10, 10, deviation)
    rec = np.asarray(rec)
    return np.inf if not np.all(np.isfinite(rec)) else rec.max() / rec[0]


@pytest.mark.parametrize("configuration", [_dimers, _membrane])
def test_estimate_separates_stable_from_diverging_runs(configuration):
    system, params, mobility, X, reference = configuration()
    setup = Setup(grid=GRID, dt=1.0, kT=KT, kernel_width=GRID.h, force=system)
    model = Model(fluid_coefficients(GRID, DENSITY, VISCOSITY, KT, 1.0), mobility, params)
    est = estimate_stability(setup, model, X, DENSITY, VISCOSITY)
    assert np.isfinite(est.dt_max) and est.dt_max > 0
    assert _deviation_growth(system, params, mobility, X, reference, 0.7 * est.dt_max) < 3.0
    assert _deviation_growth(system, params, mobility, X, reference, 1.4 * est.dt_max) > 10.0
    # the verdict at Δt = 1 ns agrees with the estimate
    assert est.stable == (est.dt_max > 1.0 + 1e-2) or abs(est.dt_max - 1.0) < 1e-2
    if configuration is _dimers:
        assert abs(est.dt_max - 1.0) < 0.05  # slip channel: γ/K, a little less with the fluid's help
    else:
        assert not est.stable and est.spectral_radius > 2  # PHYSICS-NOTES: Table 2's κ_s diverges at 1 ns


def _rough_membrane(gamma):
    """A 162-vertex sphere (R = 45 nm) with normal slip: smooth, it is linearly stable at Δt = 1 ns
    whatever γ; with γ = 2e6 the slip noise (1.6 nm per step) roughens it until the tilted vertex
    normals let the in-plane shear into the slip channel, and the run folds within tens of steps."""
    V, mesh = icosphere(2)
    X = GRID.L / 2 + 45.0 * V
    system = System(n_membrane=len(V), n_solutes=0, kernel_width=GRID.h, L=GRID.L)
    params = SystemParams(mesh=mesh, reference=reference_geometry(jnp.asarray(X), mesh), kappa_b=1e6, kappa_s=5e6)
    setup = Setup(grid=GRID, dt=1.0, kT=KT, kernel_width=GRID.h, force=system, slip="normal")
    model = Model(fluid_coefficients(GRID, DENSITY, VISCOSITY, KT, 1.0), jnp.full(len(V), 1 / gamma), params)
    return setup, model, system, params, initial_state(GRID, jnp.asarray(X))


@pytest.mark.parametrize("gamma, diverges", [(2e6, True), (2e8, False)])
def test_thermal_probe_agrees_with_short_runs(gamma, diverges):
    setup, model, system, params, state = _rough_membrane(gamma)
    key = jax.random.key(0)

    def status(s):
        return system_status(system, params, s, escape_margin=0.0)

    initial = estimate_stability(setup, model, state.X, DENSITY, VISCOSITY, refinements=1)
    assert initial.dt_max > 1.5  # the smooth sphere hides the problem
    probe = probe_stability(setup, model, state, key, 20, DENSITY, VISCOSITY, status=status, refinements=1)
    assert probe.stable == (not diverges)
    # an independent run (another key) of 150 steps with the guard
    try:
        run_blocks(setup, model, state, jax.random.key(1), 150, 1, lambda s: {}, status=status, quiet=True)
        ran = True
    except DivergenceError:
        ran = False
    assert ran == (not diverges)
