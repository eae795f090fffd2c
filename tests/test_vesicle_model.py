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


@pytest.mark.parametrize("drag", [{"permeability": 2e-5}, {"gamma": 1e6}])
def test_effective_permeability_is_the_slip_per_pressure_of_the_scaled_vesicle(drag):
    """The mesh scaled from R₀ = 30 to R = 39 nm under a pressure p: vertex k slips at p A_k γ_k⁻¹ and
    sweeps A_k times that, so the volume flux per area and pressure is Σ A_k² γ_k⁻¹ / Σ A_k: P (R/R₀)²
    with γ_k fixed on the initial mesh, exactly; with a uniform γ, 4πR²/(N_v γ) up to the icosphere's
    polyhedral area and the spread of its vertex areas (measured here: under 2 %)."""
    sim = build(parse_config(_with(**drag)))
    n_v, mesh = sim.system.n_membrane, sim.system.mesh
    areas = np.asarray(vertex_areas(1.3 * sim.X0[:n_v], mesh))
    flux = np.sum(areas**2 * np.asarray(sim.system.mobility[:n_v])) / areas.sum()
    expected = sim.config.membrane.effective_permeability(n_v, 39.0)
    if "permeability" in drag:
        assert flux == pytest.approx(expected, rel=1e-12) and expected == pytest.approx(2e-5 * 1.3**2, rel=1e-12)
    else:
        mesh_factor = (np.sum(areas**2) / areas.sum()) / (4 * np.pi * 39.0**2 / n_v)
        assert flux == pytest.approx(expected * mesh_factor, rel=1e-12) and abs(mesh_factor - 1) < 0.02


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


def _slowest_linear_decay_time(R, sigma, P, D, d, cells):
    """The linearized radial problem of `theory.osmotic_relaxation_time` by finite volumes: the
    solute density's perturbation in `cells` shells of the ball ρ = R − d, the wall's δ, the wall
    value extrapolated linearly; 1/(smallest nonzero decay rate) of the (cells + 1)² system."""
    rho = R - d
    kT_n = 2 * sigma * R / rho**2  # k_BT n_eq at the balance
    faces = np.linspace(0, rho, cells + 1)
    centers, shells = 0.5 * (faces[1:] + faces[:-1]), (faces[1:] ** 3 - faces[:-1] ** 3) / 3
    A = np.zeros((cells + 1, cells + 1))
    for i in range(cells - 1):  # diffusive flux r² D ∂m/∂r through the inner faces
        g = faces[i + 1] ** 2 * D / (centers[i + 1] - centers[i])
        A[i, i] -= g / shells[i]
        A[i, i + 1] += g / shells[i]
        A[i + 1, i + 1] -= g / shells[i + 1]
        A[i + 1, i] += g / shells[i + 1]
    wall = np.zeros(cells + 1)
    e = (rho - centers[-1]) / (centers[-1] - centers[-2])
    wall[cells - 1], wall[cells - 2] = 1 + e, -e
    slip = P / R**2 * rho**2 * wall  # δ̇ = (P/R²)(k_BT ρ² m(ρ) + (4σR/ρ − 2σ) δ), with m in units of k_BT
    slip[cells] += P / R**2 * (4 * sigma * R / rho - 2 * sigma)
    A[cells] = slip
    A[cells - 1] -= rho**2 * kT_n * slip / shells[-1]  # the edge's flux D ∂m/∂r = −n_eq δ̇
    rates = np.sort(-np.linalg.eigvals(A).real)
    return 1 / rates[1]  # the slowest after the neutral mode (a change of N_p: a new balance)


@pytest.mark.parametrize("offset", [0.0, 15.0])
def test_osmotic_relaxation_time_is_the_slowest_mode_of_the_radial_problem(offset):
    """Against a finite-volume solution of the same linear problem (400 shells: agrees to 1e-5),
    and its limits: fast diffusion gives R²/(2σP(1 + R/ρ)) (τ_V at d = 0); a free wall at d = 0 the
    diffusive R²/(x*² D), tan x* = x*/(1 − x*²)."""
    R, sigma, P, D = 42.94, 8 * SURFACE_TENSION, 1.4e-4, 0.321  # the reduced N_p = 96 vesicle
    tau = theory.osmotic_relaxation_time(R, sigma, P, D, offset)
    assert tau == pytest.approx(_slowest_linear_decay_time(R, sigma, P, D, offset, 400), rel=1e-4)
    assert tau > 3 * theory.volume_relaxation_time(R, sigma, P)  # diffusion-limited here
    rho = R - offset
    assert theory.osmotic_relaxation_time(R, sigma, P, 1e12, offset) == pytest.approx(
        R**2 / (2 * sigma * P * (1 + R / rho)), rel=1e-6)
    from scipy.optimize import brentq

    x = brentq(lambda x: np.tan(x) - x / (1 - x**2), 2.0, 3.0, xtol=1e-15)
    assert x == pytest.approx(2.7437, abs=1e-4)
    assert theory.osmotic_relaxation_time(R, sigma, 1e12, D) == pytest.approx(R**2 / (x**2 * D), rel=1e-6)
    for P_far, D_far in ((1e-7, 100.0), (10.0, 1e-3)):  # far into either limit, still the slowest mode
        assert theory.osmotic_relaxation_time(R, sigma, P_far, D_far, offset) == pytest.approx(
            _slowest_linear_decay_time(R, sigma, P_far, D_far, offset, 400), rel=1e-4)


def test_stokes_diffusivity_is_k_BT_times_the_solutes_slip_mobility():
    sim = build(parse_config(_with()))
    mobility = np.asarray(sim.system.mobility[sim.system.n_membrane:])
    D = theory.stokes_diffusivity(KT, sim.config.fluid.mu, sim.config.solutes.stokes_radius)
    np.testing.assert_allclose(KT * mobility, D, rtol=1e-12)
    assert D == pytest.approx(0.2964, rel=1e-3)  # Table 2's μ, a = 1 nm, 311.16 K: nm² ns⁻¹


def test_vesicle_relaxation_times_of_a_config():
    """Both times at R from the config's own P(R), D and the wall offset 2c; none with diffusion
    when R ≤ 2c (no ball left to the solutes)."""
    config = parse_config(_with(permeability=2e-5))
    R, n_v, c = 39.0, 162, config.c
    P = 2e-5 * (R / 30.0) ** 2
    D = theory.stokes_diffusivity(KT, config.fluid.mu, config.solutes.stokes_radius)
    tau_V, tau_D = theory.vesicle_relaxation_times(config, n_v, R)
    assert tau_V == pytest.approx(R**2 / (4 * config.membrane.sigma * P), rel=1e-12)
    assert tau_D == pytest.approx(theory.osmotic_relaxation_time(R, config.membrane.sigma, P, D, 2 * c), rel=1e-12)
    assert theory.vesicle_relaxation_times(config, n_v, 1.9 * c)[1] is None
