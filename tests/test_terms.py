"""Every registered energy term (sibm.terms.TERMS) passes the same checks: its force is −∇ of its
energy by central differences, it has the symmetries its entry declares (zero net force and
torque, E(X + a) = E(X), E(QX) = E(X), E(sX) = sᵖE(X)), and a run built from a config that
switches it on computes it, writes energy_<name> and says so in ``sibm check``; a term left off
is absent."""

import jax
import numpy as np
import pytest

from sibm.builder import build
from sibm.config import parse_config
from sibm.terms import TERMS

BASE = {"grid": {"N": 16, "L": 125.0}, "time": {"steps": 2}}


def _label(spec):
    return f"{spec.name}:{spec.energy.__name__}"


def _config(spec):
    data = {k: dict(v) for k, v in BASE.items()}
    for section, values in spec.example.items():
        data.setdefault(section, {}).update(values)
    return parse_config(data)


def _setup(spec, seed=0):
    """The built system, the term of ``spec`` in it, and a configuration where it is not zero:
    the membrane roughened, the solutes spread through the confining ball (or near the centre)."""
    cfg = _config(spec)
    sim = build(cfg)
    term = next(t for t in sim.system.terms if t.energy is spec.energy)
    rng = np.random.default_rng(seed)
    n_v, n_p = sim.system.n_membrane, sim.system.n_solutes
    X = np.array(sim.X0)
    center = np.full(3, cfg.grid.L / 2)
    if n_v:
        X[:n_v] += 0.05 * cfg.membrane.radius * rng.normal(size=(n_v, 3))
    if n_p:
        u = rng.normal(size=(n_p, 3))
        u /= np.linalg.norm(u, axis=1, keepdims=True)
        radius = cfg.confining_radius() if cfg.confinement.kind != "none" else 10.0
        X[n_v:] = center + u * radius * rng.uniform(0.3, 0.95, size=(n_p, 1))
    return sim, term, X, center


def _energy(sim, term):
    return lambda X: term(sim.system.split(X), 0.0)


def _rotation(seed):
    q, r = np.linalg.qr(np.random.default_rng(seed).normal(size=(3, 3)))
    q = q * np.sign(np.diag(r))
    return q if np.linalg.det(q) > 0 else -q


@pytest.mark.parametrize("spec", TERMS, ids=_label)
def test_force_is_minus_the_gradient_by_central_differences(spec):
    sim, term, X, _ = _setup(spec)
    energy = _energy(sim, term)
    e0 = float(energy(X))
    assert e0 != 0.0 and np.isfinite(e0)
    F = -np.asarray(jax.grad(energy)(X))
    rng = np.random.default_rng(1)
    for _ in range(5):
        d = rng.normal(size=X.shape)
        eps = 1e-4
        fd = (float(energy(X + eps * d)) - float(energy(X - eps * d))) / (2 * eps)
        assert abs(fd + np.sum(F * d)) < 1e-6 * np.abs(F).sum() * np.abs(d).max(), (fd, -np.sum(F * d))


@pytest.mark.parametrize("spec", TERMS, ids=_label)
def test_declared_symmetries(spec):
    sim, term, X, center = _setup(spec, seed=2)
    energy = _energy(sim, term)
    e0 = float(energy(X))
    F = -np.asarray(jax.grad(energy)(X))
    scale = np.abs(F).sum() * np.abs(X - center).max()
    if "translation" in spec.invariances:
        np.testing.assert_allclose(F.sum(axis=0), 0.0, atol=1e-11 * scale)
        assert abs(float(energy(X + np.array([3.0, -1.5, 0.7]))) - e0) < 1e-10 * abs(e0)
    if "rotation" in spec.invariances:
        np.testing.assert_allclose(np.cross(X - center, F).sum(axis=0), 0.0, atol=1e-11 * scale)
        Q = _rotation(3)
        assert abs(float(energy((X - center) @ Q.T + center)) - e0) < 1e-10 * abs(e0)
    if spec.scaling is not None:
        centroid = X.mean(axis=0)
        for s in (0.8, 1.25):
            expected = s**spec.scaling * e0
            assert abs(float(energy(centroid + s * (X - centroid))) - expected) < 1e-10 * abs(expected) + 1e-12 * abs(e0)


@pytest.mark.parametrize("spec", TERMS, ids=_label)
def test_a_run_that_switches_the_term_on_records_it(spec):
    sim, term, X, _ = _setup(spec)
    record = sim.observe(sim.stepper, sim.stepper.init(X))
    assert float(record[f"energy_{term.name}"]) == pytest.approx(float(_energy(sim, term)(X)), rel=1e-12)
    total = float(sim.system.energy(X))
    assert total == pytest.approx(sum(float(record[f"energy_{t.name}"]) for t in sim.system.terms), rel=1e-12)


def test_terms_that_are_off_are_absent():
    sim = build(parse_config({**BASE, "solutes": {"count": 3}}))
    assert sim.system.terms == () and not any(o.name.startswith("energy_") for o in sim.observers)
    vesicle = {**BASE, "membrane": {"enabled": True, "subdivisions": 1, "radius": 20.0, "kappa_b": 0.0}}
    names = [t.name for t in build(parse_config(vesicle)).system.terms]
    assert names == ["tension", "shear", "scale"]
    vesicle["membrane"].update(area_exponent=3.0, scale_entropy_correction=False)
    assert [t.name for t in build(parse_config(vesicle)).system.terms] == ["area", "shear"]


def test_area_power_law_from_config_is_2_6():
    """(2.6) from TOML: σ Σ |(A_f − A₀)/A₀|^m A₀ under a uniform dilation s is σ|s² − 1|^m A₀."""
    cfg = {**BASE, "membrane": {"enabled": True, "subdivisions": 2, "radius": 20.0, "area_exponent": 1.5}}
    sim = build(parse_config(cfg))
    X = sim.X0
    center = X.mean(axis=0)
    A0 = float(sim.system.term("area").params["reference"].area.sum())
    sigma = sim.config.membrane.sigma
    for s in (1.1, 0.9):
        e = float(sim.system.term("area")(sim.system.split(center + s * (X - center))))
        assert e == pytest.approx(sigma * abs(s**2 - 1) ** 1.5 * A0, rel=1e-12)


def test_scale_entropy_term_is_a_log_of_the_area():
    """Ẽ_scale(c + s(X − c)) − Ẽ_scale(X) = 3(N_v − 1) k_BT ln s exactly, and its force is
    −(3/2)(N_v − 1) k_BT ∇A/A: an extra tension 3(N_v − 1)k_BT/(2A) and nothing else (it cannot
    change the law of the shapes, only of the scale)."""
    from sibm.mesh import total_area

    spec = next(s for s in TERMS if s.name == "scale")
    sim, term, X, _ = _setup(spec, seed=4)
    n_v, kT = sim.system.n_membrane, sim.config.kT
    energy = _energy(sim, term)
    centroid = X.mean(axis=0)
    for s in (0.7, 1.3):
        assert float(energy(centroid + s * (X - centroid))) - float(energy(X)) == pytest.approx(3 * (n_v - 1) * kT * np.log(s), rel=1e-12)
    area = lambda Y: total_area(sim.system.split(Y).membrane, sim.system.mesh)  # noqa: E731
    expected = -1.5 * (n_v - 1) * kT * np.asarray(jax.grad(area)(X)) / float(area(X))
    np.testing.assert_allclose(-np.asarray(jax.grad(energy)(X)), expected, rtol=1e-12, atol=1e-12 * np.abs(expected).max())
