"""Which pressure the jump (4.23) measures: over the Gibbs distribution ⟨ΛF⟩ = k_BT ∇n and the
drift density of (3.32) is −k_BT ∇n, so the jump of the pressure of ΛF alone is k_BT times the
solute density at the centre (van 't Hoff for the actual concentration), and the jump of the total
force density is 0. Checked by exact (independent) samples of ideal solutes in the soft well (4.8),
through the package's own spreading and pressure operators (docs/theory.md)."""

import jax
import jax.numpy as jnp
import numpy as np

from sibm import terms
from sibm.energy import ImmersedSystem, Term
from sibm.fluid import pressure_hat
from sibm.grid import Grid, to_physical, to_spectral
from sibm.integrator import Fluid, make_stepper
from sibm.kernel import phi
from sibm.observables import number_density, pressure_field, pressure_jump
from sibm.solutes import well_strength_for_barrier
from sibm.units import BOLTZMANN, DENSITY, TEMPERATURE, VISCOSITY

KT = BOLTZMANN * TEMPERATURE


def _radii(rng, n, R, strength, c, grid_points=200_001):
    """Independent draws of r with density ∝ r² exp(−U(r)/k_BT) on [0, R] (inverse CDF)."""
    r = np.linspace(0.0, R, grid_points)
    weight = r**2 * np.exp(-strength * np.asarray(phi((r - R) / c)) / c / KT)
    cdf = np.concatenate([[0.0], np.cumsum(0.5 * (weight[1:] + weight[:-1]) * np.diff(r))])
    Z = 4 * np.pi * cdf[-1]
    return np.interp(rng.uniform(size=n) * cdf[-1], cdf, r), Z


def test_lambda_f_jump_is_kT_times_the_centre_density_and_the_total_jump_is_zero():
    grid, R, n_p, samples = Grid(32, 250.0), 60.0, 40, 2000
    c = grid.h
    center = np.full(3, grid.L / 2)
    strength = float(well_strength_for_barrier(15 * KT, c))
    well = Term("interaction", terms.well, {"center": jnp.asarray(center), "radius": R, "strength": strength, "c": c})
    system = ImmersedSystem(0, n_p, terms=(well,), mobility=jnp.full(n_p, 1.0))
    stepper = make_stepper(Fluid(grid, DENSITY, VISCOSITY, KT, c), system, 1.0)

    def jumps(X):
        state = stepper.init(X)
        f_total, _, _ = stepper.force_density(X, 0.0)  # ΛF + k_BT ∇_X·Λ
        p_total = to_physical(pressure_hat(stepper.coefficients, to_spectral(f_total, grid), grid.h)[None], grid)[0]
        center_j = jnp.asarray(center)
        return (pressure_jump(pressure_field(stepper, state), center_j, grid, c),
                pressure_jump(p_total, center_j, grid, c),
                KT * number_density(X, center_j, grid.L, c))

    rng = np.random.default_rng(7)
    r, Z = _radii(rng, samples * n_p, R, strength, c)
    u = rng.normal(size=(samples * n_p, 3))
    X = (center + u / np.linalg.norm(u, axis=1, keepdims=True) * r[:, None]).reshape(samples, n_p, 3)
    lam, total, density = (np.asarray(v) for v in jax.lax.map(jax.jit(jumps), jnp.asarray(X)))
    se = lambda v: v.std(ddof=1) / np.sqrt(len(v))  # noqa: E731  independent samples
    # the exact centre density: the kernel's support (2c) lies where U = 0, so n(0) = N_p / Z
    expected = KT * n_p / Z
    assert abs(density.mean() - expected) < 3 * se(density), (density.mean(), expected, se(density))
    assert abs(lam.mean() - expected) < 3 * se(lam), (lam.mean(), expected, se(lam))
    assert abs(total.mean()) < 3 * se(total), (total.mean(), se(total))
    # and the two are far apart: the test can tell them (and N_p k_BT/V, the hard-wall value) from each other
    assert expected > 10 * se(lam) and abs(expected - KT * n_p / (4 * np.pi * R**3 / 3)) > 10 * se(lam)
