"""Standard errors of correlated series."""

import numpy as np
import pytest

from sibm.statistics import integrated_autocorrelation_time, mean_stderr


def _ar1(phi, n, seed):
    rng = np.random.default_rng(seed)
    noise = rng.normal(size=n)
    x = np.empty(n)
    x[0] = noise[0] / np.sqrt(1 - phi**2)
    for i in range(1, n):
        x[i] = phi * x[i - 1] + noise[i]
    return x


def test_ar1_integrated_time():
    """τ_int = (1 + φ)/(1 − φ) for AR(1); Sokal's estimate has relative error √(2(2M+1)/n)."""
    phi, n = 0.9, 200_000
    tau_exact = (1 + phi) / (1 - phi)
    tau = integrated_autocorrelation_time(_ar1(phi, n, 0))
    window = 5 * tau_exact
    assert abs(tau - tau_exact) < 4 * tau_exact * np.sqrt(2 * (2 * window + 1) / n)


def test_white_noise_stderr():
    x = np.random.default_rng(1).normal(3.0, 2.0, size=50_000)
    est = mean_stderr(x)
    assert abs(est.tau_int - 1.0) < 0.1
    assert abs(est.stderr - 2.0 / np.sqrt(50_000)) < 0.1 * 2.0 / np.sqrt(50_000)
    assert abs(est.mean - 3.0) < 4 * est.stderr


def test_stderr_covers_the_mean_of_correlated_series():
    """Across independent AR(1) replicas the z-scores of the mean have unit spread."""
    phi = 0.8
    z = []
    for seed in range(200):
        est = mean_stderr(_ar1(phi, 4000, seed + 10))
        z.append(est.mean / est.stderr)
    z = np.array(z)
    # the sample standard deviation of 200 unit normals is 1 ± 0.05
    assert abs(z.std() - 1.0) < 4 * 0.05



def test_a_short_uncorrelated_series_does_not_get_a_shrunken_standard_error():
    """On 66 uncorrelated values (the record count of a few thousand ns of the 2562-vertex runs)
    the sample autocorrelations scatter by 1/√66 ≈ 0.12, and Sokal's window can close on a τ_int
    far below 1. |mean/SE| > 1.96 must then come out no more often than for the plain SE, which
    is about 5.4 % here (Student's t with 65 degrees of freedom). Tolerance: 3 binomial SEs over
    2000 series. Without the floor τ_int ≥ 1 the rate was 14.5 %."""
    from scipy.stats import t as student

    rng = np.random.default_rng(7)
    n, series = 66, 2000
    z = np.array([(lambda x: x.mean() / mean_stderr(x).stderr)(rng.normal(size=n)) for _ in range(series)])
    nominal = 2 * student.sf(1.96 * np.sqrt((n - 1) / n), n - 1)  # x.var() has ddof = 0
    assert np.mean(np.abs(z) > 1.96) < nominal + 3 * np.sqrt(nominal * (1 - nominal) / series)


def test_two_sample_ks_counts_correlated_draws_by_their_effective_size():
    """Two AR(1) series (τ_int = (1 + φ)/(1 − φ) = 19) of one law pass at about the test's level
    (the naive test, counting every draw as independent, would reject most such pairs); shifted by
    one standard deviation they fail."""
    from sibm.statistics import two_sample_ks

    phi, n = 0.9, 4000
    p_same = [two_sample_ks(_ar1(phi, n, 2 * k), _ar1(phi, n, 2 * k + 1)).p_value for k in range(40)]
    assert np.mean(np.asarray(p_same) < 0.05) <= 0.2  # 5 % expected; more than 8 of 40 has p < 1e-3
    sd = 1 / np.sqrt(1 - phi**2)
    test = two_sample_ks(_ar1(phi, n, 100), _ar1(phi, n, 101) + sd)
    assert test.p_value < 1e-3
    assert all(150 < size < 300 for size in test.effective_sizes)  # n/τ_int = 4000/19 = 210


def test_compare_z_is_the_difference_in_combined_standard_errors():
    """Correlated pairs of one law give z with unit spread; independent draws shifted by 0.1 sd,
    20 000 each, give z = 0.1 / √(2/20 000) = 10 (± 1 per pair)."""
    from sibm.statistics import compare

    phi, n = 0.9, 4000
    z = np.array([compare(_ar1(phi, n, 2 * k + 200), _ar1(phi, n, 2 * k + 201)).z for k in range(100)])
    assert abs(z.std() - 1.0) < 4 * 0.07  # the sd of 100 unit normals is 1 ± 0.07
    rng = np.random.default_rng(5)
    shifted = [compare(rng.normal(0.1, 1.0, 20_000), rng.normal(0.0, 1.0, 20_000)).z for _ in range(40)]
    assert abs(np.mean(shifted) - 10.0) < 4 / np.sqrt(40)


def test_difference_z_is_exact_and_signed_for_series_without_error():
    """z = (2 − 1)/√(0.3² + 0.4²) = 2 exactly; with no error at all, equal means are z = 0 and
    unequal ones ±∞ with the sign of the difference (a constant series is known exactly)."""
    from sibm.statistics import SeriesEstimate, difference_z

    def est(mean, se):
        return SeriesEstimate(mean, se, 1.0, 10)

    assert difference_z(est(2.0, 0.3), est(1.0, 0.4)) == pytest.approx(2.0, rel=1e-15)
    assert difference_z(est(1.0, 0.4), est(2.0, 0.3)) == pytest.approx(-2.0, rel=1e-15)
    assert difference_z(est(1.0, 0.0), est(1.0, 0.0)) == 0.0
    assert difference_z(est(1.0, 0.0), est(3.0, 0.0)) == -np.inf
    assert difference_z(est(3.0, 0.0), est(1.0, 0.0)) == np.inf
    assert np.isnan(difference_z(est(np.nan, 0.0), est(1.0, 0.0))) and np.isnan(difference_z(est(1.0, np.nan), est(1.0, 0.0)))


def test_pooled_chains_give_the_mean_of_all_records_and_a_standard_error_that_covers_it():
    """One chain pools to mean_stderr itself. Three independent AR(1) chains of one law (φ = 0.8,
    lengths 1000, 2000 and 3000): the pooled mean is the mean of all 6000 records, and over 200
    such sets the z-scores of the pooled mean have unit spread (the sample sd of 200 unit normals
    is 1 ± 0.05). The KS test takes D of all records and the sum of the chains' n/τ_int as the
    effective size."""
    from sibm.statistics import pooled_mean_stderr, two_sample_ks

    one = _ar1(0.8, 1000, 600)
    assert pooled_mean_stderr([one]) == mean_stderr(one) == pooled_mean_stderr(one)
    z = []
    for k in range(200):
        parts = [_ar1(0.8, n, 1000 + 3 * k + i) for i, n in enumerate((1000, 2000, 3000))]
        pooled, each = pooled_mean_stderr(parts), [mean_stderr(c) for c in parts]
        assert pooled.n == 6000 and pooled.mean == pytest.approx(np.concatenate(parts).mean(), abs=1e-12)
        assert pooled.stderr == pytest.approx(np.sqrt(sum((e.n * e.stderr) ** 2 for e in each)) / 6000, rel=1e-12)
        z.append(pooled.mean / pooled.stderr)
    assert abs(np.std(z) - 1.0) < 4 * 0.05
    # chains whose means differ by 100 SEs: the spread between them is not counted as samples
    apart = pooled_mean_stderr([np.random.default_rng(1).normal(0, 1, 2000), np.random.default_rng(2).normal(5, 1, 2000)])
    assert apart.tau_int >= 1.0 - 1e-12 and apart.n / apart.tau_int <= 4000 * (1 + 1e-12)
    other = _ar1(0.8, 6000, 5000)
    test = two_sample_ks(parts, other)
    assert test.effective_sizes == (sum(c.size / integrated_autocorrelation_time(c) for c in parts),
                                    other.size / integrated_autocorrelation_time(other))
    assert test.statistic == two_sample_ks(np.concatenate(parts), other).statistic


def test_chains_spread_sees_one_chain_away_from_the_others():
    """Independent white-noise chains of one law: the largest |z| of one of three chains against
    the other two exceeds 3 in about 3 × 0.27 % of sets (1.6 of 200 expected; more than 6 has a
    probability below 0.5 %); one chain shifted by 10 of its SEs stands out."""
    from sibm.statistics import chains_spread

    rng = np.random.default_rng(11)
    spreads = [chains_spread([rng.normal(size=500) for _ in range(3)]) for _ in range(200)]
    assert sum(s > 3 for s in spreads) <= 6
    assert chains_spread([rng.normal(size=500)]) == 0.0
    broken = [rng.normal(size=500), np.append(rng.normal(size=499), np.nan)]
    assert np.isnan(chains_spread(broken)) and np.isnan(chains_spread(broken[::-1]))
    parts = [rng.normal(size=500) for _ in range(3)]
    parts[1] = parts[1] + 10 / np.sqrt(500)
    assert chains_spread(parts) > 6


def test_effective_samples_is_the_smaller_n_over_tau_and_flags_a_series_of_few_tau():
    """AR(1) with φ = 0.9 has τ_int = 19: 4000 samples are 210 effective ones, 400 are 21. A series
    of 4 correlation times (φ = 0.999, τ_int = 1999, n = 8000) stays below MIN_EFFECTIVE_SAMPLES.
    An anticorrelated series (φ = −0.9, τ_int = 0.05) is given τ_int = 1, so it counts as the
    samples it has; a constant one, whose SE 0 is exact, as infinitely many."""
    from sibm.statistics import MIN_EFFECTIVE_SAMPLES, compare

    long, short = _ar1(0.9, 4000, 300), _ar1(0.9, 400, 301)
    c = compare(long, short)
    assert c.effective_samples == c.b.n / c.b.tau_int < c.a.n / c.a.tau_int
    assert 150 < c.a.n / c.a.tau_int < 300 and 10 < c.effective_samples < 40
    slow = [compare(_ar1(0.999, 8000, 400 + k), long) for k in range(10)]
    assert all(s.effective_samples < MIN_EFFECTIVE_SAMPLES for s in slow)
    anti = compare(_ar1(-0.9, 400, 500), _ar1(-0.9, 400, 501))
    assert anti.a.tau_int == 1.0 and anti.effective_samples == 400
    constant = compare(np.full(30, 2.0), np.full(30, 2.0))
    assert constant.effective_samples == np.inf and constant.z == 0


def test_exponential_relaxation_recovers_tau_within_its_standard_error():
    """Noiseless: τ, y_∞ and y₀ exact. With AR(1) noise (τ_int = (1 + φ)/(1 − φ) = 19 samples) on a
    relaxation of τ = 150 over 2000 time units, 100 series give (τ̂ − τ)/SE and (ŷ_∞ − y_∞)/SE of mean 0
    (± 0.1) and spread 1 (± 0.07): the SE counts the correlated residuals by their effective number (a
    √2 error, another τ_int convention, would fail)."""
    from sibm.statistics import exponential_relaxation

    t = np.arange(4000) * 0.5
    exact = exponential_relaxation(t, 40 + 10 * np.exp(-t / 150.0))
    assert np.allclose((exact.tau, exact.final, exact.initial), (150.0, 40.0, 50.0), rtol=1e-8)
    phi = 0.9
    z = []
    for k in range(100):
        fit = exponential_relaxation(t, 40 + 10 * np.exp(-t / 150.0) + np.sqrt(1 - phi**2) * _ar1(phi, t.size, 300 + k))
        z.append(((fit.tau - 150.0) / fit.tau_stderr, (fit.final - 40.0) / fit.final_stderr))
    z = np.asarray(z)
    assert np.all(np.abs(z.mean(axis=0)) < 4 * 0.1)
    assert np.all(np.abs(z.std(axis=0) - 1.0) < 4 * 0.07)


def test_relaxed_after_leaves_no_measurable_transient():
    """One slow mode relaxing from 30 sd off: an AR(1) series (φ = e^{−Δt/τ}, τ = 50 samples) started
    there. The criterion falls after ln(30) τ and well before the end; over 40 series the means after it
    sit on the limit 0 (within 4 of their standard errors across the series), while the means of whole
    series sit 30τ/n = 0.25 high, which that test sees. A series that does not relax is refused."""
    from sibm.statistics import relaxed_after

    n, tau = 6000, 50.0
    phi = np.exp(-1 / tau)
    t = np.arange(n, dtype=float)
    after_means, whole_means, starts = [], [], []
    for k in range(40):
        y = _ar1(phi, n, 500 + k) * np.sqrt(1 - phi**2)  # unit variance
        y += 30 * phi ** t  # the deterministic offset decays as e^{−t/τ} along with the noise's memory
        after = relaxed_after(t, y)
        after_means.append(y[t >= after].mean())
        whole_means.append(y.mean())
        starts.append(after)
    assert np.log(30) * tau < min(starts) and max(starts) < n / 2
    for means, biased in ((after_means, False), (whole_means, True)):
        z = np.mean(means) / (np.std(means, ddof=1) / np.sqrt(len(means)))
        assert (z > 4) if biased else (abs(z) < 4)
    assert relaxed_after(t, y, minimum=5000.0) == 5000.0
    with pytest.raises(ValueError, match="not relaxed"):
        relaxed_after(t, 10 * np.exp(-t / 1e5))


def test_equilibration_time_is_the_configs_for_monte_carlo_and_the_relaxation_for_dynamics():
    """sibm.io.equilibration_time: Monte Carlo averages after output.equilibration whatever the
    series does; a dynamic run after relaxed_after of its radius, at least output.equilibration."""
    from sibm.config import parse_config
    from sibm.io import equilibration_time
    from sibm.statistics import relaxed_after

    n, tau = 4000, 50.0
    phi = np.exp(-1 / tau)
    t = np.arange(n, dtype=float)
    series = {"time": t, "radius": 40 + _ar1(phi, n, 7) * np.sqrt(1 - phi**2) + 30 * phi**t}
    config = lambda scheme, after: parse_config({"time": {"scheme": scheme, "steps": n},  # noqa: E731
                                                 "output": {"equilibration": after}})
    assert equilibration_time(config("mc", 100.0), series) == 100.0
    relaxed = relaxed_after(t, series["radius"])
    assert 100.0 < relaxed < n / 2
    assert equilibration_time(config("explicit", 100.0), series) == relaxed
    assert equilibration_time(config("explicit", 3000.0), series) == 3000.0
    with pytest.raises(ValueError, match="not relaxed"):
        equilibration_time(config("explicit", 0.0), {"time": t, "radius": 10 * np.exp(-t / 1e5)})


def test_relaxation_stderr_is_the_spread_of_the_means_of_short_series():
    """AR(1) series of 10 τ (φ = e^{−1/τ}): the formula matches the spread of the means over 300
    series (within 4 SE of that spread), while mean_stderr's autocorrelation estimate from series so
    short comes out low on average."""
    from sibm.statistics import relaxation_stderr

    tau, n = 100.0, 1000
    phi = np.exp(-1 / tau)
    means, formula, estimated = [], [], []
    for k in range(300):
        y = _ar1(phi, n, 900 + k)
        means.append(y.mean())
        formula.append(relaxation_stderr(y, tau, 1.0))
        estimated.append(mean_stderr(y).stderr)
    spread = np.std(means, ddof=1)
    spread_se = spread / np.sqrt(2 * (len(means) - 1))
    assert abs(np.sqrt(np.mean(np.square(formula))) - spread) < 4 * spread_se
    assert np.sqrt(np.mean(np.square(estimated))) < spread - 4 * spread_se
    with pytest.raises(ValueError):
        relaxation_stderr(means, 0.0, 1.0)


def test_relaxation_stderr_with_the_known_variance_holds_on_series_of_few_tau():
    """AR(1) series of 2.5 τ: with the equilibrium variance 1/(1 − φ²) given (as a Monte Carlo
    reference gives it) the formula is the spread of the means over 400 series, within 4 SE of that
    spread; with each series' own variance it comes out low."""
    from sibm.statistics import relaxation_stderr

    tau, n = 100.0, 250
    phi = np.exp(-1 / tau)
    series = [_ar1(phi, n, 2000 + k) for k in range(400)]
    spread = np.std([y.mean() for y in series], ddof=1)
    spread_se = spread / np.sqrt(2 * (len(series) - 1))
    known = relaxation_stderr(series[0], tau, 1.0, variance=1 / (1 - phi**2))
    own = np.sqrt(np.mean([relaxation_stderr(y, tau, 1.0) ** 2 for y in series]))
    assert abs(known - spread) < 4 * spread_se
    assert own < spread - 4 * spread_se
    with pytest.raises(ValueError, match="variance"):
        relaxation_stderr(series[0], tau, 1.0, variance=-1.0)
