"""Issue 11's stability requirement on a reduced size (slow): a vesicle with Table 2's κ_s and σ,
κ_b = 20 k_BT and its (4.19) number of solutes at Δt = 1 ns, for isotropic and normal slip, runs
without the guard stopping it. The explicit step needs Δt ≲ 0.007 ns on such meshes.

- The multirate step (docs/multirate.md): 20 000 steps, as issue 11 asks.
- The implicit step (docs/implicit.md): 1000 steps. With isotropic slip it fails (strict xfail):
  the vesicle shrinks from 50 to 24 nm and blows up ("Known failure"); with normal slip it runs
  (R within 50.0–52.9 nm over the 1000 steps)."""

import pytest

from sibm.builder import build
from sibm.config import parse_config
from sibm.run import BlockRunner, DivergenceError
from sibm.units import BOLTZMANN, TEMPERATURE


LOST_PUSH = pytest.mark.xfail(strict=True, raises=DivergenceError, reason="with isotropic slip the implicit step "
                              "loses the entropic push on stiff vesicles (docs/implicit.md)")


@pytest.mark.slow
@pytest.mark.parametrize("scheme, slip, steps", [("multirate", "isotropic", 20_000), ("multirate", "normal", 20_000),
                                                 pytest.param("implicit", "isotropic", 1000, marks=LOST_PUSH),
                                                 ("implicit", "normal", 1000)])
def test_stiff_vesicle_runs_stably_at_one_nanosecond(scheme, slip, steps):
    config = parse_config({
        "grid": {"N": 32, "L": 250.0}, "time": {"dt": 1.0, "steps": steps, "scheme": scheme},
        "membrane": {"enabled": True, "subdivisions": 2, "radius": 50.0, "kappa_b": 20 * BOLTZMANN * TEMPERATURE,
                     "kappa_s": 2.5871e8, "gamma": 5e6, "slip": slip},
        "solutes": {"count": 25}, "confinement": {"kind": "membrane"}})
    sim = build(config)
    observe = (lambda st, s: {"iterations": s.solver.iterations}) if config.solves else (lambda st, s: {})
    runner = BlockRunner(sim.stepper, sim.key, observe, 50, sim.status, sim.messages, record_after=True)
    result = runner(sim.initial_state(), steps // 50)  # raises DivergenceError if a guard stops it
    assert int(result.state.step) == steps
    assert result.state.solver is None or int(result.state.solver.failures) == 0
