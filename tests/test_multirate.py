"""The multirate step (docs/multirate.md): its exact stationary law for a quadratic energy at a Δt
where the explicit step diverges, the fluid's temperature under it, the automatic number of slip
substeps, the config's checks, and resume bit for bit."""

import numpy as np
import pytest

from sibm.builder import build
from sibm.config import parse_config
from sibm.grid import in_K, unique_mode_mask
from sibm.integrator import SLIP_RATE_STEP, MultirateStepper
from sibm.stability import fastest_slip_rate
from sibm.statistics import mean_stderr

from test_implicit import K_STIFF, _dimer_records, _stiff_dimers, assert_resume_is_bit_for_bit


def test_quadratic_energy_has_its_exact_law_at_a_step_the_explicit_scheme_cannot_take():
    """Zero-rest-length springs (3.12), 2KΔt/γ = 17.7 at Δt = 1 ns: the slip substeps with the
    averaged noise keep ⟨|r|²⟩ = 3k_BT/K, and the fluid its temperature (4.5) and its modal
    temperatures (4.7). (The explicit step flies apart here: test_implicit.)"""
    sim, rec = _dimer_records(_stiff_dimers("multirate"), 4000)
    kT = sim.config.kT
    r2 = mean_stderr(rec["r2"][200:].mean(axis=1) * K_STIFF / (3 * kT))
    assert r2.stderr < 0.02, r2
    assert abs(r2.mean - 1.0) < 3 * r2.stderr, r2
    T = mean_stderr(rec["T"][200:])
    assert abs(T.mean - sim.config.fluid.T) < 3 * T.stderr, T
    unique = unique_mode_mask(sim.fluid.grid)
    for mask in (unique & in_K(sim.fluid.grid), unique & ~in_K(sim.fluid.grid)):
        estimates = [mean_stderr(series) for series in rec["Tk"][200:, mask].T]
        mean = np.mean([e.mean for e in estimates])
        stderr = np.sqrt(np.sum([e.stderr**2 for e in estimates])) / len(estimates)
        assert abs(mean - sim.config.fluid.T) < 3 * stderr, (mask.sum(), mean, stderr)


def test_automatic_slip_substeps_keep_the_fastest_slip_rate_step_at_one():
    """A dimer's relative coordinate relaxes by slip at exactly μ = 2K/γ: the automatic n is the
    smallest even one with (Δt/n) μ ≤ 1."""
    sim = build(_stiff_dimers("multirate"))
    mobility = float(sim.system.mobility[0])
    mu = fastest_slip_rate(sim.system, sim.X0)
    np.testing.assert_allclose(mu, 2 * K_STIFF * mobility, rtol=1e-6)
    n = sim.stepper.slip_substeps
    assert n % 2 == 0 and mu / n <= SLIP_RATE_STEP < mu / (n - 2), (mu, n)


def test_bad_multirate_settings_are_refused_by_name():
    with pytest.raises(ValueError, match="multirate.slip_substeps = 3"):
        parse_config({"time": {"scheme": "multirate"}, "multirate": {"slip_substeps": 3}})
    with pytest.raises(ValueError, match="time.slip_noise = 'averaged'"):
        parse_config({"time": {"scheme": "multirate", "slip_noise": "averaged"}})
    sim = build(_stiff_dimers("multirate"))
    with pytest.raises(ValueError, match="slip_substeps"):
        MultirateStepper.create(sim.fluid, sim.system, 1.0)  # neither a number nor X


def test_multirate_resume_is_bit_for_bit(tmp_path):
    """The averaged noise chains the last substep of step n to the first draw of step n + 1, which
    a resumed run draws again from the step's key."""
    assert_resume_is_bit_for_bit(tmp_path, "multirate")
