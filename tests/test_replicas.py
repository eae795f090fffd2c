"""Batched replicas (run.replicas = K): one vmapped program whose replica k is the run of its own
key alone, a batch that resumes bit for bit, and a replica that diverges without stopping the rest."""

import dataclasses
import json

import numpy as np
import pytest

from sibm import builder, io, runfolder
from sibm.cli import main
from sibm.config import ConfigError, load_config, parse_config, replica_configs
from sibm.run import Guard

from test_cli import TINY, _assert_same_run

VESICLE = ["grid.N=16", "grid.L=125.0", "time.steps=100", "output.every=10", "output.snapshot_every=50",
           "output.checkpoint_every=50", "membrane.enabled=true", "membrane.subdivisions=2", "membrane.radius=30.0",
           "membrane.gamma=5e8", "membrane.kappa_s=2.5871e6", "solutes.count=6", "confinement.kind=membrane"]


def _sets(overrides):
    return [f"--set={s}" for s in overrides]


def test_a_replica_of_a_vesicle_batch_is_the_run_of_its_key_alone(tmp_path):
    """A batch of 2 membrane + solute vesicles, 100 explicit steps: replica 1's records and final
    state against ``sibm run`` of its config.toml alone (largest difference printed; the batched
    program may differ from the single one by round-off only), and the replicas are independent
    (different keys and initial solutes); ensemble.json is the mean over the replicas and its SE."""
    batch = tmp_path / "batch"
    assert main(["run", str(TINY), "--out", str(batch), "--quiet", "--replicas", "2", *_sets(VESICLE)]) == 0
    replica, alone = runfolder.replica_folder(batch, 1), tmp_path / "alone"
    assert load_config(replica / io.CONFIG).run.replica_index == 1
    assert main(["run", str(replica / io.CONFIG), "--out", str(alone), "--quiet"]) == 0
    a, b = io.load_checkpoint(replica), io.load_checkpoint(alone)
    assert int(a["step"]) == int(b["step"]) == 100
    print(f"largest |ΔX| after 100 steps, batched vs alone: {np.abs(a['X'] - b['X']).max():.3g} nm")
    np.testing.assert_allclose(a["X"], b["X"], rtol=0, atol=1e-9)  # nm; positions are O(60)
    np.testing.assert_allclose(a["u_hat"], b["u_hat"], rtol=0, atol=1e-9 * np.abs(b["u_hat"]).max())
    sa, _, _ = io.read_trajectory(replica)
    sb, _, _ = io.read_trajectory(alone)
    for name in sb:
        np.testing.assert_allclose(sa[name], sb[name], rtol=1e-9, atol=1e-12, err_msg=name)
    first = io.load_checkpoint(runfolder.replica_folder(batch, 0))
    assert np.abs(first["X"][-6:] - a["X"][-6:]).min() > 1e-3  # every solute differs
    ensemble = json.loads((batch / io.ENSEMBLE).read_text())
    assert ensemble["replicas"] == {"count": 2, "kept": 2, "outcomes": ["done"] * 2}
    means = [json.loads((runfolder.replica_folder(batch, k) / io.SUMMARY).read_text())["radius"]["mean"] for k in range(2)]
    assert ensemble["radius"]["mean"] == pytest.approx(np.mean(means), rel=1e-12)
    assert ensemble["radius"]["stderr"] == pytest.approx(np.std(means, ddof=1) / np.sqrt(2), rel=1e-9)
    assert main(["plot", str(batch)]) == 0 and (runfolder.replica_folder(batch, 1) / "plot.png").exists()


def test_a_batch_resumes_bit_for_bit(tmp_path):
    full, cut = tmp_path / "full", tmp_path / "cut"
    sets = ["--replicas", "2", "--set=time.steps=40", "--set=output.checkpoint_every=10"]
    assert main(["run", str(TINY), "--out", str(full), "--quiet", *sets]) == 0
    assert main(["run", str(TINY), "--out", str(cut), "--quiet", *sets, "--set=time.steps=20"]) == 0
    assert main(["resume", str(cut), "--steps", "20", "--quiet"]) == 0
    assert load_config(cut / io.CONFIG).time.steps == 40
    for k in range(2):
        _assert_same_run(runfolder.replica_folder(full, k), runfolder.replica_folder(cut, k))


def test_a_replica_that_diverges_stops_alone(tmp_path, monkeypatch, capsys):
    """A guard that fails at steps 20–40 where the first solute starts farthest in x: that
    replica is written as a diverged run (last_good.npz, its checkpoint before the failure) while
    the other two run to the end, and the ensemble leaves it out; resumed and extended, the batch
    leaves that replica where it stopped."""
    config = load_config(TINY, ["run.replicas=3", "time.steps=40", "output.checkpoint_every=10"])
    x = np.array([builder.build(c).X0[0, 0] for c in replica_configs(config)])
    order = np.argsort(x)
    assert x[order[2]] - x[order[1]] > 2.0  # nm: far more than a solute moves in 40 ns
    threshold = 0.5 * (x[order[2]] + x[order[1]])
    guard = Guard("test: the first solute is too far in x",  # checked at steps 20–40 only
                  lambda system, s: (s.step >= 20) & (s.step <= 40) & (s.X[0, 0] > threshold))
    built = builder.build
    monkeypatch.setattr(runfolder, "build", lambda c: dataclasses.replace(built(c), guards=built(c).guards + (guard,)))
    out = tmp_path / "batch"
    assert runfolder.start(config, out, quiet=True).value == "diverged"
    expected = ["done"] * 3
    expected[order[2]] = "diverged"
    steps = [int(io.load_checkpoint(runfolder.replica_folder(out, k))["step"]) for k in range(3)]
    assert steps == [10 if o == "diverged" else 40 for o in expected]
    assert (runfolder.replica_folder(out, int(order[2])) / "last_good.npz").exists()
    ensemble = json.loads((out / io.ENSEMBLE).read_text())
    assert ensemble["replicas"] == {"count": 3, "kept": 2, "outcomes": expected}
    # the batch resumes and extends: the diverged replica stays where it stopped
    assert runfolder.resume(out, more_steps=20, quiet=True).value == "diverged"
    steps = [int(io.load_checkpoint(runfolder.replica_folder(out, k))["step"]) for k in range(3)]
    assert steps == [10 if o == "diverged" else 60 for o in expected]
    assert json.loads((out / io.ENSEMBLE).read_text())["replicas"]["outcomes"] == expected
    capsys.readouterr()
    assert main(["status", str(out), "--json"]) == 0  # one row per replica
    rows = json.loads(capsys.readouterr().out)["runs"]
    assert [(r["name"], r["state"], r["checkpoint_step"]) for r in rows] == [
        (f"replica_{k:03d}", o, 10 if o == "diverged" else 60) for k, o in enumerate(expected)]


def test_a_batch_refuses_a_changed_replica_count_or_physics(tmp_path):
    out = tmp_path / "batch"
    assert main(["run", str(TINY), "--out", str(out), "--quiet", "--replicas", "2", "--set=time.steps=10"]) == 0
    text = (out / io.CONFIG).read_text()
    (out / io.CONFIG).write_text(text.replace("replicas = 2", "replicas = 3"))
    with pytest.raises(io.FolderError, match="run.replicas = 3, but the folder holds 2 replica"):
        runfolder.resume(out, more_steps=10, quiet=True)
    (out / io.CONFIG).write_text(text.replace("mu = 463000.0", "mu = 400000.0"))
    with pytest.raises(io.FolderError, match=r"fluid.mu = 400000.0 differs from replica_000/config.toml's 463000.0"):
        runfolder.resume(out, more_steps=10, quiet=True)


def test_replica_settings_are_checked():
    with pytest.raises(ConfigError, match="run.replica_index = 0: names one replica"):
        parse_config({"run": {"replicas": 2, "replica_index": 0}})
    with pytest.raises(ConfigError, match="run.replicas = 0"):
        parse_config({"run": {"replicas": 0}})


def test_replicas_whose_steps_differ_are_refused():
    """The batch runs replica 0's step for all: two sims whose steps differ (here Δt, as a default
    derived from the initial positions could) are refused naming the replica."""
    sims = [builder.build(load_config(TINY, [f"time.dt={dt}"])) for dt in (1.0, 0.5)]
    with pytest.raises(ConfigError, match="replica 1's step differs from replica 0's"):
        runfolder._check_batchable(sims)
    runfolder._check_batchable([sims[0], builder.build(load_config(TINY, ["seed=5"]))])  # other seed: same step
