"""Fig. 8 from a dimer stiffness sweep (docs/validation/dimers.md): each stiffness's mean radius ± SE
against K, with the dimer theory for the hard wall and for the wall of effective thickness d that
the monomer reference measured (R(R − d) = R₀², docs/theory.md), optionally a reference sweep of
the same config (its Monte Carlo version) as a second marker, and a Markdown table of all of them.

Run: ``python examples/fig8.py SWEEP_DIR [--reference MC_SWEEP_DIR [--tau NS]] --wall-offset 15.0 --out fig8.png``
(seconds). Each point is averaged after `sibm.io.equilibration_time` (a dynamic run: where its radius
has relaxed; Monte Carlo: its ``output.equilibration``); the seeds of one K are averaged with equal
weights (SE = √ΣSE²/n). Points that have not finished or not relaxed are left out and named. With
``--tau`` each point also gets the SE its mean has if R relaxes as e^{−t/τ} with the reference's
variance (`sibm.statistics.relaxation_stderr`): the autocorrelation estimate runs low on runs of few τ.
"""

import argparse
import tomllib
from pathlib import Path
from typing import NamedTuple

import numpy as np

from sibm import io, sweep, theory
from sibm.config import RunConfig, load_config, parse_config
from sibm.statistics import mean_stderr, relaxation_stderr


class Point(NamedTuple):
    mean: float
    stderr: float
    after: float  # the latest start of the averages over the seeds, ns
    seeds: int
    radii: list  # each seed's averaged radius series
    interval: float  # ns between records


def stderr_at(point: Point, tau: float, variance: float) -> float:
    """The SE of ``point``'s mean if R relaxes as e^{−t/τ} with the equilibrium variance ``variance``
    (`sibm.statistics.relaxation_stderr` per seed, combined as √ΣSE²/n)."""
    ses = [relaxation_stderr(r, tau, point.interval, variance=variance) for r in point.radii]
    return float(np.sqrt(np.sum(np.square(ses))) / len(ses))


def sweep_config(folder: Path) -> RunConfig:
    return parse_config(tomllib.loads(sweep.read_spec(folder)["config"]))


def sweep_radii(folder: Path) -> dict:
    """{K: Point} of a sweep's finished, relaxed runs, the seeds of one K combined."""
    by_k = {}
    for spec_point in sweep.read_spec(folder)["points"]:
        run = folder / sweep.RUNS / spec_point["name"]
        state = sweep.point_state(run)
        if state != "done":
            print(f"{run}: {state}, left out")
            continue
        config = load_config(run / io.CONFIG)
        series = io.read_series(run)
        try:
            after = io.equilibration_time(config, series)
        except ValueError as error:
            print(f"{run}: {error}; left out")
            continue
        radius = np.asarray(io.equilibrated_series(series, after)["radius"])
        interval = float(series["time"][1] - series["time"][0])
        by_k.setdefault(config.solutes.spring_k, []).append((mean_stderr(radius), after, radius, interval))
    return {K: Point(float(np.mean([e.mean for e, *_ in runs])), float(np.sqrt(sum(e.stderr**2 for e, *_ in runs))) / len(runs),
                     max(a for _, a, *_ in runs), len(runs), [r for *_, r, _ in runs], runs[0][3])
            for K, runs in by_k.items()}


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("sweep_dir")
    parser.add_argument("--reference", help="a sweep of the same config and values (its Monte Carlo version)")
    parser.add_argument("--wall-offset", type=float, default=15.0, help="d, nm (the monomer reference's)")
    parser.add_argument("--tau", type=float, help="with --reference: also the SE of each point if its radius relaxes "
                        "as e^{−t/τ} (τ in ns) with the reference's variance, and z by it")
    parser.add_argument("--out", default="fig8.png")
    args = parser.parse_args()
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    folder = Path(args.sweep_dir)
    config = sweep_config(folder)
    n, kT, sigma, d = config.solutes.count, config.kT, config.membrane.sigma, args.wall_offset
    label = lambda c: "Monte Carlo" if c.time.scheme == "mc" else "SIBM"  # noqa: E731
    ours, reference, ref_label = sweep_radii(folder), {}, "reference"
    if not ours:
        raise SystemExit(f"{folder}: no finished point")
    if args.reference:
        ref_config = sweep_config(Path(args.reference))
        if (ref_config.solutes.count, ref_config.membrane.sigma, ref_config.kT) != (n, sigma, kT):
            raise SystemExit(f"{args.reference}: N_p, σ or T differs from {folder}'s; not a reference of it")
        reference, ref_label = sweep_radii(Path(args.reference)), label(ref_config)
    length = theory.fig8_length(n, kT, sigma)
    axis = lambda K: theory.dimer_stiffness_axis(K, kT, length)  # noqa: E731
    print(f"{n // 2} dimers, σ = {sigma:g}, ℓ = {length:.1f} nm, d = {d:g} nm")
    if args.tau is not None and not reference:
        raise SystemExit("--tau needs --reference (its variance of R)")
    at_tau = f" SE at τ = {args.tau:g} ns | z at it |" if args.tau is not None else ""
    print(f"| K (amu ns⁻²) | log₁₀(½Kℓ²/(3/2 k_BT)) | R, {label(config)} (nm) | averaged after (ns) | "
          f"R, {ref_label} (nm) | z |{at_tau} hard wall | wall offset d | (R − offset)/SE |")
    print("|---" * (9 + 2 * (args.tau is not None)) + "|")
    for K in sorted(ours):
        p = ours[K]
        hard = theory.dimer_equilibrium_radius(n // 2, K, kT, sigma)
        soft = theory.dimer_equilibrium_radius(n // 2, K, kT, sigma, wall_offset=d)
        ref, z, tau_columns = "–", "–", " – | – |" if args.tau is not None else ""
        if K in reference:
            r = reference[K]
            ref, z = f"{r.mean:.2f} ± {r.stderr:.2f}", f"{(p.mean - r.mean) / np.hypot(p.stderr, r.stderr):+.1f}"
            if args.tau is not None:
                se = stderr_at(p, args.tau, float(np.var(np.concatenate(r.radii))))
                tau_columns = f" {se:.2f} | {(p.mean - r.mean) / np.hypot(se, r.stderr):+.1f} |"
        print(f"| {K:.4g} | {axis(K):.2f} | {p.mean:.2f} ± {p.stderr:.2f} | {p.after:.4g} | {ref} | {z} |{tau_columns} "
              f"{hard:.2f} | {soft:.2f} | {(p.mean - soft) / p.stderr:+.1f} |")
    fig, ax = plt.subplots(figsize=(7, 4.2))
    for marker, color, points, name in (("o", "C3", ours, label(config)), ("s", "C2", reference, ref_label)):
        if points:
            Ks = sorted(points)
            ax.errorbar([axis(K) for K in Ks], [points[K].mean for K in Ks], yerr=[points[K].stderr for K in Ks],
                        fmt=marker, capsize=3, color=color, mfc="none" if marker == "s" else color,
                        label=f"{name} (mean ± SE)")
    K = np.geomspace(min(ours) / 10, max(ours) * 10, 120)
    ax.plot([axis(k) for k in K], [theory.dimer_equilibrium_radius(n // 2, k, kT, sigma) for k in K], "k-", lw=1,
            label="theory, hard wall")
    ax.plot([axis(k) for k in K], [theory.dimer_equilibrium_radius(n // 2, k, kT, sigma, wall_offset=d) for k in K],
            "C0--", lw=1, label=f"theory, wall offset d = {d:g} nm")
    ax.set(xlabel=f"log₁₀(½Kℓ²/(3/2 k_BT)), ℓ = {length:.1f} nm", ylabel="R (nm)",
           title=f"{folder.name}: {n // 2} dimers")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(args.out, dpi=110)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
