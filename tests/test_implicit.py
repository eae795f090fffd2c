"""The split linearly implicit θ = ½ step (docs/implicit.md): its Krylov solver, its exact
stationary law for a quadratic energy at a Δt where the explicit step diverges, the fluid's
temperature under it, its eigenvalue margins against dense linear algebra, the guard on a solve
that fails, and resume bit for bit."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from sibm.builder import build
from sibm.cli import main
from sibm.config import load_config, parse_config
from sibm.coupling import make_stencil
from sibm.grid import in_K, unique_mode_mask
from sibm.krylov import gmres
from sibm.observables import modal_temperature, temperature
from sibm.run import BlockRunner, DivergenceError
from sibm.stability import implicit_margins
from sibm.statistics import mean_stderr

from test_cli import ROOT, TINY, _assert_same_run


def test_gmres_solves_a_nonsymmetric_system_and_reports_its_iterations():
    rng = np.random.default_rng(0)
    n = 120
    A = jnp.asarray(2.0 * np.eye(n) + rng.normal(size=(n, n)) / np.sqrt(n))
    b = jnp.asarray(rng.normal(size=(40, 3)))
    apply = lambda v: (A @ v.reshape(-1)).reshape(v.shape)  # noqa: E731
    x, info = jax.jit(lambda b: gmres(apply, b, 1e-10, n))(b)
    exact = np.linalg.solve(np.asarray(A), np.asarray(b).reshape(-1))
    assert 0 < int(info.iterations) < n and float(info.residual) <= 1e-10
    np.testing.assert_allclose(np.asarray(x).reshape(-1), exact, atol=1e-8)
    # too few iterations: the residual says so (the caller stops the run on it)
    _, short = gmres(apply, b, 1e-10, 3)
    assert int(short.iterations) == 3 and float(short.residual) > 1e-3
    _, singular = gmres(lambda v: 0.0 * v, b, 1e-10, 10)  # no solution: reported as a failure
    assert not float(singular.residual) <= 1e-10
    x0, zero = gmres(apply, jnp.zeros_like(b), 1e-10, 10)
    assert int(zero.iterations) == 0 and float(zero.residual) == 0.0 and not np.any(np.asarray(x0))


K_STIFF = 1e8  # amu ns⁻²: the relative coordinate relaxes at 2K/γ = 22.9 /ns, explicit needs Δt < 0.087 ns


def _stiff_dimers(scheme, **implicit):
    return parse_config({"seed": 4, "grid": {"N": 8, "L": 100.0}, "time": {"dt": 1.0, "steps": 4000, "scheme": scheme},
                         "solutes": {"count": 16, "dimers": True, "spring_k": K_STIFF},
                         "implicit": implicit, "output": {"every": 1}})


def _dimer_records(config, steps):
    sim = build(config)
    grid, rho = sim.fluid.grid, config.fluid.rho

    def observe(st, s):
        d = s.X[0::2] - s.X[1::2]
        return {"r2": jnp.sum(d**2, axis=1), "T": temperature(s.u_hat, grid, rho),
                "Tk": modal_temperature(s.u_hat, grid, rho)}

    runner = BlockRunner(sim.stepper, sim.key, observe, 1, sim.status, sim.messages)
    return sim, runner(sim.initial_state(), steps).records


def test_quadratic_energy_has_its_exact_law_at_a_step_the_explicit_scheme_cannot_take():
    """Zero-rest-length springs (3.12) are quadratic and the solutes' slip mobility constant:
    with one slip substep (a = 2KΔt/γ = 22.9) the θ = ½ step keeps ⟨|r|²⟩ = 3k_BT/K, the fluid's
    temperature (4.5) and its modal temperatures (4.7), while the explicit step flies apart."""
    sim, rec = _dimer_records(_stiff_dimers("explicit"), 400)
    kT = sim.config.kT
    # the spring acts on the minimum image, so the unstable explicit dimers stay finite but fly apart
    assert np.mean(rec["r2"][200:]) * K_STIFF / (3 * kT) > 100
    sim, rec = _dimer_records(_stiff_dimers("implicit", slip_substeps=1), 4000)
    r2 = mean_stderr(rec["r2"][200:].mean(axis=1) * K_STIFF / (3 * kT))
    assert r2.stderr < 0.02, r2
    assert abs(r2.mean - 1.0) < 3 * r2.stderr, r2
    T = mean_stderr(rec["T"][200:])
    assert abs(T.mean - sim.config.fluid.T) < 3 * T.stderr, T
    unique = unique_mode_mask(sim.fluid.grid)  # the modal temperatures (4.7), on and off 𝒦
    for mask in (unique & in_K(sim.fluid.grid), unique & ~in_K(sim.fluid.grid)):
        estimates = [mean_stderr(series) for series in rec["Tk"][200:, mask].T]
        mean = np.mean([e.mean for e in estimates])
        stderr = np.sqrt(np.sum([e.stderr**2 for e in estimates])) / len(estimates)
        assert abs(mean - sim.config.fluid.T) < 3 * stderr, (mask.sum(), mean, stderr)


def _dense(apply, n):
    return np.stack([np.asarray(apply(jnp.eye(n)[i])) for i in range(n)], axis=1)


def test_margins_are_the_extreme_eigenvalues_of_the_inverted_operators():
    """implicit_margins against dense matrices of ½Δt M_f H and ½δt Υ⁻¹H on a 12-vertex membrane
    with solutes, rough enough for negative eigenvalues."""
    config = parse_config({"grid": {"N": 8, "L": 100.0}, "time": {"scheme": "implicit", "steps": 10},
                           "membrane": {"enabled": True, "subdivisions": 0, "radius": 20.0, "kappa_s": 2.6e8,
                                        "kappa_b": 5e7, "slip": "normal", "gamma": 5e6},
                           "implicit": {"slip_substeps": 2}})
    sim = build(config)
    st = sim.stepper
    X = jnp.asarray(sim.X0 + 0.5 * np.random.default_rng(1).normal(size=sim.X0.shape))
    shape, n = X.shape, X.size
    _, minus_hessian = st.linearized_forces(X, 0.0)
    fluid = st.fluid_mobility(make_stencil(X, st.fluid.grid, st.fluid.kernel_width))
    slip, _ = st.system.slip_operators(X)
    delta = st.dt / st.slip_substeps
    ops = {"fluid": lambda v: -0.5 * fluid(minus_hessian(v.reshape(shape))).reshape(-1),
           "slip": lambda v: -0.5 * slip(minus_hessian(v.reshape(shape)), delta).reshape(-1)}
    m = implicit_margins(st, X, tolerance=1e-8, dense_below=0)  # ARPACK, as for a real vesicle
    for name, op in ops.items():
        eig = np.linalg.eigvals(_dense(jax.jit(op), n))
        assert np.max(np.abs(eig.imag)) < 1e-6 * np.max(np.abs(eig.real))  # real, as claimed
        lo, hi = getattr(m, f"{name}_smallest"), getattr(m, f"{name}_largest")
        np.testing.assert_allclose([lo, hi], [eig.real.min(), eig.real.max()], rtol=1e-5, atol=1e-9 * hi)
    assert m.slip_smallest < 0  # the rough membrane's Hessian has saddle directions


def test_a_solve_that_misses_its_tolerance_stops_the_run_naming_both_settings(tmp_path, capsys):
    config = load_config(TINY, ["time.scheme=implicit", "solutes.dimers=true", "solutes.count=4",
                                f"solutes.spring_k={K_STIFF}", "implicit.tolerance=1e-12", "implicit.max_iterations=1"])
    with pytest.raises(DivergenceError) as error:
        _dimer_records(config, 10)
    message = str(error.value)
    assert "implicit.tolerance = 1e-12" in message and "implicit.max_iterations = 1 " in message
    assert int(error.value.last_good.step) == 0  # the state before the first failed step


def assert_resume_is_bit_for_bit(tmp_path, scheme, *settings):
    """Stiff tiny dimers run 40 steps at once and 20 + 20 with a resume give the same run
    (``settings``: more KEY=VALUE)."""
    extra = ["--set", f"time.scheme={scheme}", "--set", "solutes.dimers=true", "--set", "solutes.count=4",
             "--set", f"solutes.spring_k={K_STIFF}"]
    for setting in settings:
        extra += ["--set", setting]
    full, part = tmp_path / "full", tmp_path / "part"
    assert main(["run", str(TINY), "--out", str(full), "--quiet", *extra]) == 0
    assert main(["run", str(TINY), "--out", str(part), "--quiet", "--set", "time.steps=20", *extra]) == 0
    assert main(["resume", str(part), "--steps", "20", "--quiet"]) == 0
    _assert_same_run(full, part)


def test_implicit_resume_is_bit_for_bit(tmp_path):
    assert_resume_is_bit_for_bit(tmp_path, "implicit")


def test_automatic_slip_substeps_are_the_fewest_that_meet_the_noise_bound():
    """√(2k_BTδt max Υ⁻¹) ≤ 3 % of the mean edge (membrane) and of c (solutes), with δt = Δt/n."""
    from sibm.integrator import SLIP_NOISE_FRACTION, automatic_slip_substeps

    config = load_config(ROOT / "docs" / "validation" / "vesicle_small_attempt.toml")
    sim = build(config)
    X, system, kT, c = np.asarray(sim.X0), sim.system, config.kT, config.c
    n = automatic_slip_substeps(system, X, kT, 1.0, c)
    assert sim.stepper.slip_substeps == n
    edges = system.mesh.edges
    edge = np.linalg.norm(X[edges[:, 1]] - X[edges[:, 0]], axis=1).mean()
    worst = max(np.sqrt(2 * kT * np.max(system.mobility[:system.n_membrane])) / edge,
                np.sqrt(2 * kT * np.max(system.mobility[system.n_membrane:])) / c)
    assert worst / np.sqrt(n) <= SLIP_NOISE_FRACTION < worst / np.sqrt(n - 1)


@pytest.mark.parametrize("slip", [pytest.param("isotropic", marks=pytest.mark.slow), "normal"])  # isotropic: ~50 s
def test_divergence_correction_is_the_divergence_of_the_effective_mobility(slip):
    """The random finite difference of ImplicitStepper.slip_divergence against k_BT δt ∇·M_eff
    from the dense M_eff(X) = (I + ½δtΥ⁻¹H(X))⁻¹δtΥ⁻¹ differentiated by jax, on a rough 12-vertex
    membrane with Table 2's κ_s: the mean over 2000 draws of η agrees component by component (within
    z = 4 of the draws' standard error, Bonferroni over 36 components at a 10⁻³ family rate is
    3.9), and the exact divergence is far from zero on the scale of those errors."""
    config = parse_config({"grid": {"N": 8, "L": 100.0}, "time": {"scheme": "implicit", "steps": 10},
                           "membrane": {"enabled": True, "subdivisions": 0, "radius": 20.0, "kappa_s": 2.6e8,
                                        "kappa_b": 5e7, "slip": slip, "gamma": 5e6},
                           "implicit": {"slip_substeps": 2, "divergence_correction": True, "tolerance": 1e-10}})
    st = build(config).stepper
    X = jnp.asarray(build(config).X0 + 0.5 * np.random.default_rng(1).normal(size=(12, 3)))
    delta, kT = st.dt / st.slip_substeps, st.fluid.kT

    def effective_mobility(Y):
        _, minus_hessian = st.linearized_forces(Y, 0.0)
        slip_op, _ = st.system.slip_operators(Y)
        apply = lambda v: slip_op(v.reshape(12, 3), delta).reshape(-1)  # noqa: E731
        A = jnp.eye(36) - 0.5 * jax.vmap(lambda v: apply(minus_hessian(v.reshape(12, 3)).reshape(-1)), 1, 1)(jnp.eye(36))
        return jnp.linalg.solve(A, jax.vmap(apply, 1, 1)(jnp.eye(36)))

    exact = kT * jnp.einsum("ijj->i", jax.jacfwd(effective_mobility)(X).reshape(36, 36, 36)).reshape(12, 3)
    one = jax.jit(lambda k: st.slip_divergence(X, 0.0, k, delta)[0])
    draws = np.stack([np.asarray(one(k)) for k in jax.random.split(jax.random.key(3), 2000)])
    mean, se = np.mean(draws, axis=0), np.std(draws, axis=0) / np.sqrt(len(draws))
    assert np.all(np.abs(mean - np.asarray(exact)) < 4.0 * se), np.max(np.abs(mean - exact) / se)
    assert np.linalg.norm(exact) > 20 * np.linalg.norm(se)
