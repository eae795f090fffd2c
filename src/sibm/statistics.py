"""Means and standard errors of correlated time series (NumPy; used at the edges, not in the step)."""

from typing import NamedTuple, Optional

import numpy as np


class SeriesEstimate(NamedTuple):
    mean: float
    stderr: float
    tau_int: float  # integrated autocorrelation time, in samples
    n: int


def autocorrelation(x) -> np.ndarray:
    """Normalized autocorrelation ρ(t), t = 0…n−1, of a 1-D series (FFT, zero padded)."""
    x = np.asarray(x, dtype=float)
    n = x.size
    d = x - x.mean()
    f = np.fft.rfft(d, 2 * n)
    acov = np.fft.irfft(f * np.conj(f))[:n] / n
    if acov[0] == 0:
        return np.ones(n) if n else acov
    return acov / acov[0]


def integrated_autocorrelation_time(x, window_factor: float = 5.0) -> float:
    """τ_int = 1 + 2 Σ_{t=1}^{M} ρ(t) with Sokal's automatic window, the smallest M ≥ c τ_int(M);
    at least 1.

    Why the floor: on a short series the sample ρ(t) scatter by about 1/√n around 0. When their
    first terms happen to be negative, the window closes at once on a τ_int well below 1. On
    uncorrelated series of 66 values the median estimate was 0.72, and |mean/SE| > 1.96 came out
    in 14.5 % of them rather than about 5 % (the 2000 series of ``tests/test_statistics.py``); with
    the floor the test passes. The
    series here are sampled from reversible dynamics, whose autocorrelations are positive, or
    from Markov chains. Where a chain really is anticorrelated, the floor only makes its SE
    conservative."""
    rho = autocorrelation(x)
    if rho.size < 2:
        return 1.0
    tau = 2.0 * np.cumsum(rho) - 1.0  # τ_int(M) for M = 0, 1, …
    m = np.arange(rho.size)
    ok = m >= window_factor * tau
    window = int(np.argmax(ok)) if ok.any() else rho.size - 1
    return float(max(tau[window], 1.0))


def mean_stderr(x) -> SeriesEstimate:
    """Mean of a series and its standard error √(Var · τ_int / n) from the series' own autocorrelation."""
    x = np.asarray(x, dtype=float)
    if x.ndim != 1 or x.size < 2:
        raise ValueError(f"need a 1-D series of at least 2 values, got shape {x.shape}")
    tau = integrated_autocorrelation_time(x)
    return SeriesEstimate(float(x.mean()), float(np.sqrt(x.var() * tau / x.size)), tau, x.size)


def chains(x) -> list:
    """A series, or a list or tuple of independent chains (1-D series) of one law, as a list of
    1-D float arrays."""
    if isinstance(x, (list, tuple)) and x and np.ndim(x[0]) == 1:
        return [np.asarray(c, dtype=float) for c in x]
    return [np.asarray(x, dtype=float)]


def pooled_mean_stderr(x) -> SeriesEstimate:
    """Mean and SE of independent chains of one law taken as one sample (:func:`chains`): the mean
    of all their records, and SE = √(Σ nᵢ² SEᵢ²) / Σ nᵢ with each chain's SE from its own
    autocorrelation (:func:`mean_stderr`; the chains' errors are independent). τ_int is n SE² over
    the within-chain variance Σ nᵢ Varᵢ / n, so it is the Varᵢ-weighted mean of the chains' τᵢ (at
    least 1, as each is): the spread between chains' means does not count as samples. One chain
    gives :func:`mean_stderr` itself."""
    parts = chains(x)
    estimates = [mean_stderr(c) for c in parts]
    if len(estimates) == 1:
        return estimates[0]
    n = sum(e.n for e in estimates)
    stderr = float(np.sqrt(sum((e.n * e.stderr) ** 2 for e in estimates)) / n)
    within = sum(c.size * c.var() for c in parts) / n
    tau = float(n * stderr**2 / within) if within > 0 else 1.0
    return SeriesEstimate(float(np.concatenate(parts).mean()), stderr, tau, n)


def fewest_effective_samples(x) -> float:
    """The smallest nᵢ/τ_int,ᵢ over independent chains (:func:`chains`; infinite for a constant
    chain): each chain's own SE is trusted only from :data:`MIN_EFFECTIVE_SAMPLES` on, pooled or not."""
    return min(np.inf if c.var() == 0 else c.size / integrated_autocorrelation_time(c) for c in chains(x))



def relaxation_stderr(x, tau: float, interval: float, variance: Optional[float] = None) -> float:
    """Standard error of the mean of the n samples ``x`` (``interval`` apart) if their
    autocorrelation is φ^|i−j|, φ = e^{−interval/τ} (an Ornstein–Uhlenbeck mode sampled at that
    interval): exactly √((Var/n)[(1 + φ)/(1 − φ) − 2φ(1 − φⁿ)/(n(1 − φ)²)]). With τ the measured
    relaxation time of the same observable (Onsager's regression: a small perturbation decays as
    the equilibrium fluctuations do) it does not need the series to be long against τ, which the
    autocorrelation estimate of :func:`mean_stderr` does (it comes out low when the series spans
    few τ). Var is ``variance`` where the equilibrium variance is known (a Monte Carlo
    reference's), else the series' own, which also runs low on a series of few τ."""
    x = np.asarray(x, dtype=float)
    if x.ndim != 1 or x.size < 2:
        raise ValueError(f"need a 1-D series of at least 2 values, got shape {x.shape}")
    if not (tau > 0 and interval > 0):
        raise ValueError(f"tau = {tau!r}, interval = {interval!r}: must be positive")
    if variance is not None and not variance >= 0:
        raise ValueError(f"variance = {variance!r}: must be ≥ 0")
    n, phi = x.size, np.exp(-interval / tau)
    factor = (1 + phi) / (1 - phi) - 2 * phi * (1 - phi**n) / (n * (1 - phi) ** 2)
    return float(np.sqrt((x.var() if variance is None else variance) * factor / n))


def difference_z(a: SeriesEstimate, b: SeriesEstimate) -> float:
    """(mean_a − mean_b)/√(SE_a² + SE_b²): 0 for equal means with no error, ±∞ for unequal ones,
    NaN where a mean or an SE is (a series with a non-finite record)."""
    if np.isnan([a.mean, b.mean, a.stderr, b.stderr]).any():
        return float("nan")
    spread = np.hypot(a.stderr, b.stderr)
    if spread > 0:
        return float((a.mean - b.mean) / spread)
    return 0.0 if a.mean == b.mean else float(np.copysign(np.inf, a.mean - b.mean))


def chains_spread(x) -> float:
    """Do independent chains (:func:`chains`) sample one law? The largest |z| of one chain's
    mean against the other chains pooled (:func:`pooled_mean_stderr`), 0 for one chain, NaN when
    any chain's is (a non-finite record)."""
    parts = chains(x)
    z = [abs(difference_z(mean_stderr(chain), pooled_mean_stderr(parts[:i] + parts[i + 1:])))
         for i, chain in enumerate(parts)] if len(parts) > 1 else [0.0]
    return float("nan") if any(np.isnan(z)) else max(z)


class TwoSampleTest(NamedTuple):
    statistic: float  # Kolmogorov–Smirnov D = sup |F_a − F_b|
    p_value: float  # from the effective sample sizes n/τ_int
    effective_sizes: tuple


def two_sample_ks(a, b) -> TwoSampleTest:
    """Kolmogorov–Smirnov test that two correlated series sample one law: D is the usual
    statistic, and Kolmogorov's asymptotic law of √n_e D is applied with n_e = n_a n_b/(n_a + n_b)
    of the effective sizes n/τ_int (a correlated series carries about that many independent draws).
    Either side may be independent chains (:func:`chains`): D of all their records, and the sum
    of the chains' effective sizes."""
    from scipy.stats import kstwobign

    sizes = tuple(sum(c.size / integrated_autocorrelation_time(c) for c in chains(x)) for x in (a, b))
    a, b = (np.concatenate(chains(x)) for x in (a, b))
    sa, sb = np.sort(a), np.sort(b)
    grid = np.concatenate([sa, sb])
    D = float(np.max(np.abs(np.searchsorted(sa, grid, side="right") / sa.size
                            - np.searchsorted(sb, grid, side="right") / sb.size)))
    n_e = sizes[0] * sizes[1] / (sizes[0] + sizes[1])
    return TwoSampleTest(D, float(kstwobign.sf(np.sqrt(n_e) * D)), sizes)


MIN_EFFECTIVE_SAMPLES = 100.0
"""The fewest effective samples n/τ_int a series needs before its autocorrelation SE (and so z) is
trusted (`sibm compare`). The estimate of τ_int with Sokal's window M = 5τ has a relative variance
of about 2(2M + 1)/n ≈ 20τ/n (Sokal 1997), ±45 % at n = 100τ, ±22 % on the SE; and a series of
few relaxation times cannot show its slow correlations at all, so its SE comes out low: the
642-vertex vesicle's R_V at n/τ_int = 8 had an SE of 0.49 nm where the relaxation time (τ_V ≈ 2e4
ns) gives 2.7 nm (docs/stability.md)."""


class Comparison(NamedTuple):
    a: SeriesEstimate
    b: SeriesEstimate
    z: float  # (mean_a − mean_b) / √(SE_a² + SE_b²)
    ks: TwoSampleTest

    @property
    def effective_samples(self) -> float:
        """The smaller n/τ_int of the two series (τ_int ≥ 1, so never more samples than a series
        has), infinite for a constant series (its SE, 0, is exact): z and the KS p-value mean
        little below :data:`MIN_EFFECTIVE_SAMPLES`."""
        return min(np.inf if e.stderr == 0 else e.n / e.tau_int for e in (self.a, self.b))


def compare(a, b) -> Comparison:
    """Do two correlated series sample one law? Their means with autocorrelation-corrected SEs, the
    difference in combined SEs, and the effective-size Kolmogorov–Smirnov test (docs/mc.md).
    Either side may be a list of independent chains of its law (:func:`pooled_mean_stderr`)."""
    ea, eb = pooled_mean_stderr(a), pooled_mean_stderr(b)
    return Comparison(ea, eb, difference_z(ea, eb), two_sample_ks(a, b))


def _paired(t, y):
    t, y = np.asarray(t, dtype=float), np.asarray(y, dtype=float)
    if t.ndim != 1 or t.shape != y.shape or t.size < 10:
        raise ValueError(f"need two 1-D series of one length ≥ 10, got shapes {t.shape} and {y.shape}")
    return t, y


class Relaxation(NamedTuple):
    tau: float  # relaxation time, in the unit of t
    tau_stderr: float
    final: float  # y_∞
    final_stderr: float
    initial: float  # the fit's y at t[0]


def exponential_relaxation(t, y) -> Relaxation:
    """Least-squares fit of y(t) = y_∞ + (y₀ − y_∞) exp(−(t − t₀)/τ) to a relaxing, fluctuating series
    (a vesicle's volume relaxing to its osmotic equilibrium, docs/validation/table1.md). The
    standard errors are the fit's, scaled by √τ_int of its residuals: a correlated series carries
    about n/τ_int independent residuals."""
    from scipy.optimize import curve_fit

    t, y = _paired(t, y)
    s = t - t[0]
    tail = y[2 * y.size // 3:].mean()
    # first guess of τ: when the running offset from the tail's mean first falls below 1/e of its start
    smooth = np.convolve(y - tail, np.ones(max(1, y.size // 50)) / max(1, y.size // 50), mode="same")
    below = np.abs(smooth) < np.abs(smooth[0]) / np.e
    guess = s[int(np.argmax(below))] if below.any() and np.argmax(below) > 0 else s[-1] / 10

    def model(s, final, initial, tau):
        return final + (initial - final) * np.exp(-s / tau)

    p, cov = curve_fit(model, s, y, p0=(tail, y[: max(1, y.size // 100)].mean(), max(guess, s[1])),
                       bounds=([-np.inf, -np.inf, s[1] / 10], [np.inf, np.inf, 100 * s[-1]]))
    inflation = integrated_autocorrelation_time(y - model(s, *p))
    err = np.sqrt(np.diag(cov) * inflation)
    return Relaxation(float(p[2]), float(err[2]), float(p[0]), float(err[0]), float(p[1]))


def relaxed_after(t, y, minimum: float = 0.0) -> float:
    """The equilibration criterion of a relaxing run (docs/validation/table1.md): the first time y
    crosses the mean of its second half, from the side where it started, plus five integrated
    autocorrelation times of the rest (in the unit of t), or ``minimum`` if later. Meant for one slow
    mode whose relaxation and fluctuations share a time scale (a vesicle's volume): at the crossing the
    offset is about one fluctuation, and five times later e⁻⁵ of it. A run that does not cross it in
    its first half has not relaxed: ValueError."""
    t, y = _paired(t, y)
    final = y[y.size // 2:].mean()
    crossed = np.flatnonzero(np.sign(y - final) != np.sign(y[0] - final))
    if crossed.size == 0 or crossed[0] >= y.size // 2:
        raise ValueError(f"the series never reaches the mean of its second half ({final:.6g}) in its first half: "
                         "not relaxed; run it longer")
    i = int(crossed[0])
    after = t[i] + 5 * integrated_autocorrelation_time(y[i:]) * (t[-1] - t[0]) / (t.size - 1)
    return max(float(minimum), float(after))
