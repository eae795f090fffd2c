"""Issue 11's stability requirement on a reduced size (slow): a vesicle with Table 2's κ_s and σ,
κ_b = 20 k_BT and its (4.19) number of solutes, at Δt = 1 ns with the implicit step, for isotropic
and normal slip, runs without the guard stopping it. The explicit step needs Δt ≲ 0.007 ns on such
meshes. With isotropic slip it fails today (strict xfail): the vesicle shrinks from 50 to 24 nm and
blows up (docs/implicit.md, "Known failure"); when a fix makes it pass, the xfail must go. With
normal slip it runs (R within 50.0–52.9 nm over the 1000 steps, docs/implicit.md)."""

import pytest

from sibm.builder import build
from sibm.config import parse_config
from sibm.run import BlockRunner, DivergenceError
from sibm.units import BOLTZMANN, TEMPERATURE


LOST_PUSH = pytest.mark.xfail(strict=True, raises=DivergenceError, reason="with isotropic slip the implicit step "
                              "loses the entropic push on stiff vesicles (docs/implicit.md)")


@pytest.mark.slow
@pytest.mark.parametrize("slip", [pytest.param("isotropic", marks=LOST_PUSH), "normal"])
def test_stiff_vesicle_runs_stably_at_one_nanosecond(slip):
    steps = 1000
    config = parse_config({
        "grid": {"N": 32, "L": 250.0}, "time": {"dt": 1.0, "steps": steps, "scheme": "implicit"},
        "membrane": {"enabled": True, "subdivisions": 2, "radius": 50.0, "kappa_b": 20 * BOLTZMANN * TEMPERATURE,
                     "kappa_s": 2.5871e8, "gamma": 5e6, "slip": slip},
        "solutes": {"count": 25}, "confinement": {"kind": "membrane"}})
    sim = build(config)
    runner = BlockRunner(sim.stepper, sim.key, lambda st, s: {"iterations": s.solver.iterations}, 50,
                         sim.status, sim.messages, record_after=True)
    result = runner(sim.initial_state(), steps // 50)  # raises DivergenceError if a guard stops it
    assert int(result.state.step) == steps
    assert int(result.state.solver.failures) == 0
