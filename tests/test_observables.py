"""Observables of §4.2–4.3: wall pressure (4.9), volume and radius (4.15), centroid (4.21),
pressure jump (4.23)."""

import jax
import jax.numpy as jnp
import numpy as np

from sibm import terms
from sibm.energy import ImmersedSystem, Term
from sibm.grid import Grid
from sibm.integrator import Fluid, make_stepper
from sibm.kernel import phi_prime
from sibm.mesh import icosphere
from sibm.observables import centroid, membrane_volume, pressure_field, pressure_jump, wall_pressure
from sibm.theory import sphere_radius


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
    assert abs(float(sphere_radius(vol)) / 40.0 - 1) < 2e-4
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
        system = ImmersedSystem(len(V), 0, terms=(Term("tension", terms.tension, {"mesh": mesh, "sigma": sigma}),),
                                mobility=jnp.zeros(len(V)), mesh=mesh)
        stepper = make_stepper(Fluid(grid, 1.0, 1.0, 0.0, grid.h, thermal=False), system, 1.0)
        p = pressure_field(stepper, stepper.init(X))
        jump = float(pressure_jump(p, centroid(jnp.asarray(X)), grid, grid.h))
        errors.append(abs(jump / (2 * sigma / R) - 1))
    assert errors[0] < 5e-3 and errors[1] < errors[0], errors  # measured 9.5e-4 and 1.7e-4
