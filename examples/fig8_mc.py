"""Fig. 8 from a dimer stiffness sweep (docs/validation/dimers.md): the sweep's mean radius ± SE
against the stiffness, with the dimer theory for the hard wall and for the wall of effective
thickness d that the monomer reference measured (R(R − d) = R₀², docs/theory.md), and a Markdown
table of both.

Run: ``python examples/fig8_mc.py SWEEP_DIR --wall-offset 15.0 --out fig8_mc.png`` (seconds), for
instance on the Monte Carlo sweep of docs/validation/dimers162_mc.toml.
"""

import argparse
import json
import tomllib
from pathlib import Path

import numpy as np

from sibm import sweep, theory
from sibm.config import parse_config


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("sweep_dir")
    parser.add_argument("--wall-offset", type=float, default=15.0, help="d, nm (the monomer reference's)")
    parser.add_argument("--out", default="fig8_mc.png")
    args = parser.parse_args()
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    folder = Path(args.sweep_dir)
    config = parse_config(tomllib.loads(sweep.read_spec(folder)["config"]))
    rows = json.loads((folder / sweep.RESULTS_JSON).read_text())["by_value"]
    rows = sorted((r for r in rows if "radius.mean" in r), key=lambda r: r["solutes.spring_k"])
    n, kT, sigma, d = config.solutes.count, config.kT, config.membrane.sigma, args.wall_offset
    length = theory.fig8_length(n, kT, sigma)
    axis = lambda K: theory.dimer_stiffness_axis(K, kT, length)  # noqa: E731
    print(f"{n // 2} dimers, σ = {sigma:g}, ℓ = {length:.1f} nm, d = {d:g} nm")
    print("| K (amu ns⁻²) | log₁₀(½Kℓ²/(3/2 k_BT)) | R (nm) | hard wall | wall offset d | (R − offset)/SE |")
    print("|---|---|---|---|---|---|")
    for r in rows:
        K = r["solutes.spring_k"]
        hard = theory.dimer_equilibrium_radius(n // 2, K, kT, sigma)
        soft = theory.dimer_equilibrium_radius(n // 2, K, kT, sigma, wall_offset=d)
        print(f"| {K:.4g} | {axis(K):.2f} | {r['radius.mean']:.2f} ± {r['radius.stderr']:.2f} | {hard:.2f} | {soft:.2f} | "
              f"{(r['radius.mean'] - soft) / r['radius.stderr']:+.1f} |")
    K = np.geomspace(rows[0]["solutes.spring_k"] / 10, rows[-1]["solutes.spring_k"] * 10, 120)
    fig, ax = plt.subplots(figsize=(7, 4.2))
    ax.errorbar([axis(r["solutes.spring_k"]) for r in rows], [r["radius.mean"] for r in rows],
                yerr=[r["radius.stderr"] for r in rows], fmt="o", capsize=3, color="C3",
                label=f"{'Monte Carlo' if config.time.scheme == 'mc' else 'SIBM'} (mean ± SE)")
    ax.plot([axis(k) for k in K], [theory.dimer_equilibrium_radius(n // 2, k, kT, sigma) for k in K], "k-", lw=1,
            label="theory, hard wall")
    ax.plot([axis(k) for k in K], [theory.dimer_equilibrium_radius(n // 2, k, kT, sigma, wall_offset=d) for k in K],
            "C0--", lw=1, label=f"theory, wall offset d = {d:g} nm")
    ax.set(xlabel=f"log₁₀(½Kℓ²/(3/2 k_BT)), ℓ = {length:.1f} nm", ylabel="R (nm)",
           title=f"{folder.name}: {n // 2} dimers", )
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(args.out, dpi=110)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
