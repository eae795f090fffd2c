"""The vesicle model's choices (docs/theory.md): a permeability per unit area, the volume relaxation
time it gives, the crumpling estimate and the weakest crossing barrier that `sibm check` reports."""

import numpy as np
import pytest

from sibm import theory
from sibm.builder import build
from sibm.cli import main
from sibm.config import ConfigError, parse_config, to_toml
from sibm.kernel import phi
from sibm.mesh import face_areas, vertex_areas
from sibm.solutes import weakest_crossing_energy
from sibm.units import BENDING_MODULUS, BOLTZMANN, SURFACE_TENSION, TEMPERATURE

KT = BOLTZMANN * TEMPERATURE
VESICLE = {"grid": {"N": 16, "L": 125.0}, "time": {"steps": 20},
           "membrane": {"enabled": True, "subdivisions": 2, "radius": 30.0},
           "solutes": {"count": 6}, "confinement": {"kind": "membrane"}}


def _with(**membrane):
    data = {k: dict(v) for k, v in VESICLE.items()}
    data["membrane"].update(membrane)
    return data


def test_permeability_gives_drag_proportional_to_vertex_area():
    P = 2e-5
    sim = build(parse_config(_with(permeability=P)))
    n_v = sim.system.n_membrane
    areas = np.asarray(vertex_areas(sim.X0[:n_v], sim.system.mesh))
    np.testing.assert_allclose(np.asarray(sim.system.mobility[:n_v]), P / areas, rtol=1e-12)
    assert np.ptp(areas) > 0.05 * areas.mean()  # the icosphere's vertex areas differ: the test can tell
    # the resolved config keeps the choice: no γ written, the permeability is
    text = to_toml(sim.config)
    assert "# gamma = (not set)" in text and f"permeability = {P!r}" in text
    assert "gamma = 5000000.0" in to_toml(parse_config(VESICLE))  # the default γ, written out


def test_gamma_and_permeability_together_are_refused():
    with pytest.raises(ConfigError, match="membrane.gamma = 1e\\+06 and membrane.permeability = 1e-05: give one"):
        parse_config(_with(gamma=1e6, permeability=1e-5))


def test_volume_relaxation_time_matches_the_linearized_swelling():
    """dV/dt = 4πR²P(N k_BT/V − 2σ/R) started 0.1% off the balance relaxes as exp(−t/τ_V); the
    nonlinear correction is ≈ 0.32 × the initial deviation (3.2e-3 at 1%, 3.2e-4 at 0.1%), so 1e-3."""
    n, sigma, P = 100, SURFACE_TENSION, 3e-5
    R_eq = float(theory.equilibrium_radius(n, KT, sigma))
    V_eq = 4 * np.pi / 3 * R_eq**3
    tau = float(theory.volume_relaxation_time(R_eq, sigma, P))
    V, dt, t_end = 1.001 * V_eq, tau / 2000, tau
    for _ in range(int(t_end / dt)):  # fourth-order Runge–Kutta
        def rate(v):
            R = (v / (4 * np.pi / 3)) ** (1 / 3)
            return 4 * np.pi * R**2 * P * (n * KT / v - 2 * sigma / R)
        k1 = rate(V); k2 = rate(V + dt * k1 / 2); k3 = rate(V + dt * k2 / 2); k4 = rate(V + dt * k3)  # noqa: E702
        V += dt * (k1 + 2 * k2 + 2 * k3 + k4) / 6
    assert (V - V_eq) / (0.001 * V_eq) == pytest.approx(np.exp(-1.0), rel=1e-3)


def test_excess_area_estimate_limits():
    """ΔA/A ≈ (1/8π) Σ_{l=2}^{l_max} 2l k_BT/(κ_b l² + σR²), l_max = ⌊√N_v⌋ = 25 at 642 vertices:
    without tension (k_BT/4πκ_b) Σ 1/l, without bending (k_BT/4πσR²) Σ l; with both it lies below each."""
    l = np.arange(2, 26)
    bending_only = theory.excess_area_estimate(642, 100.0, KT, 20 * KT, 0.0)
    tension_only = theory.excess_area_estimate(642, 100.0, KT, 0.0, SURFACE_TENSION)
    assert bending_only == pytest.approx(np.sum(1.0 / l) / (4 * np.pi * 20), rel=1e-12)
    assert tension_only == pytest.approx(KT * np.sum(l) / (4 * np.pi * SURFACE_TENSION * 100.0**2), rel=1e-12)
    both = theory.excess_area_estimate(642, 100.0, KT, 20 * KT, SURFACE_TENSION)
    assert both < min(bending_only, tension_only)
    # Table 2's κ_b crumples the membrane (the warning threshold is 0.1), 20 k_BT does not
    assert theory.excess_area_estimate(642, 100.0, KT, BENDING_MODULUS, SURFACE_TENSION) > 1.0 > 0.1 > both


def test_weakest_crossing_is_the_sum_over_vertices_at_the_largest_triangle():
    sim = build(parse_config(VESICLE))
    n_v, c, L = sim.system.n_membrane, sim.config.c, sim.config.grid.L
    X, mesh = sim.X0[:n_v], sim.system.mesh
    strength = float(sim.system.term("interaction").params["strength"])
    face = mesh.faces[np.argmax(np.asarray(face_areas(X, mesh)))]
    d = np.linalg.norm(X[face].mean(axis=0) - X, axis=1)
    expected = strength * np.sum(np.asarray(phi(d / c)) / c)
    assert weakest_crossing_energy(X, mesh, strength, c, L) == pytest.approx(expected, rel=1e-12)


def test_check_refuses_a_barrier_too_low_to_hold_the_solutes_over_the_run(capsys):
    """With a 1 k_BT barrier the weakest crossing (≈ 1.6 k_BT at the start, less at the expected
    equilibrium) is below ln(N_p × attempts) = ln 6 = 1.8 k_BT (20 ns is less than one attempt,
    c²/D = 206 ns): refused (exit 3); with the default 15 k_BT it holds."""
    from pathlib import Path

    tiny = Path(__file__).resolve().parents[1] / "examples" / "tiny.toml"
    sets = ["grid.N=16", "grid.L=125.0", "time.steps=20", "membrane.enabled=true", "membrane.radius=30.0", "membrane.subdivisions=1",
            "solutes.count=6", "confinement.kind=membrane", "membrane.kappa_s=2.5871e6", "membrane.gamma=5e8"]
    args = ["check", str(tiny), "--probe-steps", "0", *[f"--set={s}" for s in sets]]
    assert main(args + ["--set=solutes.barrier_kT=1.0"]) == 3
    assert "TOO LOW" in capsys.readouterr().out
    assert main(args) == 0
    assert "enough" in capsys.readouterr().out


def test_check_judges_the_barrier_at_the_swollen_equilibrium_too(capsys):
    """42 vertices at R = 35 nm hold 12 solutes on the initial mesh (13.8 k_BT > ln(12 × 97) = 7.1:
    97 attempts c²/D = 206 ns apart in 20 µs), but (4.19) with the soft wall's offset 2c puts the
    vesicle at 43.3 nm, where the barrier
    through the largest triangle is below 1 k_BT (a Monte Carlo run of this config lost a solute
    within 40 moves): refused."""
    from sibm.cli import _check_vesicle

    data = {"grid": {"N": 16, "L": 125.0}, "time": {"steps": 20000},
            "membrane": {"enabled": True, "subdivisions": 1, "radius": 35.0, "kappa_b": 5e6, "kappa_s": 1e5,
                         "gamma": 1e6},
            "solutes": {"count": 12}, "confinement": {"kind": "membrane"}}
    assert not _check_vesicle(build(parse_config(data)))
    out = capsys.readouterr().out
    assert "costs 13.8 k_BT on the initial mesh" in out and "expected equilibrium R ≈ 43.32 nm" in out
    assert "TOO LOW" in out and "(97.1 per solute), i.e. barrier > 7.06 k_BT" in out
    data["membrane"]["subdivisions"] = 2  # 162 vertices: 27 and 17 k_BT, enough
    assert _check_vesicle(build(parse_config(data)))
    assert "enough" in capsys.readouterr().out
