"""Fig. 8 from a dimer stiffness sweep (docs/validation/dimers.md): each point's mean radius ± SE
against the stiffness, with the dimer theory for the hard wall and for the wall of effective
thickness d that the monomer reference measured (R(R − d) = R₀², docs/theory.md), optionally a
reference sweep of the same config (its Monte Carlo version) as a second marker, and a Markdown
table of all of them.

Run: ``python examples/fig8.py SWEEP_DIR [--reference MC_SWEEP_DIR] --wall-offset 15.0 --out fig8.png``
(seconds). A point of a dynamic (SIBM) sweep is averaged from where its radius has relaxed
(`sibm.statistics.relaxed_after`, at least its ``output.equilibration``); a Monte Carlo point after
its ``output.equilibration``. Points that have not finished are left out and named.
"""

import argparse
import tomllib
from pathlib import Path

import numpy as np

from sibm import io, sweep, theory
from sibm.config import load_config, parse_config
from sibm.statistics import compare, mean_stderr, relaxed_after


def sweep_radii(folder: Path) -> dict:
    """{K: (radius series after equilibration, averaged-after time)} of a sweep's finished points."""
    spec = sweep.read_spec(folder)
    out = {}
    for point in spec["points"]:
        run = folder / sweep.RUNS / point["name"]
        if sweep.point_state(run) != "done":
            print(f"{run}: not finished ({sweep.point_state(run)}), left out")
            continue
        config = load_config(run / io.CONFIG)
        series = io.read_trajectory(run)[0]
        after = config.output.equilibration
        if config.time.scheme != "mc":
            try:
                after = relaxed_after(series["time"], series["radius"], after)
            except ValueError as error:
                print(f"{run}: {error}; left out")
                continue
        out[config.solutes.spring_k] = (io.equilibrated_series(series, after)["radius"], after)
    return out


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("sweep_dir")
    parser.add_argument("--reference", help="a sweep of the same config and values (its Monte Carlo version)")
    parser.add_argument("--wall-offset", type=float, default=15.0, help="d, nm (the monomer reference's)")
    parser.add_argument("--out", default="fig8.png")
    args = parser.parse_args()
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    folder = Path(args.sweep_dir)
    config = parse_config(tomllib.loads(sweep.read_spec(folder)["config"]))
    n, kT, sigma, d = config.solutes.count, config.kT, config.membrane.sigma, args.wall_offset
    length = theory.fig8_length(n, kT, sigma)
    axis = lambda K: theory.dimer_stiffness_axis(K, kT, length)  # noqa: E731
    label = lambda c: "Monte Carlo" if c.time.scheme == "mc" else "SIBM"  # noqa: E731
    ours = sweep_radii(folder)
    if not ours:
        raise SystemExit(f"{folder}: no finished point")
    reference = sweep_radii(Path(args.reference)) if args.reference else {}
    ref_label = label(parse_config(tomllib.loads(sweep.read_spec(Path(args.reference))["config"]))) if args.reference else ""
    print(f"{n // 2} dimers, σ = {sigma:g}, ℓ = {length:.1f} nm, d = {d:g} nm")
    print(f"| K (amu ns⁻²) | log₁₀(½Kℓ²/(3/2 k_BT)) | R, {label(config)} (nm) | averaged after | "
          f"R, {ref_label or 'reference'} (nm) | z | hard wall | wall offset d | (R − offset)/SE |")
    print("|---|---|---|---|---|---|---|---|---|")
    fig, ax = plt.subplots(figsize=(7, 4.2))
    for marker, color, points, name in (("o", "C3", ours, label(config)), ("s", "C2", reference, ref_label)):
        if points:
            Ks = sorted(points)
            estimates = [mean_stderr(points[K][0]) for K in Ks]
            ax.errorbar([axis(K) for K in Ks], [e.mean for e in estimates], yerr=[e.stderr for e in estimates],
                        fmt=marker, capsize=3, color=color, mfc="none" if marker == "s" else color,
                        label=f"{name} (mean ± SE)")
    for K in sorted(ours):
        R = mean_stderr(ours[K][0])
        hard = theory.dimer_equilibrium_radius(n // 2, K, kT, sigma)
        soft = theory.dimer_equilibrium_radius(n // 2, K, kT, sigma, wall_offset=d)
        ref, z = "–", "–"
        if K in reference:
            c = compare(ours[K][0], reference[K][0])
            ref, z = f"{c.b.mean:.2f} ± {c.b.stderr:.2f}", f"{c.z:+.1f}"
        print(f"| {K:.4g} | {axis(K):.2f} | {R.mean:.2f} ± {R.stderr:.2f} | {ours[K][1]:.4g} | {ref} | {z} | "
              f"{hard:.2f} | {soft:.2f} | {(R.mean - soft) / R.stderr:+.1f} |")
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
