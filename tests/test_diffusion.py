"""A free solute in the fluctuating fluid diffuses with D = k_BT/γ + k_BT M_fluid (within sampling error)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from sibm.energy import ImmersedSystem
from sibm.fluid import equilibrium_velocity
from sibm.grid import Grid
from sibm.integrator import Fluid, make_stepper, simulate
from sibm.kernel import phi
from sibm.units import BOLTZMANN, DENSITY, TEMPERATURE, VISCOSITY

KT = BOLTZMANN * TEMPERATURE
GRID = Grid(16, 125.0)  # Table 2's mesh width; slowest fluid mode τ = 0.52 ns


def kernel_structure_factor(grid, X, c):
    """|S_k(X)|² with S_k(X) = Σ_m e^{2πi k·m/N} δ_c(x_m − X) h³ (separable), full spectrum, averaged over X."""
    N, h = grid.N, grid.h
    m = np.arange(N)
    k = np.arange(N)
    total = np.zeros((N, N, N))
    for x in X:
        factors = []
        for a in range(3):
            d = m * h - x[a]
            d -= grid.L * np.round(d / grid.L)
            w = np.asarray(phi(d / c)) / c * h
            factors.append(np.abs(np.exp(2j * np.pi * np.outer(k, m) / N) @ w) ** 2)
        total += factors[0][:, None, None] * factors[1][None, :, None] * factors[2][None, None, :]
    return total / len(X)


def expected_fluid_msd(grid, t, c, rng):
    """E|ΔX|² over time t from the fluid: Σ_k |S_k|² d_k (k_BT/ρL³) 2τ_k² (t/τ_k − 1 + e^{−t/τ_k}),
    the exact Ornstein–Uhlenbeck displacement of each mode seen through the kernel (point held fixed);
    its t → ∞ slope is 6 k_BT M_fluid with the periodic immersed-boundary self-mobility M_fluid."""
    N = grid.N
    k = np.arange(N)
    sin2 = np.sin(np.pi * k / N) ** 2
    rate = 4 * VISCOSITY / (DENSITY * grid.h**2) * (sin2[:, None, None] + sin2[None, :, None] + sin2[None, None, :])
    on_K = np.isin(k, [0, N // 2])
    d = np.where(on_K[:, None, None] & on_K[None, :, None] & on_K[None, None, :], 3.0, 2.0)
    S2 = kernel_structure_factor(grid, rng.uniform(0, grid.L, size=(64, 3)), c)
    rate[0, 0, 0] = 1.0  # k = 0 carries nothing
    tau = 1 / rate
    msd = S2 * d * KT / (DENSITY * grid.L**3) * 2 * tau**2 * (t / tau - 1 + np.exp(-t / tau))
    msd[0, 0, 0] = 0.0
    return msd.sum()


@pytest.mark.parametrize("stokes_radius", [None, 7.0])  # no slip (fluid only), and slip ≈ fluid part
def test_free_solute_diffusion(stokes_radius):
    n_points, n_steps, block = 200, 1200, 40
    mobility = 0.0 if stokes_radius is None else 1 / (6 * np.pi * VISCOSITY * stokes_radius)
    system = ImmersedSystem(0, n_points, terms=(), mobility=jnp.full(n_points, mobility))  # free solutes
    stepper = make_stepper(Fluid(GRID, DENSITY, VISCOSITY, KT, GRID.h), system, 1.0)
    rng = np.random.default_rng(0 if stokes_radius is None else 1)
    X0 = rng.uniform(0, GRID.L, size=(n_points, 3))
    key, key0 = jax.random.split(jax.random.key(3))
    state = stepper.init(X0, equilibrium_velocity(stepper.coefficients, key0, GRID, DENSITY, KT))
    _, X, _ = simulate(stepper, state, key, n_steps // block + 1, block, lambda st, s: s.X)
    X = np.asarray(X)  # positions every `block` steps
    msd_per_block = np.mean(np.sum((X[1:] - X[:-1]) ** 2, axis=-1), axis=1)  # one mean per block
    measured = msd_per_block.mean()
    stderr = msd_per_block.std(ddof=1) / np.sqrt(msd_per_block.size)
    expected = 6 * KT * mobility * block + expected_fluid_msd(GRID, block, GRID.h, rng)
    assert stderr < 0.03 * expected
    assert abs(measured - expected) < 4 * stderr, (measured, expected, stderr)
