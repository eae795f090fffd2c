"""The SIBM's stationary law is the Gibbs law of its energy: a small vesicle with solutes, run by the
explicit and by the multirate step, and (slow) larger and stiffer ones, against the Monte Carlo
reference of the same config (docs/theory.md, "SIBM against Monte Carlo"; docs/multirate.md)."""

import numpy as np
import pytest

from sibm.cli import main
from sibm.config import to_toml, parse_config
from sibm.io import equilibrated_series, read_trajectory
from sibm.statistics import compare, mean_stderr

# 42 vertices, 12 solutes, R ≈ 27 nm; σ = 3.5 × Table 2 so that the volume relaxes in ~50 ns,
# κ_b = 5 k_BT, κ_s = 0.01 × Table 2; isotropic slip, whose stiffest mode relaxes at ≈ 24 /ns
# (sibm check), so Δt = 0.05 ns is a = 1.2 of the stability limit 2; a 25 k_BT barrier: with 15 k_BT the
# thermally roughened 42-vertex mesh let a solute out once in 20 000 Monte Carlo moves
SMALL = {"grid": {"N": 12, "L": 93.75},
         "time": {"dt": 0.05, "steps": 20000, "slip_noise": "averaged"},
         "membrane": {"enabled": True, "subdivisions": 1, "radius": 28.0, "sigma": 10680.0, "kappa_b": 1.3e7,
                      "kappa_s": 2.5871e6, "permeability": 3e-4, "slip": "isotropic"},
         "solutes": {"count": 12, "barrier_kT": 25.0}, "confinement": {"kind": "membrane"},
         "output": {"every": 10, "snapshot_every": 20000, "checkpoint_every": 20000, "equilibration": 200.0},
         "mc": {"solute_step_size": 0.3, "leapfrog_steps": 20}}


def _run(tmp_path, name, data, **changes):
    """The run's equilibrated series (`sibm run` of ``data`` with ``changes`` = {section: {key: value}})."""
    data = {section: dict(values) for section, values in data.items()}
    for section, values in changes.items():
        data.setdefault(section, {}).update(values)
    config = tmp_path / f"{name}.toml"
    config.write_text(to_toml(parse_config(data)))
    assert main(["run", str(config), "--out", str(tmp_path / name), "--quiet"]) == 0
    return equilibrated_series(read_trajectory(tmp_path / name)[0], data["output"]["equilibration"])


def _monte_carlo(tmp_path, data, moves, snapshot_every=None):
    return _run(tmp_path, "mc", data, time={"scheme": "mc", "dt": 1.0, "steps": moves},
                output={"every": 5, "snapshot_every": snapshot_every or moves, "checkpoint_every": moves,
                        "equilibration": moves / 5})


def _assert_same_equilibrium(dynamic, reference, series=("radius", "energy_tension")):  # R_V and σA
    for name in series:
        c = compare(dynamic[name], reference[name])
        assert abs(c.z) < 3 and c.ks.p_value > 0.01, (name, c)


@pytest.fixture(scope="module")
def small_monte_carlo(tmp_path_factory):
    """(equilibrated series, final positions, run folder) of 5000 Monte Carlo moves of SMALL, shared
    by the tests of all schemes; a snapshot every 100 moves (its correlation time is ~15 moves)."""
    folder = tmp_path_factory.mktemp("small_mc")
    series = _monte_carlo(folder, SMALL, 5000, snapshot_every=100)
    return series, np.load(folder / "mc" / "checkpoint.npz")["X"], folder / "mc"


@pytest.fixture(scope="module")
def small_reference(small_monte_carlo):
    return small_monte_carlo[0]


def test_small_vesicle_samples_the_monte_carlo_equilibrium(tmp_path, small_reference):
    """With the scale-entropy correction and the averaged slip noise at Δt = 0.05 ns (1000 ns, ~20
    τ_V): R_V and σA agree with 5000 Monte Carlo moves within 3 combined SEs (measured 27.78 ±
    0.42 against 27.51 ± 0.10 nm, z = 0.6). With the paper's independent noise the same step overheats the
    stiff modes and the vesicle swells, R_V = 31.1 ± 0.4 against 27.2 nm (docs/theory.md), which this
    test would see (SE ≈ 0.4 nm)."""
    _assert_same_equilibrium(_run(tmp_path, "sibm", SMALL), small_reference)


def test_small_vesicle_samples_the_monte_carlo_equilibrium_with_the_multirate_step(tmp_path, small_reference):
    """The multirate step at Δt = 1 ns (20 slip substeps), 12× the explicit limit 2/μ_max (μ_max =
    24 /ns) and 20× the step above, over 2000 ns: R_V and σA agree with the same Monte Carlo reference (measured R_V 27.56 ±
    0.31 against 27.54 ± 0.09 nm, z = +0.06; σA z = +0.01; docs/multirate.md). The implicit step's lost push, which shrank a stiff vesicle by half, and
    the explicit step's overheating at a → 2 (+4 nm) would both fail it."""
    dynamic = _run(tmp_path, "sibm", SMALL, time={"scheme": "multirate", "dt": 1.0, "steps": 2000,
                                                  "slip_noise": "independent"},
                   output={"every": 1, "snapshot_every": 2000, "checkpoint_every": 2000})
    _assert_same_equilibrium(dynamic, small_reference)


def test_the_multirate_slip_substeps_alone_sample_the_monte_carlo_equilibrium(small_reference):
    """examples/multirate_slip_alone.py: the same step's 20 slip substeps per ns without the fluid,
    2000 ns from the icosphere (the first 200 dropped): the shear and bending energies, the fast
    series this diagnostic is for, within 3 SE of the Monte Carlo reference (measured with seeds 3
    and 4: shear z = +0.8, +1.4; bending z = −0.9, −1.4; 11–17 s each). σA, which follows the slowly
    relaxing volume, came out at z = +1.9 and −2.4, an SE too small for a test of this length. The
    diagnostic splits a bias of the whole step into the substeps' part and the fluid's
    (docs/stability.md)."""
    from sibm.builder import build

    example = _slip_alone_example()
    data = {section: dict(values) for section, values in SMALL.items()}
    data["time"].update(scheme="multirate", dt=1.0, slip_noise="independent")
    sim = build(parse_config(data))
    records, n = example.slip_alone(sim, sim.X0, 2000, seed=3)
    assert n == sim.stepper.slip_substeps == 20
    names = [term.name for term in sim.system.terms]
    for name in ("tension", "shear", "bending"):
        c = compare(records[200:, names.index(name)], small_reference[f"energy_{name}"] / sim.fluid.kT)
        assert abs(c.z) < 3 and c.ks.p_value > 0.01, (name, c)


def test_slip_alone_replicas_start_at_reference_snapshots_and_draw_their_own_noise(small_monte_carlo):
    """examples/multirate_slip_alone.py --replicas: K snapshots of the reference spread evenly from
    T0 on (an error naming the count when it holds fewer), run as one program in which each
    replica draws its own keys: two replicas started at one state part at the first step."""
    from sibm.builder import build
    from sibm.config import ConfigError

    _, _, folder = small_monte_carlo
    example = _slip_alone_example()
    _, snapshots, _ = read_trajectory(folder)
    later = snapshots["time"] >= 1000.0
    X = example.reference_snapshots(folder, 1000.0, 3)
    every = np.concatenate([snapshots["membrane"], snapshots["solutes"]], axis=1)[later]
    np.testing.assert_array_equal(X, every[[0, len(every) // 2, len(every) - 1]])
    with pytest.raises(ConfigError, match=f"--replicas 99: .* holds {len(every)} snapshots from 1000 on"):
        example.reference_snapshots(folder, 1000.0, 99)
    data = {section: dict(values) for section, values in SMALL.items()}
    data["time"].update(scheme="multirate", dt=1.0, slip_noise="independent")
    data["multirate"] = {"slip_metropolis": True, "slip_substeps": 40}
    sim = build(parse_config(data))
    records, n, acceptance = example.metropolis_slip(sim, np.stack([X[0], X[0], X[1]]), 2, seed=1)
    assert records.shape == (2, 3, len(sim.system.terms)) and n == 40 and 0.5 < acceptance < 1
    assert not np.array_equal(records[0, 0], records[0, 1])
    mean, stderr = example.replica_mean(records[:, :, 0])
    assert mean == pytest.approx(records[:, :, 0].mean()) and stderr > 0


def _slip_alone_example():
    """The module examples/multirate_slip_alone.py."""
    import importlib.util
    from pathlib import Path

    path = Path(__file__).resolve().parents[1] / "examples" / "multirate_slip_alone.py"
    spec = importlib.util.spec_from_file_location("multirate_slip_alone", path)
    example = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(example)
    return example


@pytest.mark.parametrize("slip", ["normal", "isotropic"])
def test_the_metropolis_class_move_keeps_its_lines_and_forms_the_metropolis_hastings_ratio(slip):
    """sibm.metropolis on SMALL: every point lies in one class, no two vertices of a class are
    adjacent, and each class holds its share of the solutes; with normal slip a class proposal leaves the movers' normals as they were (each
    depends only on its neighbours) and moves each mover along its normal, with isotropic slip
    freely; the solutes move freely and nothing outside the class moves; log q(Y→X) − log
    q(X→Y) equals that of independent Gaussians (1-D per vertex along its normal, or 3-D); the
    draw it returns proposes X from Y, with the opposite ratio; and the stepper's substeps run,
    with an acceptance in (0, 1]."""
    import jax
    import jax.numpy as jnp

    from sibm import metropolis
    from sibm.builder import build
    from sibm.mesh import vertex_normals

    data = {section: dict(values) for section, values in SMALL.items()}
    data["membrane"]["slip"] = slip
    data["time"].update(scheme="multirate", dt=1.0, slip_noise="independent")
    sim = build(parse_config(data))
    system, kT, n_v = sim.system, sim.fluid.kT, sim.system.n_membrane
    masks = metropolis.slip_classes(system)
    edges = np.asarray(system.mesh.edges)
    assert np.all(masks.sum(axis=0) == 1)
    assert not np.any(masks[:, edges[:, 0]] * masks[:, edges[:, 1]])
    X = jnp.asarray(sim.X0) + 0.3 * jax.random.normal(jax.random.key(1), sim.X0.shape)
    energy_and_gradient = jax.value_and_grad(lambda Y: system.energy(Y, 0.0))
    delta, mobility = 0.05, np.asarray(system.mobility)
    propose = jax.jit(lambda X, mask, draw: metropolis.proposal(
        system, kT, delta, X, energy_and_gradient(X)[1], mask, draw, energy_and_gradient))
    assert np.all(masks[:, n_v:].sum(axis=1) >= system.n_solutes // masks.shape[0])  # dealt out over the classes
    for c in range(masks.shape[0]):
        mask = jnp.asarray(masks[c])
        Y, _, _, log_q, back = propose(X, mask, jax.random.normal(jax.random.key(c), X.shape))
        step, movers = np.asarray(Y - X), masks[c] > 0
        np.testing.assert_array_equal(step[~movers], 0.0)
        assert np.abs(step[movers]).max() > 0
        # independent densities: vertex i moves by t_i along n_i (normal slip) or by a 3-vector
        G_X, G_Y = np.asarray(energy_and_gradient(X)[1]), np.asarray(energy_and_gradient(Y)[1])
        variance = 2 * kT * delta * mobility
        normals = np.asarray(vertex_normals(X[:n_v], system.mesh))
        log_q_expected = 0.0
        for i in np.flatnonzero(movers):
            if i < n_v and slip == "normal":
                n_i = normals[i]
                t = step[i] @ n_i
                np.testing.assert_allclose(step[i], t * n_i, atol=1e-12 * np.abs(step).max())
                forward, reverse = t + delta * mobility[i] * (G_X[i] @ n_i), -t + delta * mobility[i] * (G_Y[i] @ n_i)
            else:
                forward, reverse = step[i] + delta * mobility[i] * G_X[i], -step[i] + delta * mobility[i] * G_Y[i]
            log_q_expected += -0.5 * (np.sum(reverse ** 2) - np.sum(forward ** 2)) / variance[i]
        np.testing.assert_allclose(float(jnp.sum(log_q)), log_q_expected, rtol=1e-9, atol=1e-9)
        vertices = np.flatnonzero(movers[:n_v])
        after = np.asarray(vertex_normals(Y[:n_v], system.mesh))
        np.testing.assert_allclose(after[vertices], normals[vertices], atol=1e-12)
        X_back, _, _, log_q_back, _ = propose(Y, mask, back)
        np.testing.assert_allclose(np.asarray(X_back), np.asarray(X), atol=1e-9 * float(jnp.abs(X).max()))
        np.testing.assert_allclose(float(jnp.sum(log_q_back)), -float(jnp.sum(log_q)), rtol=1e-6, atol=1e-9)
    run = jax.jit(lambda X, keys: metropolis.substeps(system, kT, 0.025, X, keys, jnp.asarray(masks), 0.0))
    X0 = jnp.asarray(sim.X0)
    _, F_sum, _ = run(X0, jax.random.split(jax.random.key(2), 1))  # one substep: the force at its start
    F0 = np.asarray(system.forces(X0, 0.0))
    np.testing.assert_allclose(np.asarray(F_sum), F0, rtol=1e-12, atol=1e-12 * np.abs(F0).max())
    Y, _, accepted = run(X0, jax.random.split(jax.random.key(2), 4))
    assert np.all(np.isfinite(np.asarray(Y))) and 0 < int(accepted) <= 4 * masks.shape[0]


@pytest.mark.parametrize("slip", ["normal", "isotropic"])
def test_the_point_test_gives_each_element_one_mover_and_each_mover_its_own_energy_change(slip):
    """sibm.metropolis.point_classes and point_substeps on SMALL: every point lies in one class, the
    solutes alone in the last; no face, bending vertex term (a vertex with its neighbours) or edge
    holds two movers of a class; each local term is the sum of its elements; the change of the
    elements a mover owns is the change of the local energy when that mover alone moves (to
    1e-9), the first stage's test; and the substeps run, with one substep's force sum the force
    at the start and an accepted count of at most the point moves."""
    import jax
    import jax.numpy as jnp

    from sibm import metropolis
    from sibm.builder import build
    from sibm.mesh import closed_rings
    from sibm.terms import LOCAL_FORMS

    data = {section: dict(values) for section, values in SMALL.items()}
    data["membrane"]["slip"] = slip
    data["time"].update(scheme="multirate", dt=1.0, slip_noise="independent")
    data["multirate"] = {"slip_metropolis": True, "slip_test": "point"}
    sim = build(parse_config(data))
    system, kT, n_v, n_p = sim.system, sim.fluid.kT, sim.system.n_membrane, sim.system.n_solutes
    masks, owners = metropolis.point_classes(system)
    n = n_v + n_p
    assert np.all(masks.sum(axis=0) == 1) and np.all(masks[-1, n_v:] == 1) and not masks[-1, :n_v].any()
    for group in (np.asarray(system.mesh.faces), closed_rings(system.mesh), np.asarray(system.mesh.edges)):
        held = np.where(group >= 0, np.concatenate([masks[:-1], np.zeros((len(masks) - 1, 1))], axis=1)[:, group], 0)
        assert held.sum(axis=-1).max() == 1  # (classes, elements): at most one mover each
    local, rest = metropolis.split_local(system)
    assert [t.name for t in local.terms] == ["bending", "tension", "shear"]
    assert "bending" not in [t.name for t in rest.terms] and "scale" in [t.name for t in rest.terms]
    X = jnp.asarray(sim.X0) + 0.3 * jax.random.normal(jax.random.key(1), sim.X0.shape)
    values = lambda Y: [LOCAL_FORMS[t.name].values(system.split(Y), t.params, 0.0) for t in local.terms]  # noqa: E731
    for term, v in zip(local.terms, values(X)):
        np.testing.assert_allclose(float(jnp.sum(v)), float(term(system.split(X), 0.0)), rtol=1e-13)
    for c in range(len(masks) - 1):
        Y = X + 0.05 * jax.random.normal(jax.random.key(10 + c), X.shape) * masks[c][:, None]
        change = sum(np.asarray(jax.ops.segment_sum(b - a, jnp.asarray(o[c]), n + 1))[:n]
                     for a, b, o in zip(values(X), values(Y), owners))
        np.testing.assert_array_equal(change[masks[c] == 0], 0.0)
        for i in np.flatnonzero(masks[c]):
            alone = float(local.energy(X.at[i].set(Y[i])) - local.energy(X))
            np.testing.assert_allclose(change[i], alone, rtol=1e-9, atol=1e-9 * kT)
    stepper = sim.stepper
    run = jax.jit(lambda X, keys: stepper.metropolis_substeps(system, X, keys, 0.0, 0.05))
    X0 = jnp.asarray(sim.X0)
    _, F_sum, _ = run(X0, jax.random.split(jax.random.key(2), 1))
    F0 = np.asarray(system.forces(X0, 0.0))
    np.testing.assert_allclose(np.asarray(F_sum), F0, rtol=1e-12, atol=1e-12 * np.abs(F0).max())
    Y, _, accepted = run(X0, jax.random.split(jax.random.key(2), 4))
    assert np.all(np.isfinite(np.asarray(Y))) and 0 < int(accepted) <= 4 * n


@pytest.mark.slow
@pytest.mark.parametrize("slip, substeps, ns, slip_test", [("isotropic", 40, 2000, "class"), ("normal", 20, 3000, "class"),
                                                           ("isotropic", 26, 2000, "point")])
def test_the_metropolis_adjusted_slip_substeps_alone_sample_the_monte_carlo_equilibrium(small_monte_carlo, slip,
                                                                                      substeps, ns, slip_test):
    """examples/multirate_slip_alone.py --metropolis on SMALL from the Monte Carlo reference's
    last state (the first 200 ns dropped): the shear and bending energies within 3 SE of it.
    Measured from the last state of a 20 000-move chain and against it, seed 1: isotropic, 40
    substeps, acceptance 0.79, shear z = −0.51, bending −0.60; normal, 20 substeps, acceptance
    0.94, shear 52.6 ± 1.0 against 50.5 k_BT (z = +2.0; its 300-ns block means span 48.1–57.7),
    bending +0.4 (65 and 60 s). Normal slip moves the in-plane modes only through the normals'
    tilt, so slowly that from the icosphere (shear energy 0) 2000 ns read z = −2.6 (seed 1), with
    a shear energy still rising over 3000 ns with seed 2: hence the equilibrium start. Without the proposal
    ratio q(Y→X)/q(X→Y) the isotropic run's acceptance fell to 0.09 and its shear energy to 28.4 ±
    0.2 k_BT. The point-by-point test (multirate.slip_test = "point", the rule's 26 substeps) with
    isotropic slip; with normal slip one chain is too slow a check (seed 1 over 3000 ns read shear
    z = +3.7): the replica test below runs it."""
    from sibm.builder import build

    reference, X_mc, _ = small_monte_carlo
    example = _slip_alone_example()
    data = {section: dict(values) for section, values in SMALL.items()}
    data["membrane"]["slip"] = slip
    data["time"].update(scheme="multirate", dt=1.0, slip_noise="independent")
    data["multirate"] = {"slip_metropolis": True, "slip_test": slip_test, "slip_substeps": substeps}
    sim = build(parse_config(data))
    records, n, acceptance = example.metropolis_slip(sim, X_mc, ns, seed=1)
    assert n == substeps and 0.5 < acceptance < 1
    names = [term.name for term in sim.system.terms]
    for name in ("shear", "bending"):
        c = compare(records[200:, names.index(name)], reference[f"energy_{name}"] / sim.fluid.kT)
        assert abs(c.z) < 3 and c.ks.p_value > 0.01, (name, c)


@pytest.mark.slow
def test_the_point_test_with_normal_slip_keeps_replicas_started_at_monte_carlo_states_at_its_means(
        small_monte_carlo):
    """A stationarity check (examples/multirate_slip_alone.py --replicas): 32 chains of the
    normal-slip point test alone (6 substeps, the rule's) started at 32 Monte Carlo snapshots of
    SMALL from move 1000 on, 2000 ns each: tension, shear and bending, averaged over the chains and
    the run, within 3 SE of the Monte Carlo means, the SE from the spread of the chains' means (one
    chain's autocorrelation-corrected SE is unreliable here: σA keeps an autocorrelation of 0.3 at
    400 ns). Measured against another Monte Carlo run (6000 moves), by a script of the same moves:
    σA 39.92 ± 0.47 against 39.79 ± 0.25 k_BT (z = +0.3), shear +0.9, bending −0.5, 946 s beside
    two runs (with DSatur's classes σA z = −1.3; docs/multirate.md); a kernel whose own equilibrium
    had the 42.5 k_BT that single chains suggested would read ≈ 42.1 here (from that
    autocorrelation)."""
    from sibm.builder import build

    reference, _, folder = small_monte_carlo
    example = _slip_alone_example()
    data = {section: dict(values) for section, values in SMALL.items()}
    data["membrane"]["slip"] = "normal"
    data["time"].update(scheme="multirate", dt=1.0, slip_noise="independent")
    data["multirate"] = {"slip_metropolis": True, "slip_test": "point", "slip_substeps": 6}
    sim = build(parse_config(data))
    X = example.reference_snapshots(folder, 1000.0, 32)
    records, _, acceptance = example.metropolis_slip(sim, X, 2000, seed=1)
    assert records.shape[:2] == (2000, 32) and 0.7 < acceptance < 0.95
    names = [term.name for term in sim.system.terms]
    for name in ("tension", "shear", "bending"):
        mean, stderr = example.replica_mean(records[:, :, names.index(name)])
        theirs = mean_stderr(reference[f"energy_{name}"] / sim.fluid.kT)
        z = (mean - theirs.mean) / np.hypot(stderr, theirs.stderr)
        assert abs(z) < 3, (name, mean, stderr, theirs)


@pytest.mark.slow
@pytest.mark.parametrize("correction, sigma", [(True, 10680.0), (False, 47170.0)], ids=["corrected", "literal"])
def test_small_vesicle_samples_the_monte_carlo_equilibrium_long(tmp_path, correction, sigma):
    """Both models, 4× longer, 4000 ns against 20 000 moves: the corrected one (measured R_V 27.34 ±
    0.28 against 27.35 ± 0.06 nm) and the literal model (no scale-entropy term, σ raised by
    (N_p + N_v − 1)/N_p, its hard-wall estimate; 22.27 ± 0.09 against 22.21 ± 0.02 nm)."""
    data = {section: dict(values) for section, values in SMALL.items()}
    data["membrane"].update(scale_entropy_correction=correction, sigma=sigma)
    data["time"]["steps"] = 80000
    data["output"].update(snapshot_every=80000, checkpoint_every=80000)
    _assert_same_equilibrium(_run(tmp_path, "sibm", data), _monte_carlo(tmp_path, data, 20000))


@pytest.mark.slow
def test_larger_vesicle_samples_the_monte_carlo_equilibrium_at_a_short_step(tmp_path):
    """docs/validation/vesicle162_soft.toml: 162 vertices, 96 solutes, normal slip, the paper's
    independent noise at Δt = 0.0125 ns (a ≈ 0.25), 3000 ns with the first 1000 dropped, against
    20 000 Monte Carlo moves: R_V 42.34 ± 0.09 against 42.58 ± 0.03 nm (z = −2.5), σA z = −2.6
    (docs/stability.md; at Δt = 0.025 ns R_V is 7.8 SE high). About 1.5 hours on two cores."""
    import tomllib
    from pathlib import Path

    data = tomllib.loads((Path(__file__).resolve().parents[1] / "docs" / "validation" / "vesicle162_soft.toml").read_text())
    dynamic = _run(tmp_path, "sibm", data, time={"dt": 0.0125, "steps": 240000},
                   output={"every": 80, "snapshot_every": 60000, "checkpoint_every": 20000, "equilibration": 1000.0})
    data["mc"] = {"solute_step_size": 0.3, "leapfrog_steps": 40, "step_size": 0.04}
    reference = _run(tmp_path, "mc", data, time={"scheme": "mc", "dt": 1.0, "steps": 20000},
                     output={"every": 5, "snapshot_every": 5000, "checkpoint_every": 2000, "equilibration": 2000.0})
    _assert_same_equilibrium(dynamic, reference)


@pytest.mark.slow
def test_stiff_vesicle_samples_the_monte_carlo_equilibrium_with_the_multirate_step(tmp_path):
    """docs/validation/vesicle162_normal.toml: 162 vertices, 25 solutes, Table 2's σ and κ_s, κ_b =
    20 k_BT, normal slip, where the explicit step needs Δt ≲ 0.02 ns. The multirate step at Δt =
    1 ns, 20 000 ns with the first 1000 dropped, against the 20 000 Monte Carlo moves of the
    config's header: R_V, σA and the shear energy within 3 SE (measured with the same commands,
    2026-12-19: R_V 57.76 ± 0.70 against 57.76 ± 0.11 nm, σA z = −0.04, shear z = +1.2;
    docs/multirate.md). With the mean force F̄ in the fluid solve the shear energy was 4.1 SE hot.
    About 50 minutes on two cores."""
    import tomllib
    from pathlib import Path

    data = tomllib.loads((Path(__file__).resolve().parents[1] / "docs" / "validation" / "vesicle162_normal.toml").read_text())
    dynamic = _run(tmp_path, "sibm", data, time={"scheme": "multirate"},
                   output={"checkpoint_every": 500, "snapshot_every": 500, "equilibration": 1000.0})
    data["mc"] = {"leapfrog_steps": 60, "step_size": 0.014, "solute_step_size": 0.3}
    reference = _run(tmp_path, "mc", data, time={"scheme": "mc"})
    _assert_same_equilibrium(dynamic, reference, ("radius", "energy_tension", "energy_shear"))
