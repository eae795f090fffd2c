"""Observables of §4.2–4.3: wall pressure (4.9), volume and radius (4.15), centroid (4.21),
pressure jump (4.23)."""

import jax
import jax.numpy as jnp
import numpy as np

from sibm.fluid import fluid_coefficients
from sibm.grid import Grid
from sibm.integrator import Model, Setup, initial_state, pressure_field
from sibm.kernel import phi_prime
from sibm.membrane import reference_geometry
from sibm.mesh import icosphere
from sibm.model import System, SystemParams
from sibm.observables import centroid, effective_radius, membrane_volume, pressure_jump, wall_pressure


def test_wall_pressure_of_one_particle():
    """−F·n̂ = U′(r) = (λ/c²) φ′((r − R)/c) for the well (4.8), divided by 4πR²."""
    center, R, lam, c = np.array([1.0, 2.0, 3.0]), 20.0, 7.0, 1.5
    r = R - 0.6
    X = jnp.asarray([center + r * np.array([0.6, 0.0, 0.8])])
    expected = lam / c**2 * float(phi_prime((r - R) / c)) / (4 * np.pi * R**2)
    assert abs(float(wall_pressure(X, jnp.asarray(center), R, lam, c)) - expected) < 1e-14 * abs(expected)
    assert expected > 0


def test_volume_radius_centroid_of_sphere():
    V, mesh = icosphere(5)
    X = 40.0 * V + np.array([5.0, 6.0, 7.0])
    vol = membrane_volume(jnp.asarray(X), mesh)
    assert abs(float(effective_radius(vol)) / 40.0 - 1) < 2e-4
    np.testing.assert_allclose(centroid(jnp.asarray(X)), [5.0, 6.0, 7.0], atol=1e-12)


def test_pressure_jump_of_a_tense_sphere_is_laplace():
    """A spherical membrane under tension σ at rest: [p] = 2σ/R (Laplace) from the spread tension
    forces through (3.49) and (4.23), to the immersed-boundary smearing error, which shrinks as R/h grows."""
    errors = []
    for N, level in ((32, 4), (64, 5)):
        grid = Grid(N, 160.0)
        V, mesh = icosphere(level)
        R, sigma = 40.0, 3.0
        X = grid.L / 2 + 0.37 + R * V  # off the grid symmetry
        system = System(n_membrane=len(V), n_solutes=0, kernel_width=grid.h, L=grid.L)
        params = SystemParams(mesh=mesh, sigma=sigma, reference=reference_geometry(jnp.asarray(X), mesh))
        setup = Setup(grid=grid, dt=1.0, kT=0.0, kernel_width=grid.h, thermal=False, force=system)
        model = Model(fluid_coefficients(grid, 1.0, 1.0, 0.0, 1.0), jnp.zeros(len(V)), params)
        p = pressure_field(setup, model, initial_state(grid, X))
        jump = float(pressure_jump(p, centroid(jnp.asarray(X)), grid, grid.h))
        errors.append(abs(jump / (2 * sigma / R) - 1))
    assert errors[0] < 5e-3 and errors[1] < errors[0], errors  # measured 9.5e-4 and 1.7e-4
