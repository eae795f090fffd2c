"""The equilibrium area of a thermal triangulated membrane: ⟨σA⟩ = (3/2)(N_v − 1) k_BT exactly."""

import importlib.util
from pathlib import Path

import numpy as np
import pytest

from sibm.theory import discrete_equilibrium_radius, equilibrium_radius, membrane_mean_area
from sibm.units import BOLTZMANN, TEMPERATURE

KT = BOLTZMANN * TEMPERATURE
EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "membrane_area.py"


def _example():
    spec = importlib.util.spec_from_file_location("membrane_area", EXAMPLE)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_tension_membrane_samples_the_exact_mean_area():
    """The example's default: 42 vertices, tension only (2.5), Δt = 1 ns, 20 000 steps.

    Under σA alone the continuum picture (no solutes, no pressure) would let the vesicle shrink
    to nothing; the discrete membrane's N_v − 1 degrees of freedom of scale hold ⟨σA⟩ at
    (3/2)(N_v − 1)k_BT = 61.5 k_BT whatever shapes it visits (its triangles fold freely here,
    which does not matter). The area relaxes in τ ≈ N_vγ/(8πσ) ≈ 160 ns; 20 µs are recorded.
    """
    est, exact = _example().mean_area()
    assert abs(exact - 61.5) < 1e-9
    assert est.stderr < 0.02 * exact  # long enough to tell N_v − 1 from, e.g., N_v/3 or 0
    assert abs(est.mean - exact) < 3 * est.stderr, (est.mean, est.stderr)


def test_discrete_radius_reduces_to_4_19_and_to_the_mean_area():
    sigma = 3088.2
    assert abs(discrete_equilibrium_radius(100, 1, KT, sigma) - equilibrium_radius(100, KT, sigma)) < 1e-12
    R = discrete_equilibrium_radius(0, 642, KT, sigma)
    assert abs(4 * np.pi * R**2 / membrane_mean_area(642, KT, sigma) - 1) < 1e-12
    assert abs(discrete_equilibrium_radius(100, 642, KT, sigma) - 272.2112) < 1e-3  # docs/theory.md


def test_stiff_membrane_samples_the_exact_mean_area_with_the_averaged_slip_noise():
    """Issue 11's statistic: bending 2 k_BT and shear κ_s = 1e5 at Δt = 1 ns, where the explicit
    step with the paper's independent noise overshoots (82.47 ± 3.89, docs/theory.md); the averaged
    noise (𝒩ⁿ + 𝒩ⁿ⁺¹)/2 samples the stiff slip modes at their Gibbs variance (docs/stability.md)."""
    est, exact = _example().mean_area(5e6, 1e5, dt=1.0, steps=20_000, slip_noise="averaged")
    assert est.stderr < 0.03 * exact
    assert abs(est.mean - exact) < 3 * est.stderr, (est.mean, est.stderr)


@pytest.mark.slow
def test_stiff_membrane_samples_the_exact_mean_area_with_the_implicit_step():
    """Issue 11's statistic: bending 2 k_BT and shear κ_s = 1e5 at Δt = 1 ns, where the explicit
    step overshoots (82.47 ± 3.89, docs/theory.md), with the implicit step's automatic 14 slip
    substeps (docs/implicit.md: 61.02 ± 0.97). About 3–4 minutes on two cores."""
    est, exact = _example().mean_area(5e6, 1e5, dt=1.0, steps=20_000, scheme="implicit")
    assert est.stderr < 0.03 * exact
    assert abs(est.mean - exact) < 3 * est.stderr, (est.mean, est.stderr)
