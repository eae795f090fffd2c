"""The exponential integrator (3.52)–(3.60): projection, deterministic limits and exact
Ornstein–Uhlenbeck statistics of single modes."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from sibm.fluid import (
    _exp_remainder_over_square,
    _tanh_defect_over_square,
    draw_noise,
    fluid_coefficients,
    fluid_step,
    pressure_hat,
)
from sibm.grid import (
    Grid,
    divergence_free_white_noise,
    hermitian_white_noise,
    in_K,
    project_divergence_free,
    to_physical,
    to_spectral,
    transverse_basis,
)

GRID = Grid(8, 8.0)  # h = 1
RHO, MU, KT, DT = 1.0, 1.0, 1.0, 0.2  # Δt/τ_k spans 0.15 … 2.4


def _coeffs(kT=KT, grid=GRID, dt=DT):
    return fluid_coefficients(grid, RHO, MU, kT, dt)


def _random_force_hat(seed, grid=GRID):
    f = np.random.default_rng(seed).normal(size=(3,) + grid.physical_shape)
    return to_spectral(jnp.asarray(f), grid)


def _s_dot(v_hat, grid=GRID):
    k = np.arange(grid.N)
    s = (np.sin(2 * np.pi * k / grid.N)[:, None, None], np.sin(2 * np.pi * k / grid.N)[None, :, None],
         np.sin(2 * np.pi * k[: grid.N // 2 + 1] / grid.N)[None, None, :])
    return s[0] * v_hat[0] + s[1] * v_hat[1] + s[2] * v_hat[2]


def test_projected_fields_are_divergence_free():
    c = _coeffs()
    u = jnp.zeros((3,) + GRID.spectral_shape, dtype=complex)
    key = jax.random.key(0)
    for n in range(5):
        noise = draw_noise(c, jax.random.fold_in(key, n), GRID)
        u, omega = fluid_step(c, u, _random_force_hat(n), noise)
        for field in (u, omega):
            assert np.max(np.abs(_s_dot(field))) < 1e-14 * np.max(np.abs(field))


def test_free_decay_is_exactly_a_to_the_n():
    c = _coeffs()
    u0 = project_divergence_free(_random_force_hat(1), c.s, c.inv_s2)
    u = u0
    n = 7
    for _ in range(n):
        u, _ = fluid_step(c, u, jnp.zeros_like(u))
    np.testing.assert_allclose(u, np.asarray(c.decay) ** n * u0, rtol=1e-13, atol=1e-18)


def test_constant_force_converges_to_stokes_solution():
    """With f constant in time, ûⁿ = (1 − aⁿ) û_Stokes exactly; û_Stokes = P⊥f̂ / (μ (4/h²) Σ sin²(πk/N))."""
    c = _coeffs(kT=0.0)
    f_hat = _random_force_hat(2).at[:, 0, 0, 0].set(0.0)  # no net force
    k = np.arange(GRID.N)
    sin2 = (np.sin(np.pi * k / GRID.N) ** 2)
    symbol = MU * 4 / GRID.h**2 * (sin2[:, None, None] + sin2[None, :, None] + sin2[None, None, : GRID.N // 2 + 1])
    symbol[0, 0, 0] = np.inf
    stokes = np.asarray(project_divergence_free(f_hat, c.s, c.inv_s2)) / symbol
    u = jnp.zeros_like(f_hat)
    for n in range(1, 81):
        u, _ = fluid_step(c, u, f_hat)
        if n in (1, 10):
            np.testing.assert_allclose(u, (1 - np.asarray(c.decay) ** n) * stokes, rtol=1e-12, atol=1e-16)
    # after 80 steps the slowest mode has decayed by a_max⁸⁰ and the field is the Stokes solution
    decay = np.asarray(c.decay).copy()
    decay[0, 0, 0] = 0.0
    slowest = decay.max()
    assert np.max(np.abs(u - stokes)) <= 1.01 * slowest**80 * np.max(np.abs(stokes))
    assert slowest**80 < 1e-3


def test_zero_mode_takes_the_exact_limit():
    c = _coeffs()
    f_hat = jnp.zeros((3,) + GRID.spectral_shape, dtype=complex).at[:, 0, 0, 0].set([1.0, 2.0, 3.0])
    key = jax.random.key(3)
    noise = draw_noise(c, key, GRID)
    u0 = jnp.zeros_like(f_hat).at[:, 0, 0, 0].set([0.5, 0.0, -0.5])
    u, omega = fluid_step(c, u0, f_hat, noise)
    np.testing.assert_allclose(u[:, 0, 0, 0], np.array([0.5, 0, -0.5]) + DT * np.array([1, 2, 3.0]) / RHO, rtol=1e-15)
    np.testing.assert_allclose(omega[:, 0, 0, 0], DT * np.array([0.5, 0, -0.5]) + DT**2 / 2 * np.array([1, 2, 3.0]) / RHO, rtol=1e-15)


def test_pressure_balances_the_longitudinal_force():
    """(3.43) dotted with D̂: D̂·D̂ p̂ = D̂·f̂ off 𝒦."""
    c = _coeffs()
    f_hat = _random_force_hat(4)
    p = pressure_hat(c, f_hat, GRID.h)
    D = [1j * np.asarray(s) / GRID.h for s in c.s]
    lhs = (D[0] ** 2 + D[1] ** 2 + D[2] ** 2) * p
    rhs = D[0] * f_hat[0] + D[1] * f_hat[1] + D[2] * f_hat[2]
    off = ~in_K(GRID)
    np.testing.assert_allclose(np.asarray(lhs)[off], np.asarray(rhs)[off], atol=1e-13)
    assert np.all(np.asarray(p)[in_K(GRID)] == 0)


def test_white_noise_is_hermitian_with_unit_variance():
    w = hermitian_white_noise(jax.random.key(5), GRID, leading_shape=(2000,))
    # Hermitian: transforming back gives a real field whose transform is w again
    back = to_spectral(to_physical(w, GRID), GRID)
    np.testing.assert_allclose(back, w, atol=1e-12)
    n = w.shape[0]
    var = np.mean(np.abs(np.asarray(w)) ** 2, axis=0)
    # |w|² is χ²₁ (variance 2) on 𝒦 and exponential (variance 1) off 𝒦
    se = np.where(in_K(GRID), np.sqrt(2.0 / n), np.sqrt(1.0 / n))
    assert np.all(np.abs(var - 1.0) < 4.5 * se)
    assert np.max(np.abs(np.asarray(w).imag[:, in_K(GRID)])) == 0


def test_transverse_basis_is_orthonormal_even_and_transverse():
    e1, e2, e3 = transverse_basis(GRID)
    s = np.stack(np.broadcast_arrays(*[np.asarray(v) for v in _coeffs().s]))
    K = in_K(GRID)
    for a, b, expected in [(e1, e1, 1), (e2, e2, 1), (e1, e2, 0), (e3, e3, K), (e1, e3, 0), (e2, e3, 0)]:
        np.testing.assert_allclose(np.sum(a * b, axis=0), np.broadcast_to(expected, K.shape), atol=1e-15)
    for e in (e1, e2, e3):
        assert np.max(np.abs(np.sum(e * s, axis=0))) < 1e-15
        # even in k inside the self-conjugate planes: e(N − k) = e(k)
        for plane in (0, GRID.N // 2):
            p = e[..., plane]
            np.testing.assert_array_equal(p, np.roll(np.flip(p, axis=(1, 2)), 1, axis=(1, 2)))


def test_divergence_free_noise_has_covariance_P_perp():
    c = _coeffs()
    n = 4000
    keys = jax.random.split(jax.random.key(6), n)
    w = np.asarray(jax.lax.map(lambda k: divergence_free_white_noise(k, GRID, c.noise_basis), keys, batch_size=500))
    back = np.asarray(to_spectral(to_physical(jnp.asarray(w[:10]), GRID), GRID))
    np.testing.assert_allclose(back, w[:10], atol=1e-12)  # Hermitian
    cov = np.einsum("nakmp,nbkmp->abkmp", w, np.conj(w)) / n
    s = np.stack(np.broadcast_arrays(*[np.asarray(v) for v in c.s]))
    s_sq = np.sum(s**2, axis=0)
    K = in_K(GRID)
    P = np.eye(3)[:, :, None, None, None] - np.where(K, 0.0, s[:, None] * s[None, :] / np.where(K, 1.0, s_sq))
    # each entry is a mean of n products of unit-variance parts: standard error ≤ √(2/n)
    assert np.max(np.abs(cov - P)) < 5 * np.sqrt(2.0 / n)


@pytest.mark.parametrize("y", [1e-12, 1e-6, 0.009, 0.011, 0.3, 5.0])
def test_small_argument_branches_match_direct_formulas(y):
    from mpmath import mp, mpf, exp, tanh  # noqa: F401  (optional high precision reference)

    mp.dps = 40
    yy = mpf(y)
    ref = float((yy - 1 + exp(-yy)) / yy**2)
    assert abs(float(_exp_remainder_over_square(np.array(y))) - ref) < 1e-13 * abs(ref)
    x = yy / 2
    ref2 = float((x - tanh(x)) / x**2)
    assert abs(float(_tanh_defect_over_square(np.array(y / 2))) - ref2) < 1e-12 * abs(ref2)


# --- exact Ornstein–Uhlenbeck statistics of one step, per real coordinate --------------------

SAMPLES = 12000
MODES = [(1, 0, 0), (1, 2, 3), (3, 3, 4), (2, 5, 1), (4, 0, 4), (0, 4, 0)]


def _ou_exact(k, u0):
    """Per real coordinate x of one mode, dx = −x/τ dt + √(2ξ) dB with ξτ = kT/(2ρL³) off 𝒦 and
    kT/(ρL³) on 𝒦, (3.51). Exact one-step mean, variances and covariance of (x, ∫x dt)."""
    N = GRID.N
    rate = 4 * MU / (RHO * GRID.h**2) * sum(np.sin(np.pi * ka / N) ** 2 for ka in k)
    tau = 1 / rate
    on_K = all(ka in (0, N // 2) for ka in k)
    xi = KT / (RHO * GRID.L**3 * tau) * (1.0 if on_K else 0.5)
    a = np.exp(-DT / tau)
    return dict(
        mean_u=a * u0,
        mean_omega=tau * (1 - a) * u0,
        var_u=xi * tau * (1 - a**2),
        var_omega=2 * xi * tau**2 * (DT - 2 * tau * (1 - a) + tau * (1 - a**2) / 2),
        cov=xi * tau**2 * (1 - a) ** 2,
        on_K=on_K,
    )


def _direction(k):
    """A real unit vector orthogonal to s_k (any unit vector on 𝒦)."""
    s = np.sin(2 * np.pi * np.array(k) / GRID.N)
    if np.allclose(s, 0):
        return np.array([0.6, 0.0, 0.8])
    e = np.cross(s, [0.3, -0.5, 0.7])
    return e / np.linalg.norm(e)


@pytest.fixture(scope="module")
def one_step_samples():
    c = _coeffs()
    u0 = jnp.zeros((3,) + GRID.spectral_shape, dtype=complex)
    for k in MODES:
        e = _direction(k)
        u0 = u0.at[:, k[0], k[1], k[2]].set(jnp.asarray(e * (0.05 + 0.03j if not all(ka in (0, 4) for ka in k) else 0.05)))
    idx = tuple(np.array(MODES).T)

    @jax.jit
    def sample(key):
        noise = draw_noise(c, key, GRID)
        u, omega = fluid_step(c, u0, jnp.zeros_like(u0), noise)
        return u[:, idx[0], idx[1], idx[2]], omega[:, idx[0], idx[1], idx[2]]

    keys = jax.random.split(jax.random.key(42), SAMPLES)
    u, omega = jax.lax.map(sample, keys, batch_size=500)
    return np.asarray(u0[:, idx[0], idx[1], idx[2]]), np.asarray(u), np.asarray(omega)


@pytest.mark.parametrize("mode_index", range(len(MODES)))
def test_one_step_matches_exact_ou(one_step_samples, mode_index):
    u0_all, u_all, omega_all = one_step_samples
    k = MODES[mode_index]
    e = _direction(k)
    parts = [np.real] if all(ka in (0, GRID.N // 2) for ka in k) else [np.real, np.imag]
    n = SAMPLES
    for part in parts:
        u0 = part(e @ u0_all[:, mode_index])
        x = part(u_all[:, :, mode_index] @ e)
        y = part(omega_all[:, :, mode_index] @ e)
        ex = _ou_exact(k, u0)
        z_mean_u = (x.mean() - ex["mean_u"]) / np.sqrt(ex["var_u"] / n)
        z_mean_o = (y.mean() - ex["mean_omega"]) / np.sqrt(ex["var_omega"] / n)
        z_var_u = (x.var() - ex["var_u"]) / (ex["var_u"] * np.sqrt(2 / n))
        z_var_o = (y.var() - ex["var_omega"]) / (ex["var_omega"] * np.sqrt(2 / n))
        cov = np.mean((x - x.mean()) * (y - y.mean()))
        z_cov = (cov - ex["cov"]) / np.sqrt((ex["var_u"] * ex["var_omega"] + ex["cov"] ** 2) / n)
        for name, z in [("mean u", z_mean_u), ("mean Ω", z_mean_o), ("var u", z_var_u), ("var Ω", z_var_o), ("cov", z_cov)]:
            assert abs(z) < 4.0, (k, part.__name__, name, z)
    # the direction along s_k carries nothing
    if not all(ka in (0, GRID.N // 2) for ka in k):
        s = np.sin(2 * np.pi * np.array(k) / GRID.N)
        assert np.max(np.abs(u_all[:, :, mode_index] @ s)) < 1e-15


def test_zero_mode_gets_no_noise(one_step_samples):
    c = _coeffs()
    assert float(c.noise_velocity[0, 0, 0]) == 0.0 and float(c.noise_independent[0, 0, 0]) == 0.0


def test_unit_phasor_is_cos_and_sin_to_round_off():
    """The table-and-polynomial e^{iθ} against NumPy's cos and sin at θ = 2πb/2³², including the
    table's knots and the ends of each interval."""
    from sibm.grid import _unit_phasor

    rng = np.random.default_rng(3)
    edges = np.arange(256, dtype=np.uint64) << np.uint64(24)
    b = np.concatenate([rng.integers(0, 2**32, 10**5, dtype=np.uint64), edges, edges + np.uint64(2**24 - 1)])
    cos, sin = _unit_phasor(jnp.asarray(b))
    theta = 2 * np.pi * b.astype(np.longdouble) / 2**32  # the reference in extended precision
    assert np.max(np.abs(np.asarray(cos) - np.cos(theta))) < 1e-15
    assert np.max(np.abs(np.asarray(sin) - np.sin(theta))) < 1e-15


def test_complex_normal_moments():
    from sibm.grid import complex_normal

    n = 2**20
    z = np.asarray(complex_normal(jax.random.key(9), (n,)))
    for part in (z.real, z.imag):
        assert abs(part.mean()) < 4 * np.sqrt(0.5 / n)
        assert abs(part.var() - 0.5) < 4 * 0.5 * np.sqrt(2 / n)
        assert abs(np.mean(part**4) / 0.25 - 3) < 4 * np.sqrt(96 / n)  # Gaussian kurtosis
    assert abs(np.mean(z.real * z.imag)) < 4 * 0.5 / np.sqrt(n)
