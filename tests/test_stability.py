"""The stability estimate puts the boundary between a Δt that runs and one that diverges."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from sibm import terms
from sibm.builder import build
from sibm.config import parse_config
from sibm.energy import ImmersedSystem, Term
from sibm.grid import Grid
from sibm.integrator import Fluid, make_stepper, simulate
from sibm.membrane import reference_geometry
from sibm.mesh import icosphere
from sibm.run import BlockRunner, DivergenceError
from sibm.stability import estimate_stability, probe_stability
from sibm.units import BENDING_MODULUS, BOLTZMANN, DENSITY, SHEAR_MODULUS, TEMPERATURE, VISCOSITY

KT = BOLTZMANN * TEMPERATURE
GRID = Grid(16, 125.0)
GAMMA = 6 * np.pi * VISCOSITY * 1.0


def _fluid(thermal=True):
    return Fluid(GRID, DENSITY, VISCOSITY, KT, GRID.h, thermal)


def _elastic_membrane(mesh, Z, kappa_b, kappa_s, mobility, slip="isotropic"):
    """Bending κ_b and shear κ_s (reference Z) on the vertices, no tension, no solutes."""
    reference = reference_geometry(jnp.asarray(Z), mesh)
    energy = (Term("bending", terms.bending, {"mesh": mesh, "kappa_b": kappa_b}),
              Term("shear", terms.shear, {"mesh": mesh, "kappa_s": kappa_s, "reference": reference}))
    return ImmersedSystem(len(Z), 0, slip=slip, terms=energy, mobility=mobility, mesh=mesh)


def _dimers():
    """Stiff dimers: the slip channel, relative coordinate relaxing at 2K/γ, so Δt_max ≈ γ/K = 1 ns."""
    n = 10
    springs = Term("springs", terms.springs, {"pairs": jnp.asarray(np.arange(2 * n).reshape(n, 2)), "K": GAMMA,
                                              "L": GRID.L, "cut_time": jnp.inf})
    system = ImmersedSystem(0, 2 * n, terms=(springs,), mobility=jnp.full(2 * n, 1 / GAMMA))
    rng = np.random.default_rng(0)
    X = np.repeat(rng.uniform(0, GRID.L, (n, 3)), 2, axis=0) + rng.normal(size=(2 * n, 3))
    return system, X, X.mean(axis=0)


def _membrane():
    """Table 2's shear modulus on a 162-vertex sphere without slip: the fluid-mediated channel."""
    V, mesh = icosphere(2)
    Z = GRID.L / 2 + 30.0 * V
    system = _elastic_membrane(mesh, Z, BENDING_MODULUS, SHEAR_MODULUS, jnp.zeros(len(V)))
    X = Z + 0.3 * np.random.default_rng(1).normal(size=Z.shape)
    return system, X, Z


def _deviation_growth(system, X, reference, dt, steps=300):
    stepper = make_stepper(_fluid(thermal=False), system, dt)

    def deviation(stepper, s):
        d = s.X - reference
        return jnp.max(jnp.abs(d - jnp.mean(d, axis=0)))

    _, rec, _ = simulate(stepper, stepper.init(X), jax.random.key(0), steps // 10, 10, deviation)
    rec = np.asarray(rec)
    return np.inf if not np.all(np.isfinite(rec)) else rec.max() / rec[0]


@pytest.mark.parametrize("configuration", [_dimers, _membrane])
def test_estimate_separates_stable_from_diverging_runs(configuration):
    system, X, reference = configuration()
    est = estimate_stability(make_stepper(_fluid(), system, 1.0), X)
    assert np.isfinite(est.dt_max) and est.dt_max > 0
    assert _deviation_growth(system, X, reference, 0.7 * est.dt_max) < 3.0
    assert _deviation_growth(system, X, reference, 1.4 * est.dt_max) > 10.0
    # the verdict at Δt = 1 ns agrees with the estimate
    assert est.stable == (est.dt_max > 1.0 + 1e-2) or abs(est.dt_max - 1.0) < 1e-2
    if configuration is _dimers:
        assert abs(est.dt_max - 1.0) < 0.05  # slip channel: γ/K, a little less with the fluid's help
    else:
        assert not est.stable and est.spectral_radius > 2  # docs/stability.md: Table 2's κ_s diverges at 1 ns


def _rough_membrane(gamma):
    """A 162-vertex sphere (R = 45 nm) with normal slip: smooth, it is linearly stable at Δt = 1 ns
    whatever γ; with γ = 2e6 the slip noise (1.6 nm per step) roughens it until the tilted vertex
    normals let the in-plane shear into the slip channel, and the run folds within tens of steps."""
    V, mesh = icosphere(2)
    X = GRID.L / 2 + 45.0 * V
    system = _elastic_membrane(mesh, X, 1e6, 5e6, jnp.full(len(V), 1 / gamma), slip="normal")
    stepper = make_stepper(_fluid(), system, 1.0)
    return stepper, stepper.init(jnp.asarray(X))


def _membrane_guard():
    """The run guard of a lone membrane, as a run of it builds it: (status, messages)."""
    sim = build(parse_config({"grid": {"N": GRID.N, "L": GRID.L},
                              "membrane": {"enabled": True, "subdivisions": 2, "radius": 45.0}}))
    assert any("non-finite" in m for m in sim.messages) and any("triangle inverted" in m for m in sim.messages)
    return sim.status, sim.messages


@pytest.mark.parametrize("gamma, diverges", [(2e6, True), (2e8, False)])
def test_thermal_probe_agrees_with_short_runs(gamma, diverges):
    stepper, state = _rough_membrane(gamma)
    key = jax.random.key(0)
    status, messages = _membrane_guard()

    initial = estimate_stability(stepper, state.X, refinements=1)
    assert initial.dt_max > 1.5  # the smooth sphere hides the problem
    probe = probe_stability(stepper, state, key, 20, status=status, messages=messages, refinements=1)
    assert probe.stable == (not diverges)
    # an independent run (another key) of 150 steps with the guard
    try:
        BlockRunner(stepper, jax.random.key(1), lambda st, s: {}, 1, status, messages).records(state, 150, per_block=100)
        ran = True
    except DivergenceError:
        ran = False
    assert ran == (not diverges)
