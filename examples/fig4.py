"""Fig. 4: the vesicle's equilibrium radius against the number of solutes N_p, from run folders
(Monte Carlo references or SIBM runs of the Table 1 configs), against (4.19), against (4.19) moved
out by a wall of effective thickness d (R(R − d) = R₀², docs/theory.md), and the paper's points
(Table 1, drawn only at Table 2's σ and T); and a Markdown table of the same.

Run: ``python examples/fig4.py runs/table1_np50_mc runs/table1_np100_mc ... --wall-offset 15.0
--out fig4.png`` (seconds). Each run's mean radius (enclosed volume) and its SE are taken after
the run's ``output.equilibration`` (Monte Carlo) or, for a dynamic run, after its volume has relaxed
(`sibm.io.equilibration_time`, as examples/fig56.py and fig8.py).
"""

import argparse
from pathlib import Path

import numpy as np

from sibm import io, theory, units
from sibm.config import load_config
from sibm.statistics import mean_stderr

PAPER_TABLE_1 = {50: 70.7333, 100: 99.1332, 200: 137.8191, 300: 169.8998}  # N_p: R_simulation (nm)


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("runs", nargs="+", help="run folders of vesicles with solutes")
    parser.add_argument("--wall-offset", type=float, default=15.0, help="d, nm (measured 15.0 = 1.93c at c = 7.8 nm)")
    parser.add_argument("--out", default="fig4.png")
    args = parser.parse_args()
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    points, sigma, kT = [], None, None
    for folder in map(Path, args.runs):
        config = load_config(folder / io.CONFIG)
        if not config.membrane.enabled or config.solutes.count == 0:
            raise SystemExit(f"{folder}: not a vesicle with solutes")
        if sigma is not None and (config.membrane.sigma, config.kT) != (sigma, kT):
            raise SystemExit(f"{folder}: σ or T differs from the other runs; one curve needs one σ and T")
        sigma, kT = config.membrane.sigma, config.kT
        series = io.read_series(folder)
        try:
            after = io.equilibration_time(config, series)
        except ValueError as error:
            raise SystemExit(f"{folder}: {error}") from None
        radius = io.equilibrated_series(series, after)["radius"]
        points.append((config.solutes.count, mean_stderr(radius), config.time.scheme))
    points.sort(key=lambda p: p[0])
    d = args.wall_offset
    paper = sigma == units.SURFACE_TENSION and kT == units.BOLTZMANN * units.TEMPERATURE  # Table 2's σ and T
    print("| N_p | scheme | R (nm) | (4.19) | wall offset d | (R − offset)/SE | paper |")
    print("|---|---|---|---|---|---|---|")
    for n, est, scheme in points:
        hard = float(theory.equilibrium_radius(n, kT, sigma))
        soft = float(theory.offset_wall_radius(hard, d))
        print(f"| {n} | {scheme} | {est.mean:.2f} ± {est.stderr:.2f} | {hard:.2f} | {soft:.2f} | {(est.mean - soft) / est.stderr:+.1f} | "
              f"{f'{PAPER_TABLE_1[n]:.2f}' if paper and n in PAPER_TABLE_1 else '–'} |")
    n = np.linspace(1, 1.1 * max(max(p[0] for p in points), 300 if paper else 0), 200)
    fig, ax = plt.subplots(figsize=(6.5, 4.2))
    ax.plot(n, theory.equilibrium_radius(n, kT, sigma), "k-", lw=1, label="(4.19)")
    ax.plot(n, theory.offset_wall_radius(theory.equilibrium_radius(n, kT, sigma), d), "C0--", lw=1,
            label=f"(4.19), wall offset d = {d:g} nm")
    for scheme, style, color in (("mc", "o", "C3"), ("explicit", "^", "C0"), ("implicit", "v", "C4")):
        ours = [p for p in points if p[2] == scheme]
        if ours:
            ax.errorbar([p[0] for p in ours], [p[1].mean for p in ours], yerr=[p[1].stderr for p in ours], fmt=style,
                        capsize=3, color=color, label=f"{'Monte Carlo' if scheme == 'mc' else 'SIBM, ' + scheme} (mean ± SE)")
    if paper:
        ax.plot(list(PAPER_TABLE_1), list(PAPER_TABLE_1.values()), "s", mfc="none", color="C2", label="paper, Table 1")
    ax.set(xlabel="N_p", ylabel="R (nm), from the enclosed volume",
           title=f"Fig. 4: equilibrium radius against N_p (σ = {sigma:g} amu ns⁻²)")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(args.out, dpi=110)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
