"""``sibm plot``: the figure that fits a run folder's experiment (matplotlib, PNG)."""

from pathlib import Path

import numpy as np

from sibm import io, theory
from sibm.config import load_config


def draw_vesicle(a, b, config, series, n_vertices: int, reference=None):
    """Radius (a) and volume (b) against time with (4.19), the soft wall's offset line R(R − 2c) =
    R₀², the exact equilibrium of a reference run (mean ± SE of a Monte Carlo run folder's radius
    after its equilibration), and the fitted volume relaxation against τ_V = R²/(4σP). Returns the
    fit (:func:`sibm.statistics.exponential_relaxation`), or None where none applies (dimers cut
    mid-run, a Monte Carlo run, too few records, a fit that does not converge: said in the panel)."""
    from sibm.statistics import exponential_relaxation, mean_stderr

    t, kT = series["time"], config.kT
    n, sigma = config.solutes.count, config.membrane.sigma
    lines = [(f"(4.19), N_p = {n}", theory.equilibrium_radius(n, kT, sigma) if n else np.nan, n)]
    if config.solutes.dimers:  # the dimers' theory at their K (hard wall, docs/theory.md), and the monomers'
        K = config.solutes.spring_k
        lines = [(f"{n // 2} dimers, K = {K:g}, hard wall", theory.dimer_equilibrium_radius(n // 2, K, kT, sigma)
                  if K > 0 else theory.equilibrium_radius(n, kT, sigma), None),
                 (f"(4.19), {n} monomers", theory.equilibrium_radius(n, kT, sigma), n)]
    a.plot(t, series["radius"], lw=0.8)
    b.plot(t, series["volume"], lw=0.8)
    for style, (label, R, count) in zip(("--", "-."), lines):
        a.axhline(R, ls=style, color="k", lw=0.8, label=f"{label}: {R:.1f} nm")
        b.axhline(4 * np.pi / 3 * R**3, ls=style, color="k", lw=0.8)
        if count is not None and not config.membrane.scale_entropy_correction:  # the literal model: the vertices push too
            R = theory.discrete_equilibrium_radius(count, n_vertices, kT, config.membrane.sigma)
            a.axhline(R, ls=":", color="C2", lw=0.8, label=f"with the {n_vertices} vertices' entropy, {label}: {R:.1f} nm")
            b.axhline(4 * np.pi / 3 * R**3, ls=":", color="C2", lw=0.8)
    if n and sigma > 0 and not config.solutes.dimers and config.confinement.kind == "membrane":
        R = float(theory.offset_wall_radius(lines[0][1], 2 * config.c))
        a.axhline(R, ls=":", color="C1", lw=0.8, label=f"(4.19) with the wall offset 2c: {R:.1f} nm")
    if reference is not None:
        ref_config = load_config(Path(reference) / io.CONFIG)
        ref_series = io.equilibrated_series(io.complete_series(reference), ref_config.output.equilibration)
        if "radius" not in ref_series or ref_series["radius"].size < 2:
            raise ValueError(f"--reference {str(reference)!r}: no vesicle radius recorded after its "
                             f"output.equilibration = {ref_config.output.equilibration:g}")
        ref = mean_stderr(ref_series["radius"])
        a.axhspan(ref.mean - ref.stderr, ref.mean + ref.stderr, color="C3", alpha=0.3,
                  label=f"{Path(reference).name}: {ref.mean:.2f} ± {ref.stderr:.2f} nm")
        b.axhspan(*(4 * np.pi / 3 * (ref.mean + s * ref.stderr) ** 3 for s in (-1, 1)), color="C3", alpha=0.3)
    if config.solutes.cut_time is not None:
        for ax in (a, b):
            ax.axvline(config.solutes.cut_time, color="C3", ls=":", label="springs cut")
    fit = None
    if config.solutes.cut_time is None and config.time.scheme != "mc" and n and sigma > 0 and t.size >= 10:
        try:
            fit = exponential_relaxation(t, series["volume"])
        except RuntimeError as error:  # scipy's curve_fit: no convergence
            b.set_title(f"no relaxation fit: {error}", fontsize=8)
    if fit is not None:
        tau_V, tau_D = theory.vesicle_relaxation_times(config, n_vertices, float(np.cbrt(3 * fit.final / (4 * np.pi))))
        coupled = "" if tau_D is None else f", with the solutes' diffusion {tau_D:.3g} ns"
        b.plot(t, fit.final + (fit.initial - fit.final) * np.exp(-(t - t[0]) / fit.tau), color="C1", lw=1)
        b.set_title(f"fit (orange): τ = {fit.tau:.3g} ± {fit.tau_stderr:.2g} ns;\ntheory: τ_V = R²/(4σP) = {tau_V:.3g} ns"
                    f"{coupled}", fontsize=8)
    a.set(xlabel="time (ns)", ylabel="effective radius (4.15) (nm)")
    b.set(xlabel="time (ns)", ylabel="volume (nm³)")
    a.legend(fontsize=8)
    return fit


def snapshot_picks(times, cut_time=None) -> list:
    """Indices of the snapshots :func:`plot_snapshots` draws: the first, the last, and with a cut
    inside the run the one nearest the cut and the one nearest halfway from it to the end."""
    picks = {0, len(times) - 1}
    if cut_time is not None and times[-1] > cut_time:
        cut = int(np.argmin(np.abs(times - cut_time)))
        picks |= {cut, int(np.argmin(np.abs(times - 0.5 * (times[cut] + times[-1]))))}
    return sorted(picks)


def plot_snapshots(folder: Path, snapshots: dict, faces, cut_time=None) -> Path:
    """The membrane (triangles) and the solutes in 3-D at the first and the last snapshot, and for
    dimers whose springs are cut (Fig. 7(a)) also at the cut and halfway from it to the end."""
    import matplotlib.pyplot as plt

    times = snapshots["time"]
    picks = snapshot_picks(times, cut_time)
    fig = plt.figure(figsize=(5 * len(picks), 5))
    X = snapshots["membrane"]
    center, extent = X[picks].reshape(-1, 3).mean(axis=0), np.abs(X[picks] - X[picks].reshape(-1, 3).mean(axis=0)).max()
    for i, k in enumerate(picks):
        ax = fig.add_subplot(1, len(picks), i + 1, projection="3d")
        x = X[k] - center
        ax.plot_trisurf(x[:, 0], x[:, 1], x[:, 2], triangles=faces, color="C0", alpha=0.25, edgecolor="C0", lw=0.2)
        if "solutes" in snapshots and snapshots["solutes"].shape[1]:
            p = snapshots["solutes"][k] - center
            ax.scatter(p[:, 0], p[:, 1], p[:, 2], s=6, color="C3")
        ax.set(xlim=(-extent, extent), ylim=(-extent, extent), zlim=(-extent, extent), xlabel="x (nm)",
               ylabel="y (nm)", zlabel="z (nm)", title=f"t = {times[k]:.4g} ns")
        ax.set_box_aspect((1, 1, 1))
    fig.tight_layout()
    path = Path(folder) / "snapshots.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_run(folder: Path, reference=None) -> list[Path]:
    """Membrane runs: radius and volume against time with the theoretical lines (4.19) (and a
    reference run's equilibrium, :func:`draw_vesicle`), and the vesicle at its first and last
    snapshot; a spherical well: the wall-pressure trace (4.9) against van 't Hoff; otherwise the
    temperature trace (4.5) and the histogram of the time-averaged modal temperatures (4.7).
    Returns the files written."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    folder = Path(folder)
    config = load_config(folder / io.CONFIG)
    series, snapshots, faces = io.read_trajectory(folder)
    t = series["time"]
    path = folder / "plot.png"
    paths = [path]
    if reference is not None and "radius" not in series:
        raise ValueError(f"--reference {str(reference)!r}: only a vesicle run ({str(folder)!r} is not one) is drawn "
                         "against a reference")
    if "radius" in series:
        fig, (a, b) = plt.subplots(1, 2, figsize=(11, 4))
        draw_vesicle(a, b, config, series, snapshots["membrane"].shape[1], reference)
        if snapshots["time"].size:
            paths.append(plot_snapshots(folder, snapshots, faces, config.solutes.cut_time))
    elif "wall_pressure" in series:
        fig, a = plt.subplots(figsize=(8, 4))
        from sibm.builder import build

        R, kT = config.confinement.radius, config.kT
        lam = float(build(config).system.term("interaction").params["strength"])  # the well (4.8)
        hard = theory.van_t_hoff_pressure(config.solutes.count, kT, 4 * np.pi / 3 * R**3)
        soft = theory.soft_well_wall_pressure(config.solutes.count, kT, R, lam, config.c)
        a.plot(t, series["wall_pressure"], lw=0.3, color="0.6", label="p_wall (4.9)")
        a.axhline(hard, color="k", ls="--", label=f"van 't Hoff, V = 4πR³/3: {hard:.3g}")
        a.axhline(soft, color="C3", ls=":", label=f"soft well: {soft:.3g}")
        a.set(xlabel="time (ns)", ylabel="wall pressure (amu nm⁻¹ ns⁻²)")
        a.legend(fontsize=8)
    else:
        fig, (a, b) = plt.subplots(1, 2, figsize=(11, 4))
        T = config.fluid.T
        a.plot(t, series["temperature"], lw=0.6)
        a.axhline(T, color="k", ls="--", label=f"input T = {T} K")
        a.set(xlabel="time (ns)", ylabel="temperature (4.5) (K)")
        a.legend()
        modal = io.read_modal_temperature(folder)
        if modal is not None:
            b.hist(modal[0], bins=60, color="C1")
            b.axvline(T, color="k", ls="--")
            b.set(xlabel="modal temperature (4.7), time-averaged (K)", ylabel="number of modes")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return paths


def plot_sweep(folder: Path) -> list[Path]:
    """A sweep folder (:mod:`sibm.sweep`): the summary mean ± SE of the effective radius (or, in
    a sweep without a membrane, of the first series) against the first varied key, one line per
    combination of the other keys (mean over seeds); for dimer spring stiffness, the dimer theory
    R(K) and its two plateaus (4.19) with N_p and N_p/2 (hard wall, docs/theory.md)."""
    import json
    import tomllib

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from sibm import sweep
    from sibm.config import parse_config

    folder = Path(folder)
    spec = sweep.read_spec(folder)
    config = parse_config(tomllib.loads(spec["config"]))
    results_path = folder / sweep.RESULTS_JSON
    results = json.loads(results_path.read_text()) if results_path.exists() else {"by_value": []}
    keys = [k for k, _ in spec["vary"]]
    if not keys:
        raise ValueError(f"{str(folder)!r}: a sweep over seeds only has no axis to plot; see its results.csv")
    columns = [c for entry in results["by_value"] for c in entry if c.endswith(".mean")]
    quantity = "radius" if "radius.mean" in columns else (columns[0][: -len(".mean")] if columns else "radius")
    x_key, others = keys[0], [] if spec.get("zip") else keys[1:]  # zipped keys make one line
    fig, ax = plt.subplots(figsize=(7, 4.5))
    lines = {}
    for entry in results["by_value"]:
        if f"{quantity}.mean" in entry:
            lines.setdefault(tuple(entry[k] for k in others), []).append(entry)
    x_values = [v for v in spec["vary"][0][1] if isinstance(v, (int, float))]
    log_x = len(x_values) == len(spec["vary"][0][1]) and min(x_values) > 0 and max(x_values) / min(x_values) > 20
    for combo, entries in sorted(lines.items(), key=lambda item: str(item[0])):
        entries.sort(key=lambda e: e[x_key])
        label = ", ".join(f"{k} = {v}" for k, v in zip(others, combo)) or "simulation"
        ax.errorbar([e[x_key] for e in entries], [e[f"{quantity}.mean"] for e in entries],
                    yerr=[e[f"{quantity}.stderr"] for e in entries], fmt="o", capsize=3, label=label)
    if x_key == "solutes.spring_k" and config.solutes.dimers and config.membrane.enabled and log_x:
        n, kT, sigma = config.solutes.count, config.kT, config.membrane.sigma
        K = np.geomspace(min(x_values) / 3, max(x_values) * 3, 200)
        ax.plot(K, [theory.dimer_equilibrium_radius(n // 2, k, kT, sigma) for k in K], "k-", lw=1,
                label=f"{n // 2} dimers, hard wall (docs/theory.md)")
        for count, style in ((n, ":"), (n // 2, "--")):
            ax.axhline(theory.equilibrium_radius(count, kT, sigma), color="0.5", ls=style, lw=0.8,
                       label=f"(4.19), N_p = {count}")
    if log_x:
        ax.set_xscale("log")
    ax.set(xlabel=x_key, ylabel=f"{quantity} (summary mean ± SE)")
    ax.set_title(f"{folder.name}: {len(spec['points'])} points, {len(spec['seeds'] or [1])} seed(s) each", fontsize=9)
    ax.legend(fontsize=8)
    fig.tight_layout()
    path = folder / "sweep.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return [path]
