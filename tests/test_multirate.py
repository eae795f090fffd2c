"""The multirate step (docs/multirate.md): its exact stationary law for a quadratic energy at a Δt
where the explicit step diverges, the fluid's temperature under it, the automatic number of slip
substeps, the config's checks, and resume bit for bit."""

import importlib.util
import math
from dataclasses import replace
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from sibm.builder import build
from sibm.cli import EXIT_UNSTABLE, main
from sibm.config import ConfigError, load_config, parse_config
from sibm.coupling import make_stencil
from sibm.grid import in_K, unique_mode_mask
from sibm.integrator import SLIP_RATE_STEP, MultirateStepper, advance, metropolis_slip_substeps
from sibm.mesh import vertex_normals
from sibm import metropolis
from sibm.metropolis import predicted_acceptance, predicted_slip_acceptance, substeps_for_acceptance
from sibm.run import DivergenceError
from sibm.solutes import neighbour_lists_hold
from sibm.stability import _class_cube_samples, class_cubed_traces, fastest_slip_rate
from sibm.statistics import mean_stderr

from test_cli import TINY
from test_implicit import K_STIFF, _dimer_records, _stiff_dimers, assert_resume_is_bit_for_bit


def _example(name: str):
    """The module examples/``name``.py."""
    path = Path(__file__).resolve().parents[1] / "examples" / f"{name}.py"
    spec = importlib.util.spec_from_file_location(name, path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _linear_model():
    return _example("multirate_linear")


def test_in_the_linear_case_the_fluid_solve_needs_the_force_where_it_linearizes():
    """The step's algebra on ½xᵀHx (examples/multirate_linear.py, exact stationary covariance):
    each part alone keeps k_BT H⁻¹ (slip substeps with averaged noise; the θ = ½ fluid solve), and
    so does the whole step with the midpoint force F(X_{n/2}) at every Δt, also where one
    direction has no slip; the substeps' mean force F̄ biases that direction's variance by 7 %."""
    lin = _linear_model()
    for normal in (False, True):
        H, S, M = lin.model(normal)
        for dt in (0.01, 0.1, 1.0):
            n = lin.substeps(H, S, dt)
            if not normal:
                assert lin.gibbs_error(H, S, 0 * M, dt, n) < 1e-9  # the slip substeps alone
            assert lin.gibbs_error(H, 0 * S, M, dt, 2) < 1e-9  # the fluid solve alone
            assert lin.gibbs_error(H, S, M, dt, n, force="midpoint") < 2e-4
    H, S, M = lin.model(normal=True)
    assert lin.gibbs_error(H, S, M, 1.0, lin.substeps(H, S, 1.0), force="mean") > 0.07


@pytest.mark.parametrize("slip_metropolis", [False, True], ids=["averaged", "metropolis"])
def test_quadratic_energy_has_its_exact_law_at_a_step_the_explicit_scheme_cannot_take(slip_metropolis):
    """Zero-rest-length springs (3.12), 2KΔt/γ = 22.9 at Δt = 1 ns: the slip substeps with the
    averaged noise, and the Metropolis-adjusted ones (:mod:`sibm.metropolis`), keep ⟨|r|²⟩ =
    3k_BT/K, and the fluid its temperature (4.5) and its modal temperatures (4.7). (The explicit
    step flies apart here: test_implicit.)"""
    data = _stiff_dimers("multirate").model_dump()
    data["multirate"]["slip_metropolis"] = slip_metropolis
    data["multirate"]["slip_substeps"] = 24  # the unadjusted rule's; acceptance 0.48 with Metropolis
    sim, rec = _dimer_records(parse_config(data), 4000)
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
    step = SLIP_RATE_STEP["isotropic"]
    assert n % 2 == 0 and mu / n <= step < mu / (n - 2), (mu, n)


def test_bad_multirate_settings_are_refused_by_name():
    with pytest.raises(ValueError, match="multirate.slip_substeps = 3"):
        parse_config({"time": {"scheme": "multirate"}, "multirate": {"slip_substeps": 3}})
    with pytest.raises(ValueError, match="time.slip_noise = 'averaged'"):
        parse_config({"time": {"scheme": "multirate", "slip_noise": "averaged"}})
    with pytest.raises(ValueError, match="multirate.fluid_corrections = 2: corrects the fluid solve"):
        parse_config({"time": {"scheme": "multirate"}, "multirate": {"fluid_corrections": 2, "fluid_solve": False}})
    with pytest.raises(ValueError, match="multirate.slip_metropolis = true: .* needs fluid.thermal = true"):
        parse_config({"time": {"scheme": "multirate"}, "multirate": {"slip_metropolis": True},
                      "fluid": {"thermal": False}})
    with pytest.raises(ValueError, match="multirate.slip_test = 'point': .* needs multirate.slip_metropolis and a membrane"):
        parse_config({"time": {"scheme": "multirate"}, "multirate": {"slip_test": "point"}})
    with pytest.raises(ValueError, match="multirate.slip_test"):
        parse_config({"time": {"scheme": "multirate"}, "multirate": {"slip_test": "vertex"}})
    sim = build(_stiff_dimers("multirate"))
    with pytest.raises(ValueError, match="slip_substeps"):
        MultirateStepper.create(sim.fluid, sim.system, 1.0)  # neither a number nor X
    with pytest.raises(ValueError, match="slip_metropolis: .* needs thermal fluctuations"):
        MultirateStepper.create(replace(sim.fluid, thermal=False), sim.system, 1.0, 4, slip_metropolis=True)
    # the Metropolis rule scales as n ∝ μ: 132 substeps at K_STIFF, 1.3e6 at 1e4 K_STIFF
    data = _stiff_dimers("multirate").model_dump()
    data["multirate"]["slip_metropolis"] = True
    data["solutes"]["spring_k"] = 1e4 * K_STIFF
    with pytest.raises(ConfigError, match="the Metropolis rule needs more than 100000 substeps .* lower time.dt"):
        build(parse_config(data))


@pytest.mark.parametrize("fluid_solve", [False, True])
def test_multirate_resume_is_bit_for_bit(tmp_path, fluid_solve):
    """The averaged noise chains the last substep of step n to the first draw of step n + 1, which
    a resumed run draws again from the step's key; with the fluid solve, its statistics too."""
    assert_resume_is_bit_for_bit(tmp_path, "multirate", f"multirate.fluid_solve={str(fluid_solve).lower()}")


@pytest.mark.parametrize("slip_test", ["class", "point"])
def test_multirate_resume_with_metropolis_adjusted_slip_is_bit_for_bit(tmp_path, slip_test):
    """Each substep's class (or point) moves draw from the step's key: a resumed run draws them again."""
    membrane = ["membrane.enabled=true", "membrane.subdivisions=1", "membrane.radius=28", "confinement.kind=membrane",
                "grid.N=12", "grid.L=93.75"]
    assert_resume_is_bit_for_bit(tmp_path, "multirate", "multirate.slip_metropolis=true", f"multirate.slip_test={slip_test}",
                                 *(membrane if slip_test == "point" else []))


def test_slip_draws_are_distinct_within_a_step_and_chained_across_steps():
    """The keys of 𝒩_0 … 𝒩_n of step s: n + 1 distinct keys, the last being the first of step s + 1."""
    st = build(_stiff_dimers("multirate")).stepper
    key = jax.random.key(7)
    data = [np.asarray(jax.random.key_data(st.draw_keys(jax.random.fold_in(key, s), jax.random.fold_in(key, s + 1))))
            for s in (3, 4)]
    n = st.slip_substeps
    assert data[0].shape[0] == n + 1 and len({row.tobytes() for row in data[0]}) == n + 1
    np.testing.assert_array_equal(data[0][-1], data[1][0])
    assert not {row.tobytes() for row in data[0][:-1]} & {row.tobytes() for row in data[1]}


def test_a_failed_fluid_solve_stops_the_run_naming_both_settings():
    config = load_config(TINY, ["time.scheme=multirate", "multirate.fluid_solve=true", "solutes.dimers=true",
                                "solutes.count=4", f"solutes.spring_k={K_STIFF}", "implicit.tolerance=1e-12",
                                "implicit.max_iterations=1"])
    assert config.solves
    with pytest.raises(DivergenceError) as error:
        _dimer_records(config, 10)
    message = str(error.value)
    assert "implicit.tolerance = 1e-12" in message and "implicit.max_iterations = 1 " in message
    assert int(error.value.last_good.step) == 0


def test_check_reports_the_substeps_rate_and_refuses_too_few_substeps(capsys):
    stiff = ["--set", "time.scheme=multirate", "--set", "solutes.dimers=true", "--set", "solutes.count=4",
             "--set", f"solutes.spring_k={K_STIFF}", "--probe-steps", "5"]
    assert main(["check", str(TINY), *stiff]) == 0
    out = capsys.readouterr().out
    assert "multirate: the explicit fluid over dt = 1 ns and 24 slip substeps" in out, out
    assert out.count("multirate: slip substep dt mu = ") == 2 and "UNSTABLE" not in out, out
    # 2 substeps: δt μ = 11.5, beyond the explicit substeps' limit 2
    assert main(["check", str(TINY), *stiff, "--set", "multirate.slip_substeps=2"]) == EXIT_UNSTABLE
    assert "UNSTABLE: at or above 2 (raise multirate.slip_substeps)" in capsys.readouterr().out
    # Metropolis-adjusted: the acceptance predicted and over the probe; the automatic 84 substeps
    # aim at 0.9; 0.48 at 24 (δt μ = 0.96, six stiff coordinates in one test), none at 2, where
    # the proposals overshoot: the step does not diverge, but the slip stands still, and the check fails
    metropolis = [*stiff, "--set", "multirate.slip_metropolis=true"]
    assert main(["check", str(TINY), *metropolis]) == 0
    out = capsys.readouterr().out
    assert "and 84 slip substeps" in out and "over 1 class: acceptance 0.902 predicted at the start" in out, out
    assert "multirate: Metropolis-adjusted slip substeps: acceptance " in out and "LOW" not in out, out
    assert "needs about" not in out, out  # the rule chose them
    assert main(["check", str(TINY), *metropolis, "--set", "multirate.slip_substeps=24"]) == 0
    out = capsys.readouterr().out
    assert ": LOW, below 0.5: rejected classes stand still" in out, out
    suggested = int(out.split("acceptance 0.9 needs about ")[1].split()[0])
    assert suggested % 2 == 0 and 24 < suggested < 200, out  # 74 from 0.50 (0.887 measured at 76 over 20 steps)
    assert main(["check", str(TINY), *metropolis, "--set", "multirate.slip_substeps=2"]) == EXIT_UNSTABLE
    out = capsys.readouterr().out
    assert "proposals overshoot and are rejected" in out and ": FROZEN, below 0.05" in out, out


def test_the_dt_cubed_law_of_the_acceptance_has_its_exact_values_and_inverse():
    """2Φ(−σ/2) with σ ∝ (substeps)^{-3/2}: σ = 2 gives 2Φ(−1) = 0.317311, and 4× the substeps
    σ = 1/4, 2Φ(−1/8) = 0.9005236 (math.erfc); the inverse is the fewest substeps that reach the target."""
    a = 0.31731050786291415  # 2Φ(−1)
    assert predicted_acceptance(10, a, 10) == pytest.approx(a, rel=1e-12)
    assert predicted_acceptance(10, a, 40) == pytest.approx(0.9005235503397742, rel=1e-10)
    assert predicted_acceptance(40, 0.9005235503397742, 10) == pytest.approx(a, rel=1e-10)
    assert substeps_for_acceptance(10, a, 0.9005235503397742) == 40
    for n0, a0, target in [(20, 0.40, 0.9), (24, 0.48, 0.9), (74, 0.91, 0.5), (5, 0.999, 0.9)]:
        n = substeps_for_acceptance(n0, a0, target)
        assert predicted_acceptance(n0, a0, n) >= target
        assert n == 1 or predicted_acceptance(n0, a0, n - 1) < target
    assert substeps_for_acceptance(20, 0.40, 0.9) == 72  # 0.906 predicted at 74, 0.91 measured (docs/multirate.md)
    for bad in (0.0, 1.0, 1.2):
        with pytest.raises(ValueError, match="holds only for 0 < acceptance < 1"):
            substeps_for_acceptance(20, bad, 0.9)
        with pytest.raises(ValueError, match="target acceptance"):
            substeps_for_acceptance(20, 0.5, bad)


def _rough_twelve_vertex_membrane(slip):
    """(sim, X, H, Υ⁻¹): a 12-vertex membrane with Table 2's κ_s roughened by 0.5 nm, its dense
    Hessian and slip mobility, Υ⁻¹ = (1/γ) n nᵀ per vertex for normal slip (the normals at X)."""
    config = parse_config({"grid": {"N": 8, "L": 100.0}, "time": {"scheme": "multirate", "steps": 10},
                           "membrane": {"enabled": True, "subdivisions": 0, "radius": 20.0, "kappa_s": 2.6e8,
                                        "kappa_b": 5e7, "slip": slip, "gamma": 5e6},
                           "multirate": {"slip_substeps": 2}})
    sim = build(config)
    X = jnp.asarray(sim.X0 + 0.5 * np.random.default_rng(1).normal(size=sim.X0.shape))
    hessian = np.asarray(jax.hessian(lambda Y: sim.system.energy(Y))(X)).reshape(X.size, X.size)
    blocks = np.eye(3)[None] if slip == "isotropic" else None
    if blocks is None:
        normals = np.asarray(vertex_normals(X, sim.system.mesh))
        blocks = normals[:, :, None] * normals[:, None, :]
    mobility = np.zeros((X.size, X.size))
    for k, m in enumerate(np.asarray(sim.system.mobility)):
        mobility[3 * k:3 * k + 3, 3 * k:3 * k + 3] = m * blocks[min(k, len(blocks) - 1)]
    return sim, X, hessian, mobility


@pytest.mark.parametrize("slip", ["isotropic", "normal"])
def test_class_cubed_traces_are_those_of_the_dense_class_blocks(slip):
    """tr(A_c³), A_c = P_c B H B P_c with B = (Υ⁻¹)^½ (a projection times 1/√γ), against the
    dense blocks of the rough 12-vertex membrane: exact on the dense path, and Hutchinson's
    estimate within 4 of its standard errors."""
    sim, X, hessian, mobility = _rough_twelve_vertex_membrane(slip)
    m = float(sim.system.mobility[0])
    assert np.all(np.asarray(sim.system.mobility) == m)
    root = mobility / np.sqrt(m)  # B = √m P for the projections P = I or n nᵀ
    masks = metropolis.slip_classes(sim.system)
    assert len(masks) == 4 and np.all(masks.sum(axis=0) == 1)
    exact = []
    for mask in masks:
        P = np.diag(np.repeat(mask, 3))
        A = P @ root @ hessian @ root @ P
        exact.append(np.trace(A @ A @ A))
    np.testing.assert_allclose(root @ root, mobility, rtol=1e-12, atol=1e-20)
    np.testing.assert_allclose(class_cubed_traces(sim.system, X, masks), exact, rtol=1e-8)
    z = jax.random.rademacher(jax.random.key(5), (len(masks), 4000, X.size), jnp.float64)
    samples = np.asarray(_class_cube_samples(sim.system, X, 0.0, jnp.asarray(masks), z))
    se = samples.std(axis=1, ddof=1) / np.sqrt(samples.shape[1])
    assert np.all(np.abs(samples.mean(axis=1) - exact) < 4 * se), (samples.mean(axis=1), exact, se)
    estimate = class_cubed_traces(sim.system, X, masks, probes=4000, dense_below=0)
    assert np.all(np.abs(estimate - exact) < 4 * se), (estimate, exact, se)


def test_the_metropolis_substep_rule_reaches_its_predicted_acceptance_on_stiff_dimers():
    """Eight zero-rest-length dimers, one class of 24 stiff coordinates of slip rate μ = 2K/γ:
    tr(A³) = 24 μ³; the automatic n is the smallest even one predicted at 0.9 or above, and the
    slip substeps alone, from equilibrium, accept that fraction within 3 standard errors."""
    data = _stiff_dimers("multirate").model_dump()
    data["multirate"]["slip_metropolis"] = True
    sim = build(parse_config(data))
    system, n, classes = sim.system.with_neighbour_lists(sim.X0), sim.stepper.slip_substeps, sim.stepper.slip_classes
    mu = 2 * K_STIFF * float(sim.system.mobility[0])
    traces = class_cubed_traces(system, sim.X0, classes)
    np.testing.assert_allclose(traces, [24 * mu**3], rtol=1e-8)
    predicted = predicted_slip_acceptance(traces, 1.0 / n)
    assert n % 2 == 0 and predicted >= metropolis.TARGET_ACCEPTANCE > predicted_slip_acceptance(traces, 1.0 / (n - 2))
    move = jax.jit(lambda X, keys: metropolis.substeps(system, sim.config.kT, 1.0 / n, X, keys, classes, 0.0))
    X, key, accepted = jnp.asarray(sim.X0), jax.random.key(3), []
    for block in range(41):  # the first, 500 substeps of 3.8 ns, relaxes the dimers (1/μ = 0.04 ns)
        key, draw = jax.random.split(key)
        X, _, count = move(X, jax.random.split(draw, 500))
        accepted += [int(count) / 500] if block else []
    measured = mean_stderr(np.array(accepted))
    assert abs(measured.mean - predicted) < 3 * measured.stderr, (measured, predicted)  # 0.8995 ± 0.0025 vs 0.9003


def test_the_acceptance_predicted_from_class_traces_has_its_exact_value():
    """σ_c² = ½ δt³ tr(A_c³) and the mean of 2Φ(−σ_c/2) over the classes."""
    traces, dt = [2.0 / 0.1**3, 0.5 / 0.1**3], 0.1  # σ = 1 and 1/2
    exact = 0.5 * (math.erfc(0.5 / math.sqrt(2)) + math.erfc(0.25 / math.sqrt(2)))
    assert predicted_slip_acceptance(traces, dt) == pytest.approx(exact, rel=1e-12)
    assert predicted_slip_acceptance([0.0], dt) == 1.0  # no force: every proposal is exact
    with pytest.raises(ValueError, match="needs them non-negative"):
        predicted_slip_acceptance([1.0, -1.0], dt)


@pytest.mark.parametrize("slip", ["isotropic", "normal"])
def test_fastest_slip_rate_is_the_largest_eigenvalue_of_the_slip_mobility_times_the_hessian(slip):
    """Against the dense Υ⁻¹H on a rough 12-vertex membrane with Table 2's κ_s, Υ⁻¹ = (1/γ) n nᵀ
    per vertex for normal slip (the normals at the rough positions); ARPACK as for a real vesicle."""
    sim, X, hessian, mobility = _rough_twelve_vertex_membrane(slip)
    exact = np.abs(np.linalg.eigvals(mobility @ hessian)).max()
    np.testing.assert_allclose(fastest_slip_rate(sim.system, X, tolerance=1e-10, dense_below=0), exact, rtol=1e-6)
    np.testing.assert_allclose(fastest_slip_rate(sim.system, X), exact, rtol=1e-8)  # dense


@pytest.mark.parametrize("radius, subgrid", [(6.0, True), (40.0, False)])
def test_normal_slip_on_a_mesh_finer_than_the_kernel_takes_the_isotropic_substep_rule(radius, subgrid, tmp_path, capsys):
    """A 42-vertex membrane (mean edge 0.66 R) with c = 12.5 nm: at R = 6 nm its edge is below c and
    the automatic n of normal slip is the isotropic one, and `sibm check` says so (and that 2
    substeps are fewer); at R = 40 nm it is the normal rule's, from the normal slip's own rate
    (docs/multirate.md)."""
    from sibm.config import to_toml
    from sibm.integrator import multirate_slip_substeps, mesh_finer_than_kernel

    def data(slip):
        return {"grid": {"N": 16, "L": 200.0}, "time": {"scheme": "multirate", "steps": 10},
                "membrane": {"enabled": True, "subdivisions": 1, "radius": radius, "kappa_s": 2.6e8,
                             "kappa_b": 5e7, "slip": slip, "gamma": 5e6},
                "multirate": {"slip_substeps": 2, "slip_metropolis": False}}  # the unadjusted substeps' rule

    def system(slip):
        return build(parse_config(data(slip)))

    normal, isotropic = system("normal"), system("isotropic")
    c, X = normal.fluid.kernel_width, normal.X0
    assert mesh_finer_than_kernel(normal.system, X, c) is subgrid
    n_normal = multirate_slip_substeps(normal.system, X, 1.0, c)
    n_isotropic = multirate_slip_substeps(isotropic.system, X, 1.0, c)
    config = tmp_path / "normal.toml"
    config.write_text(to_toml(parse_config(data("normal"))))
    main(["check", str(config), "--probe-steps", "0"])
    out = capsys.readouterr().out
    assert ("mesh finer than the kernel" in out) is subgrid
    if subgrid:
        assert n_normal == n_isotropic
        assert f"multirate.slip_substeps = 2 is set; the rule gives {n_normal}: FEWER" in out, out
    else:
        mu = fastest_slip_rate(normal.system, X)
        assert n_normal > 2 and n_normal % 2 == 0 and mu / n_normal <= SLIP_RATE_STEP["normal"] < mu / (n_normal - 2)
        assert n_normal < n_isotropic


@pytest.mark.parametrize("radius, subgrid", [(6.0, True), (40.0, False)])
@pytest.mark.parametrize("slip", ["isotropic", "normal"])
def test_metropolis_adjusted_substeps_are_the_default_for_normal_slip_on_a_mesh_finer_than_the_kernel(
        radius, subgrid, slip, tmp_path):
    """multirate.slip_metropolis unset: adjusted for normal slip on a mesh whose mean edge is below c
    with thermal fluctuations (where the unadjusted substeps biased the shear energy), with the
    Metropolis rule's substeps, the acceptance recorded and the choice written to config.toml; a
    setting wins; without thermal fluctuations, never."""
    from sibm.builder import with_step_defaults

    data = {"grid": {"N": 16, "L": 200.0}, "time": {"scheme": "multirate", "steps": 10},
            "membrane": {"enabled": True, "subdivisions": 1, "radius": radius, "kappa_s": 2.6e8,
                         "kappa_b": 5e7, "slip": slip, "gamma": 5e6}}
    config = parse_config(data)
    expected = slip == "normal" and subgrid
    sim = build(config)
    assert config.metropolis_slip is expected and sim.stepper.slip_metropolis is expected
    assert ("slip_acceptance" in [o.name for o in sim.observers]) is expected
    assert with_step_defaults(config, sim.stepper).multirate.slip_metropolis is expected
    if expected:
        classes = metropolis.slip_classes(sim.system)
        assert sim.stepper.slip_substeps == metropolis_slip_substeps(sim.system, sim.X0, 1.0, classes)
    for setting in (True, False):
        data["multirate"] = {"slip_metropolis": setting}
        assert parse_config(data).metropolis_slip is setting
    data["multirate"] = {}
    data["fluid"] = {"thermal": False}
    assert not parse_config(data).metropolis_slip


@pytest.mark.parametrize("radius, subgrid", [(6.0, True), (40.0, False)])
@pytest.mark.parametrize("slip", ["isotropic", "normal"])
def test_the_fluid_solve_is_the_default_for_normal_slip_and_on_a_mesh_finer_than_the_kernel(radius, subgrid, slip,
                                                                                           tmp_path, capsys):
    """multirate.fluid_solve unset: the fluid part is solved with normal slip, and with isotropic
    slip on a mesh whose mean edge is below c (where the explicit part ran the 2562-vertex shear
    energy hot, docs/stability.md); the config (its observers) and the step agree, a setting wins,
    and `sibm check` names the reason on a fine mesh."""
    from sibm.config import to_toml

    data = {"grid": {"N": 16, "L": 200.0}, "time": {"scheme": "multirate", "steps": 10},
            "membrane": {"enabled": True, "subdivisions": 1, "radius": radius, "kappa_s": 2.6e8,
                         "kappa_b": 5e7, "slip": slip, "gamma": 5e6},
            "multirate": {"slip_substeps": 2}}
    config = parse_config(data)
    assert config.mesh_finer_than_kernel is subgrid
    expected = slip == "normal" or subgrid
    sim = build(config)
    assert config.solves is expected and sim.stepper.fluid_solve is expected
    assert ("solver_iterations" in [o.name for o in sim.observers]) is expected
    if slip == "isotropic":
        path = tmp_path / "isotropic.toml"
        path.write_text(to_toml(config))
        main(["check", str(path), "--probe-steps", "0"])
        assert ("the fluid part is solved, the default here" in capsys.readouterr().out) is subgrid
    for setting in (True, False):
        data["multirate"]["fluid_solve"] = setting
        assert build(parse_config(data)).stepper.fluid_solve is setting


def _unset_in_folder(folder, line):
    """Write a run folder's config.toml and its checkpoint's copy as an older sibm did, without
    the key of ``line`` ("key = value")."""
    from sibm import io

    key = line.split(" = ")[0]
    unset = (folder / "config.toml").read_text().replace(line, f"# {key} = (not set)")
    assert unset != (folder / "config.toml").read_text()
    (folder / "config.toml").write_text(unset)
    io.save_checkpoint(folder, dict(io.load_checkpoint(folder), config=np.asarray(unset)))


def _assert_an_unrecorded_key_resumes_as_started(tmp_path, data, key, series):
    """Run ``data`` (with multirate.``key`` = false) into a folder, unset the key there as an older
    sibm wrote it, and resume: the run goes on without the time series ``series`` and records
    false; a new run of ``data`` without the key records the default it took, true."""
    from sibm import io
    from sibm.config import to_toml

    config = tmp_path / "old.toml"
    config.write_text(to_toml(parse_config(data)))
    folder = tmp_path / "old"
    assert main(["run", str(config), "--out", str(folder), "--quiet"]) == 0
    _unset_in_folder(folder, f"{key} = false")
    assert main(["resume", str(folder), "--quiet", "--steps", "2"]) == 0
    assert series not in io.series_names(folder)
    assert getattr(load_config(folder / "config.toml").multirate, key) is False
    del data["multirate"][key]
    config.write_text(to_toml(parse_config(data)))
    assert main(["run", str(config), "--out", str(tmp_path / "new"), "--quiet"]) == 0
    assert getattr(load_config(tmp_path / "new" / "config.toml").multirate, key) is True
    assert series in io.series_names(tmp_path / "new")


def test_a_folder_from_before_fluid_solve_was_recorded_resumes_with_the_fluid_part_it_started_with(tmp_path):
    """A run folder whose config.toml leaves multirate.fluid_solve unset (written before the key
    was recorded, when the default on a fine isotropic mesh was the explicit part) resumes with
    the explicit part, as its trajectory without solver series says, and records the key; a new
    run records the default it took."""
    data = {"grid": {"N": 16, "L": 200.0}, "time": {"scheme": "multirate", "dt": 0.01, "steps": 2},
            "fluid": {"thermal": False},
            "membrane": {"enabled": True, "subdivisions": 1, "radius": 6.0, "slip": "isotropic"},
            "multirate": {"slip_substeps": 2, "fluid_solve": False},
            "output": {"every": 1, "snapshot_every": 2, "checkpoint_every": 2}}
    assert parse_config({k: v for k, v in data.items() if k != "multirate"} | {"multirate": {"slip_substeps": 2}}).solves
    _assert_an_unrecorded_key_resumes_as_started(tmp_path, data, "fluid_solve", "solver_iterations")


def test_a_folder_from_before_slip_metropolis_was_recorded_resumes_with_the_substeps_it_started_with(tmp_path):
    """A normal-slip run folder on a mesh finer than the kernel whose config.toml leaves
    multirate.slip_metropolis unset (written before the key, when the substeps were unadjusted)
    resumes unadjusted, as its trajectory without slip_acceptance says, and records false; a new
    run of the same config records the default it took, true."""
    data = {"grid": {"N": 16, "L": 200.0}, "time": {"scheme": "multirate", "dt": 0.01, "steps": 2},
            "membrane": {"enabled": True, "subdivisions": 1, "radius": 6.0, "slip": "normal"},
            "multirate": {"slip_metropolis": False},
            "output": {"every": 1, "snapshot_every": 2, "checkpoint_every": 2}}
    _assert_an_unrecorded_key_resumes_as_started(tmp_path, data, "slip_metropolis", "slip_acceptance")


def vesicle_with_solutes_at_the_wall(scheme: str):
    """A 642-vertex vesicle (R = 60 nm, N = 32, L = 200 nm) with 20 solutes placed one c inside
    random vertices, where Θ acts: (config, simulation, positions)."""
    config = parse_config({"grid": {"N": 32, "L": 200.0}, "time": {"scheme": scheme, "steps": 2},
                           "membrane": {"enabled": True, "subdivisions": 3, "radius": 60.0, "gamma": 5e6},
                           "solutes": {"count": 20}, "confinement": {"kind": "membrane"}})
    sim = build(config)
    n_v = sim.system.n_membrane
    X = np.array(sim.X0)
    center, vertices = X[:n_v].mean(axis=0), X[np.random.default_rng(4).integers(0, n_v, sim.system.n_solutes)]
    X[n_v:] = vertices - config.c * (vertices - center) / np.linalg.norm(vertices - center, axis=1, keepdims=True)
    assert sim.system.term("interaction").params["listing"] is not None
    assert float(sim.system.term("interaction")(sim.system.split(jnp.asarray(X)))) > 0
    return config, sim, jnp.asarray(X)


def test_neighbour_lists_leave_the_multirate_step_unchanged():
    """Two steps with the substeps' Θ over neighbour lists (the default) against all pairs: the
    same positions to rounding, and the lists held."""
    config, sim, X = vesicle_with_solutes_at_the_wall("multirate")
    system = sim.system
    state = sim.stepper.init(X)
    unlisted = system.without_neighbour_lists()
    assert "neighbours" not in unlisted.with_neighbour_lists(state.X).term("interaction").params
    runs = [jax.jit(lambda s, st=st: advance(st, s, sim.key, 2))(state)
            for st in (sim.stepper, replace(sim.stepper, system=unlisted))]
    moved = np.abs(np.asarray(runs[0].X) - np.asarray(X)).max()
    assert moved > 0.1
    np.testing.assert_allclose(runs[0].X, runs[1].X, rtol=0, atol=1e-9 * moved)
    lists = system.with_neighbour_lists(state.X).term("interaction").params["neighbours"]
    points = system.split(runs[0].X)
    assert bool(neighbour_lists_hold(lists, points.membrane, points.solutes, config.c, config.grid.L))


def _trapezoidal_residuals(config, X, corrections=(0, 1, 2, 3)):
    """‖ΔX − b − ½ Δt M_f (F(X + ΔX) − F(X))‖/‖b‖ of the fluid solve at X after each number of
    simplified Newton corrections (the solve's ΔX, interpolated at X), and the displacements."""
    sim = build(config)
    stepper, state = sim.stepper, sim.stepper.init(X)
    stencil = make_stencil(X, stepper.fluid.grid, stepper.fluid.kernel_width)
    F, minus_hessian = stepper.linearized_forces(X, 0.0)
    displaced = lambda dX: stepper.system.forces(X + dX, 0.0)  # noqa: E731
    key = jax.random.key(2)
    _, b = stepper.fluid_update(state.u_hat, key, F, stencil)
    mobility = stepper.fluid_mobility(stencil)
    residuals, moves = [], []
    for k in corrections:
        _, dX, info = replace(stepper, fluid_corrections=k, midpoint_interpolation=False).midpoint_fluid_update(
            state.u_hat, key, X, F, minus_hessian, stencil, displaced)
        assert float(info.residual) <= stepper.tolerance
        residuals.append(float(jnp.linalg.norm(dX - b - mobility(0.5 * (displaced(dX) - F))) / jnp.linalg.norm(b)))
        moves.append(dX)
    return residuals, moves


def test_the_fluid_corrections_solve_the_trapezoidal_rule():
    """multirate.fluid_corrections: the midpoint solve is the linearization of the trapezoidal rule
    ΔX = b + ½ Δt M_f (F(X + ΔX) − F(X)). On a stiff rough membrane each simplified Newton
    correction cuts its residual about tenfold (from 2e-2); for a quadratic energy (zero-rest-length springs)
    the solve already is the rule and the corrections leave ΔX as it is."""
    config = parse_config({"grid": {"N": 16, "L": 125.0}, "time": {"scheme": "multirate", "steps": 1},
                           "membrane": {"enabled": True, "subdivisions": 2, "radius": 25.0, "kappa_b": 5.17e7,
                                        "kappa_s": 2.5871e8, "gamma": 5e6, "slip": "normal"},
                           "multirate": {"slip_substeps": 2}})
    sim = build(config)
    X = sim.X0 + 0.3 * jax.random.normal(jax.random.key(1), sim.X0.shape)  # a rough membrane, edge ≈ 7 nm
    residuals, _ = _trapezoidal_residuals(config, X)
    assert residuals[0] > 1e-3, residuals  # the linear solve leaves a residual the corrections can cut
    for before, after in zip(residuals, residuals[1:]):  # measured: ×0.094, ×0.062, ×0.098
        assert after < 0.2 * before, residuals
    dimers = _stiff_dimers("multirate").model_copy(update={"multirate": parse_config(
        {"multirate": {"slip_substeps": 2, "fluid_solve": True}}).multirate})
    X = build(dimers).X0
    residuals, moves = _trapezoidal_residuals(dimers, X, corrections=(0, 2))
    assert residuals[0] < 1e-5, residuals
    np.testing.assert_allclose(moves[1], moves[0], rtol=0, atol=1e-5 * float(jnp.abs(moves[0]).max()))


def test_in_one_dimension_the_linearized_solve_is_biased_for_an_anharmonic_energy_and_the_trapezoidal_rule_is_not():
    """examples/fluid_solve_anharmonic.py at a = Δt E''(0) = 1, E = x²/2 + 0.05 x⁴/4: the midpoint
    solve's ⟨E⟩ is 4 % above the Gibbs value (docs/multirate.md), three corrections bring it within
    3 SE of it."""
    module = _example("fluid_solve_anharmonic")
    exact = module.gibbs_mean_energy(0.05)
    linear = module.mean_energy(0.05, 1.0, 0, walkers=2000, steps=800)
    corrected = module.mean_energy(0.05, 1.0, 3, walkers=2000, steps=800)
    assert linear[0] - exact > 0.03 * exact and linear[1] < 0.002 * exact, (linear, exact)
    assert abs(corrected[0] - exact) < 3 * corrected[1], (corrected, exact)


def test_in_two_dimensions_the_explicit_drift_biases_the_solve_and_its_own_drift_does_not():
    """examples/fluid_solve_drift.py at ½a_x = 10 (k_x = 20, Δt = 1): with the mobility's coupling
    of the stiff x to the soft y, the explicit step's drift Δt k_BT∇·M in the solve moves ⟨y⟩ by
    about one standard deviation of y and nearly doubles k_y⟨y²⟩ (docs/multirate.md); the solve's
    own drift k_BT∇·M_eff by the random finite difference leaves under 2 % of that shift and
    k_y⟨y²⟩ within its first-order error (+0.5 % at 4000 walkers × 2000 steps) and 3 SE of 1. For
    a constant mobility (q = 0) the solve is exact: within 3 SE of Gibbs."""
    module = _example("fluid_solve_drift")
    (y_explicit, se_explicit), (var_explicit, _), _ = module.moments(20.0, 1.0, "explicit", walkers=2000, steps=1000)
    (y_solve, se_solve), (var_solve, se_var), _ = module.moments(20.0, 1.0, "solve", walkers=2000, steps=1000)
    assert y_explicit > 1.0 and y_explicit > 100 * se_explicit and var_explicit > 1.5, (y_explicit, var_explicit)
    assert abs(y_solve) < 0.02 * y_explicit and abs(var_solve - 1) < 0.005 + 3 * se_var, (y_solve, var_solve, se_var)
    (y0, se0), (var0, sv0), (x0, sx0) = module.moments(20.0, 1.0, "explicit", walkers=2000, steps=1000, q=0.0)
    assert abs(y0) < 3 * se0 and abs(var0 - 1) < 3 * sv0 and abs(x0 - 1) < 3 * sx0, (y0, var0, x0)


def test_the_midpoint_interpolation_moves_the_points_by_the_solved_field_at_the_midpoint():
    """multirate.midpoint_interpolation: Ω* = Ωⁿ + BΛ(F* − F), the fluid's displacement field
    under the midpoint force, interpolated at X gives the solve's ΔX (to its tolerance, on a stiff
    rough membrane where ½a reaches about 1); the step moves the points by Ω* interpolated at
    X + ½ΔX instead (the default on this mesh, finer than the kernel), and leaves the fluid's
    velocity as it is."""
    from sibm.coupling import interpolate, spread
    from sibm.fluid import force_response
    from sibm.grid import to_physical, to_spectral

    config = parse_config({"grid": {"N": 16, "L": 125.0}, "time": {"scheme": "multirate", "steps": 1},
                           "membrane": {"enabled": True, "subdivisions": 2, "radius": 25.0, "kappa_b": 5.17e7,
                                        "kappa_s": 2.5871e8, "gamma": 5e6, "slip": "normal"},
                           "multirate": {"slip_substeps": 2}, "implicit": {"tolerance": 1e-10}})
    sim = build(config)
    assert sim.stepper.midpoint_interpolation  # the default on this mesh, finer than the kernel
    stepper = replace(sim.stepper, midpoint_interpolation=False)
    X = sim.X0 + 0.3 * jax.random.normal(jax.random.key(1), (162, 3))
    grid, key, state = stepper.fluid.grid, jax.random.key(2), stepper.init(X)
    stencil = make_stencil(X, grid, stepper.fluid.kernel_width)
    F, minus_hessian = stepper.linearized_forces(X, 0.0)
    u_plain, dX, _ = stepper.midpoint_fluid_update(state.u_hat, key, X, F, minus_hessian, stencil)
    u_mid, dX_mid, _ = replace(stepper, midpoint_interpolation=True).midpoint_fluid_update(
        state.u_hat, key, X, F, minus_hessian, stencil)
    _, omega = stepper.fluid_displacement(state.u_hat, key, F, stencil)
    change = to_spectral(spread(stencil, 0.5 * minus_hessian(dX), grid), grid)
    omega_star = omega + to_physical(force_response(stepper.coefficients, change)[1], grid)
    scale = float(jnp.abs(dX).max())
    np.testing.assert_allclose(interpolate(stencil, omega_star, grid), dX, rtol=0, atol=1e-8 * scale)
    midpoint = make_stencil(X + 0.5 * dX, grid, stepper.fluid.kernel_width)
    np.testing.assert_allclose(dX_mid, interpolate(midpoint, omega_star, grid), rtol=0, atol=1e-12 * scale)
    assert float(jnp.abs(dX_mid - dX).max()) > 1e-4 * scale  # the midpoint moves the interpolation
    np.testing.assert_array_equal(np.asarray(u_mid), np.asarray(u_plain))


def test_in_one_dimension_the_midpoint_interpolation_cuts_the_solves_bias():
    """examples/fluid_solve_interpolation.py at k_BT = 0.01: two points ½h apart on a stiff spring
    (a = Δt·eig(AH) ≈ 1.2–1.4), coupled to the grid by Peskin's kernel. The plain solve with the
    drift (3.32) shifts their separation by more than 8 SE (about 11 SE expected here from the
    4000-walker measurement of docs/multirate.md); interpolating the solved field at the midpoint
    at least halves the shift (measured: 5.3-fold, so about 3.5 SE of margin at this size) and
    keeps K⟨s²⟩/k_BT within 1 % (measured +0.19 %, the step's second-order error, which grows
    with k_BT)."""
    module = _example("fluid_solve_interpolation")
    plain, plain_se, _, _ = module.moments(False, kT=0.01, walkers=2000, steps=1000, seed=1)
    mid, mid_se, energy, energy_se = module.moments(True, kT=0.01, walkers=2000, steps=1000, seed=1)
    assert plain > 8 * plain_se, (plain, plain_se)
    assert abs(mid) < plain / 2, (mid, mid_se, plain)
    assert abs(energy - 1) < 0.01 + 3 * energy_se, (energy, energy_se)


def test_the_averaged_noise_substep_runs_a_mode_that_only_the_tilt_moves_hot_to_first_order():
    """examples/normal_slip_tilt.py: a point moving along n(z), the tilt z moving by itself, the
    substep of normal slip with the projector at its start. The tilt, moved with constant mobility,
    keeps its Gibbs variance (LM is exact for a harmonic mode: k_z⟨z²⟩ = 1 within 4 SE); the
    in-plane coordinate x, which only the tilt moves, runs hot by more than 8 SE at δt = 0.002,
    and halving δt divides the excess by 1.5 to 3.5: first order (a second-order error would
    divide it by 4). The example's 200 000-walker run reads +4.2 % and +2.0 % (ratio 2.1, SE
    below 0.1 %); with this test's 24 000 walkers it read +4.3 ± 0.13 % and +1.9 ± 0.18 %."""
    module = _example("normal_slip_tilt")
    k = (1000.0, 100.0, 25.0)
    coarse, coarse_se = module.run("averaged", 0.002, k, walkers=24_000, duration=6.0, seed=2)
    fine, fine_se = module.run("averaged", 0.001, k, walkers=24_000, duration=6.0, seed=3)
    assert abs(coarse[2] - 1) < 4 * coarse_se[2], (coarse, coarse_se)
    assert coarse[0] - 1 > 8 * coarse_se[0], (coarse, coarse_se)
    assert 1.5 * (fine[0] - 1) < coarse[0] - 1 < 3.5 * (fine[0] - 1), (coarse, fine, fine_se)


def test_a_folder_from_before_midpoint_interpolation_was_recorded_resumes_interpolating_at_X(tmp_path):
    """A fluid-solve run folder whose config.toml leaves multirate.midpoint_interpolation unset
    (written before the key, when the solve interpolated at X) resumes so and records false; a new
    run records the default, true where the fluid is solved on a mesh finer than the kernel (42
    vertices at R = 6 nm, c = 12.5 nm), false on a coarser one (R = 60 nm)."""
    from sibm.config import to_toml

    data = {"grid": {"N": 16, "L": 200.0}, "time": {"scheme": "multirate", "dt": 0.01, "steps": 2},
            "fluid": {"thermal": False}, "membrane": {"enabled": True, "subdivisions": 1, "radius": 6.0, "slip": "normal"},
            "multirate": {"slip_substeps": 2}, "output": {"every": 1, "snapshot_every": 2, "checkpoint_every": 2}}
    config = tmp_path / "run.toml"
    config.write_text(to_toml(parse_config(data)))
    folder = tmp_path / "old"
    assert main(["run", str(config), "--out", str(folder), "--quiet"]) == 0
    assert load_config(folder / "config.toml").multirate.midpoint_interpolation is True
    _unset_in_folder(folder, "midpoint_interpolation = true")
    assert main(["resume", str(folder), "--quiet", "--steps", "2"]) == 0
    assert load_config(folder / "config.toml").multirate.midpoint_interpolation is False
    coarse = data | {"membrane": data["membrane"] | {"radius": 60.0}}
    assert build(parse_config(coarse)).stepper.fluid_solve and not build(parse_config(coarse)).stepper.midpoint_interpolation
    with pytest.raises(ValueError, match="multirate.midpoint_interpolation = true: corrects the fluid solve"):
        parse_config(data | {"multirate": {"fluid_solve": False, "midpoint_interpolation": True}})
