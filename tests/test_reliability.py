"""Runs that cannot be wedged, cut short or corrupted: one compilation per block length, a
resumable folder from the first moment, a lock, checkpoint generations with checksums, resume that
validates before it changes anything, and bad command lines refused with exit 2."""

import fcntl
import json
import os
import shutil
import threading

import h5py
import numpy as np
import pytest

from sibm import builder, io, runfolder
from sibm.runfolder import replica_folders
from sibm.cli import main
from sibm.config import load_config
from sibm.integrator import simulate

from test_cli import TINY, _assert_same_run


def _files(folder):
    return {p.name: p.read_bytes() for p in sorted(folder.iterdir()) if p.is_file()}


POINT_TEST = ["time.scheme=multirate", "multirate.slip_metropolis=true", "multirate.slip_test=point",
              "membrane.enabled=true", "membrane.subdivisions=1", "membrane.radius=28", "confinement.kind=membrane",
              "grid.N=12", "grid.L=93.75"]


@pytest.mark.parametrize("scheme, steps, block", [([], 60, 14), (POINT_TEST, 8, 6)],
                         ids=["explicit", "multirate-point-test"])
def test_a_run_compiles_its_block_once_and_once_more_for_a_shorter_last_block(tmp_path, scheme, steps, block):
    """60 steps in blocks of 14 (records every 2): blocks of 14, 14, 14, 14, 4 steps, two programs;
    the same for the multirate step with the point-by-point slip test and its per-class owner tables
    (8 steps, blocks 6 and 2)."""
    config = load_config(TINY, [f"time.steps={steps}", f"output.checkpoint_every={block}",
                                f"output.snapshot_every={block}", *scheme])
    before = simulate._cache_size()
    assert runfolder.start(config, tmp_path / "run", quiet=True).value == "done"
    assert simulate._cache_size() - before == 2
    series, _, _ = io.read_trajectory(tmp_path / "run")
    np.testing.assert_array_equal(series["step"], np.arange(0, steps + 1, 2))  # exactly time.steps, every record


def test_interrupted_before_the_first_record_the_folder_resumes(tmp_path, monkeypatch):
    """The step-0 checkpoint comes first: a run stopped right after it (before trajectory.h5 holds
    anything) resumes, bit for bit the run that was not stopped."""
    full, cut = tmp_path / "full", tmp_path / "cut"
    assert main(["run", str(TINY), "--out", str(full), "--quiet"]) == 0

    def killed(*args, **kwargs):
        raise KeyboardInterrupt

    with monkeypatch.context() as m:
        m.setattr(runfolder, "_run", killed)
        assert main(["run", str(TINY), "--out", str(cut), "--quiet"]) == 130
    assert int(io.load_checkpoint(cut)["n_records"]) == 0
    (cut / io.TRAJECTORY).unlink()  # even without the trajectory
    assert main(["resume", str(cut), "--quiet"]) == 0
    _assert_same_run(full, cut)


def test_a_folder_in_use_is_refused_with_the_holders_pid(tmp_path, capsys):
    out = tmp_path / "run"
    assert main(["run", str(TINY), "--out", str(out), "--quiet", "--set", "time.steps=10"]) == 0
    with io.FolderLock(out):
        before = _files(out)
        assert main(["resume", str(out), "--steps", "10", "--quiet"]) == 2
        assert "in use by another sibm process (PID " in capsys.readouterr().err
        assert _files(out) == before


def test_a_status_query_never_refuses_a_run_its_lock(tmp_path):
    """`sibm status` (io.lock_holder) takes the lock shared for an instant; a run that asks for it
    then waits that instant out instead of reporting the folder in use. The holder is reported
    while the lock is held and None after."""
    (tmp_path / io.LOCK).touch()
    with open(tmp_path / io.LOCK) as query:
        fcntl.flock(query, fcntl.LOCK_SH)
        threading.Timer(0.1, fcntl.flock, (query, fcntl.LOCK_UN)).start()
        with io.FolderLock(tmp_path):
            assert io.lock_holder(tmp_path) == str(os.getpid())
    assert io.lock_holder(tmp_path) is None


def test_a_corrupt_checkpoint_falls_back_to_the_previous_generation(tmp_path, capsys):
    full, part = tmp_path / "full", tmp_path / "part"
    assert main(["run", str(TINY), "--out", str(full), "--quiet"]) == 0
    assert main(["run", str(TINY), "--out", str(part), "--quiet", "--set", "time.steps=30"]) == 0
    assert int(io.load_checkpoint(part)["step"]) == 30
    data = (part / io.CHECKPOINT).read_bytes()
    (part / io.CHECKPOINT).write_bytes(data[: len(data) // 2])  # truncated
    assert main(["resume", str(part), "--steps", "20", "--quiet"]) == 0  # 20 more steps from step 20
    assert "using the previous generation checkpoint.prev.npz" in capsys.readouterr().err
    _assert_same_run(full, part)  # the records after step 20 recomputed


def test_a_checksum_mismatch_is_caught(tmp_path):
    out = tmp_path / "run"
    assert main(["run", str(TINY), "--out", str(out), "--quiet", "--set", "time.steps=20"]) == 0
    arrays = io.load_checkpoint(out)
    arrays["X"] = arrays["X"] + 1e-12
    checksum = io._load_verified(out / io.CHECKPOINT)  # the stored one verifies
    assert "X" in checksum
    np.savez(out / io.CHECKPOINT, **arrays, checksum=np.asarray("0" * 64))
    shutil.copy(out / io.CHECKPOINT, out / io.CHECKPOINT_PREVIOUS)
    with pytest.raises(io.FolderError, match="checksum mismatch"):
        io.load_checkpoint(out)


@pytest.mark.parametrize("damage, message", [
    ("random checkpoints", "no checkpoint that loads"),
    ("random trajectory", "trajectory.h5"),
    ("deleted trajectory", "trajectory.h5"),
    ("short trajectory", "fewer than the checkpoint's"),
    ("edited config", "solutes.count = 6 differs from the checkpoint's 5"),
    ("state of another size", "solutes.count = 6 differs"),
])
def test_resume_refuses_a_damaged_folder_and_changes_nothing(tmp_path, capsys, damage, message):
    out = tmp_path / "run"
    assert main(["run", str(TINY), "--out", str(out), "--quiet", "--set", "time.steps=20"]) == 0
    rng = np.random.default_rng(0)
    if damage == "random checkpoints":
        for name in (io.CHECKPOINT, io.CHECKPOINT_PREVIOUS):
            (out / name).write_bytes(rng.bytes(3000))
    elif damage == "random trajectory":
        (out / io.TRAJECTORY).write_bytes(rng.bytes(3000))
    elif damage == "deleted trajectory":
        (out / io.TRAJECTORY).unlink()
    elif damage == "short trajectory":
        with h5py.File(out / io.TRAJECTORY, "a") as f:
            f["series/time"].resize(3, axis=0)
    else:
        text = (out / io.CONFIG).read_text().replace("count = 5", "count = 6")
        (out / io.CONFIG).write_text(text)
    before = _files(out)
    assert main(["resume", str(out), "--steps", "10", "--quiet"]) == 2
    err = capsys.readouterr().err
    assert message in err and err.count("\n") == 1, err
    assert _files(out) == before


def test_resume_allows_a_new_length_and_output_cadence(tmp_path):
    out = tmp_path / "run"
    assert main(["run", str(TINY), "--out", str(out), "--quiet", "--set", "time.steps=20"]) == 0
    text = (out / io.CONFIG).read_text().replace("every = 2", "every = 5").replace("snapshot_every = 10", "snapshot_every = 20")
    (out / io.CONFIG).write_text(text.replace("checkpoint_every = 10", "checkpoint_every = 20"))
    assert main(["resume", str(out), "--steps", "20", "--quiet"]) == 0
    series, _, _ = io.read_trajectory(out)
    np.testing.assert_array_equal(series["step"], np.r_[np.arange(0, 21, 2), np.arange(25, 41, 5)])


VESICLE = ["grid.N=12", "time.steps=20", "output.every=5", "output.snapshot_every=10", "output.checkpoint_every=10",
           "membrane.enabled=true", "membrane.subdivisions=1", "membrane.radius=16.0", "membrane.kappa_s=2.5871e6",
           "confinement.kind=membrane"]


@pytest.mark.parametrize("scheme, keys, rules", [
    ("multirate", {"slip_substeps"}, ["sibm.integrator.multirate_slip_substeps"]),
    ("mc", {"step_size", "solute_step_size", "dilation_step"}, ["sibm.mc.default_step_size", "sibm.mc.default_dilation_step"]),
])
def test_a_run_keeps_the_step_defaults_it_derived_so_a_resume_takes_the_same_step(tmp_path, monkeypatch, scheme, keys, rules):
    """The defaults derived from the initial positions (an eigenvalue, the mesh) are written into
    config.toml at the start; a resume takes them from there, not from the rule (here replaced by
    one that fails), and continues bit for bit the run that was not interrupted."""
    sets = [f"--set={s}" for s in VESICLE + [f"time.scheme={scheme}"]]
    full, cut = tmp_path / "full", tmp_path / "cut"
    assert main(["run", str(TINY), "--out", str(full), "--quiet", *sets]) == 0
    assert main(["run", str(TINY), "--out", str(cut), "--quiet", *sets, "--set=time.steps=10"]) == 0
    written = load_config(cut / io.CONFIG).model_dump()[scheme]
    stepper = builder.build(load_config(TINY, VESICLE + [f"time.scheme={scheme}"])).stepper
    assert {k: written[k] for k in keys} == {k: getattr(stepper, k) for k in keys}

    def changed_rule(*args, **kwargs):
        raise AssertionError("the resume derived the default again")

    for rule in rules:
        monkeypatch.setattr(rule, changed_rule)
    assert main(["resume", str(cut), "--steps", "10", "--quiet"]) == 0
    _assert_same_run(full, cut)


def test_the_implicit_steps_substep_count_is_written_in_and_a_set_default_is_kept():
    """with_step_defaults for the third scheme that derives a default (implicit.slip_substeps), and
    a key the config sets stays as it is."""
    config = load_config(TINY, VESICLE + ["time.scheme=implicit"])
    stepper = builder.build(config).stepper
    assert builder.with_step_defaults(config, stepper).implicit.slip_substeps == stepper.slip_substeps >= 1
    config = load_config(TINY, VESICLE + ["time.scheme=multirate", "multirate.slip_substeps=6"])
    assert builder.with_step_defaults(config, builder.build(config).stepper).multirate.slip_substeps == 6


def test_out_must_be_a_new_or_empty_folder(tmp_path, capsys):
    busy = tmp_path / "busy"
    busy.mkdir()
    (busy / "notes.txt").write_text("mine")
    assert main(["run", str(TINY), "--out", str(busy), "--quiet"]) == 2
    assert "a non-empty folder that is not a run" in capsys.readouterr().err
    assert [p.name for p in busy.iterdir()] == ["notes.txt"]
    assert main(["run", str(TINY), "--out", str(tmp_path / ("x" * 300)), "--quiet"]) == 2
    assert "cannot be written" in capsys.readouterr().err
    empty = tmp_path / "empty"
    empty.mkdir()
    assert main(["run", str(TINY), "--out", str(empty), "--quiet", "--set", "time.steps=10"]) == 0


def test_a_run_started_from_another_folder_is_the_run_with_that_folders_positions(tmp_path, monkeypatch):
    """`sibm run --from A` starts at A's checkpointed positions and is otherwise the config's own
    run: bit for bit the run whose solutes.positions file holds those positions. Its resume reads
    its own checkpoint, not A (gone by then)."""
    monkeypatch.chdir(tmp_path)
    assert main(["run", str(TINY), "--out", "a", "--quiet", "--set", "time.steps=10", "--set", "seed=7"]) == 0
    X = io.load_checkpoint(tmp_path / "a")["X"]
    assert np.all((X >= 0) & (X < 62.5)) and not np.array_equal(X, builder.build(load_config(TINY)).X0)
    np.save(tmp_path / "x.npy", X)
    assert main(["run", str(TINY), "--out", "from", "--from", "a", "--quiet", "--set", "time.steps=20"]) == 0
    assert main(["run", str(TINY), "--out", "file", "--quiet", "--set", "time.steps=20",
                 "--set", f"solutes.positions={tmp_path / 'x.npy'}"]) == 0
    _, snapshots, _ = io.read_trajectory(tmp_path / "from")
    np.testing.assert_array_equal(snapshots["solutes"][0], X)
    assert load_config(tmp_path / "from" / io.CONFIG).run.start_from == str(tmp_path / "a")  # absolute
    for name in ("series", "snapshots"):
        a, b = io.read_trajectory(tmp_path / "from"), io.read_trajectory(tmp_path / "file")
        for key in a[name == "snapshots"]:
            np.testing.assert_array_equal(a[name == "snapshots"][key], b[name == "snapshots"][key], err_msg=key)
    shutil.rmtree(tmp_path / "a")
    assert main(["resume", "from", "--steps", "10", "--quiet"]) == 0
    assert int(io.load_checkpoint(tmp_path / "from")["step"]) == 30


def test_a_run_started_from_a_state_file_is_the_run_started_from_its_folder(tmp_path, monkeypatch, capsys):
    """`sibm export-state A a.npz` keeps A's positions, config and step (not its fluid), and
    `sibm run --from a.npz` is bit for bit the run `--from A`, after A is gone too."""
    monkeypatch.chdir(tmp_path)
    assert main(["run", str(TINY), "--out", "a", "--quiet", "--set", "time.steps=10", "--set", "seed=7"]) == 0
    assert main(["run", str(TINY), "--out", "from_folder", "--from", "a", "--quiet", "--set", "time.steps=20"]) == 0
    capsys.readouterr()
    assert main(["export-state", "a", "a.npz"]) == 0
    assert "a.npz: the positions of 5 points at step 10 of a" in capsys.readouterr().out
    state = io.load_state(tmp_path / "a.npz")
    checkpoint = io.load_checkpoint(tmp_path / "a")
    assert sorted(state) == sorted(io.STATE_KEYS)
    np.testing.assert_array_equal(state["X"], checkpoint["X"])
    assert str(state["config"]) == str(checkpoint["config"]) and int(state["step"]) == 10
    shutil.copy(tmp_path / "a" / io.CHECKPOINT, tmp_path / "checkpoint.npz")  # a checkpoint file is one too
    shutil.rmtree(tmp_path / "a")
    for name, source in (("from_file", "a.npz"), ("from_checkpoint", "checkpoint.npz")):
        assert main(["run", str(TINY), "--out", name, "--from", source, "--quiet", "--set", "time.steps=20"]) == 0
        a, b = io.read_trajectory(tmp_path / "from_folder"), io.read_trajectory(tmp_path / name)
        for part in (0, 1):
            for key in a[part]:
                np.testing.assert_array_equal(a[part][key], b[part][key], err_msg=f"{name}: {key}")


def test_every_replica_of_a_batch_started_from_a_state_starts_there(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert main(["run", str(TINY), "--out", "a", "--quiet", "--set", "time.steps=10", "--set", "seed=7"]) == 0
    X = io.load_checkpoint(tmp_path / "a")["X"]
    assert main(["run", str(TINY), "--out", "batch", "--from", "a", "--replicas", "2", "--quiet",
                 "--set", "time.steps=10"]) == 0
    for folder in replica_folders(tmp_path / "batch"):
        np.testing.assert_array_equal(io.read_trajectory(folder)[1]["solutes"][0], X, err_msg=str(folder))


def test_a_state_file_that_does_not_fit_or_load_is_refused(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    assert main(["run", str(TINY), "--out", "a", "--quiet", "--set", "time.steps=10"]) == 0
    assert main(["export-state", "a", "a.npz"]) == 0
    assert main(["export-state", "a", "a.npy"]) == 2
    assert "'a.npy': a state file is written as .npz" in capsys.readouterr().err
    assert main(["export-state", "nowhere", "b.npz"]) == 2
    assert "'nowhere': not a run folder (no config.toml)" in capsys.readouterr().err
    assert main(["export-state", "a", "a/checkpoint.npz"]) == 2  # never over a file, a run's checkpoint least of all
    assert "'a/checkpoint.npz': exists; name a new file" in capsys.readouterr().err
    assert main(["export-state", "a", "no/such/folder.npz"]) == 2
    assert "its folder 'no/such' does not exist" in capsys.readouterr().err
    assert main(["run", str(TINY), "--out", "batch", "--quiet", "--set", "time.steps=10", "--replicas", "2"]) == 0
    assert main(["export-state", "batch", "b.npz"]) == 2
    assert "'batch': a batch of 2 replicas; name one of its replica folders" in capsys.readouterr().err
    new = ["run", str(TINY), "--out", "new", "--quiet"]
    assert main([*new, "--from", "a.npz", "--set", "solutes.count=4"]) == 2
    assert "its solutes.count = 5 differs from this run's 4" in capsys.readouterr().err
    arrays = dict(np.load(tmp_path / "a.npz"))
    arrays["X"] = arrays["X"] + 1.0  # the checksum no longer matches
    np.savez(tmp_path / "tampered.npz", **arrays)
    assert main([*new, "--from", "tampered.npz"]) == 2
    assert "tampered.npz': not a state file that loads" in (err := capsys.readouterr().err) and "checksum mismatch" in err, err
    (tmp_path / "junk.npz").write_text("not an archive")
    assert main([*new, "--from", "junk.npz"]) == 2
    assert "junk.npz': not a state file that loads" in capsys.readouterr().err
    np.save(tmp_path / "x.npy", arrays["X"])
    assert main([*new, "--from", "x.npy"]) == 2
    assert "x.npy': not a state file that loads" in capsys.readouterr().err
    np.savez(tmp_path / "bare.npz", X=arrays["X"])
    assert main([*new, "--from", "bare.npz"]) == 2
    assert "bare.npz': not a state file (no checksum)" in capsys.readouterr().err
    assert main([*new, "--from", "a.npz"]) == 2  # a's seed and scheme: its noise would drive the new run again
    assert "its run has this run's seed (1) and scheme, so its noise from step 0" in capsys.readouterr().err
    assert not (tmp_path / "new").exists()


@pytest.mark.parametrize("source, overrides, message", [
    ("missing", [], "neither a state file nor a run folder (no config.toml)"),
    ("run", ["solutes.count=4"], "its solutes.count = 5 differs from this run's 4"),
    ("run", ["grid.L=70.0"], "its grid.L = 62.5 differs from this run's 70.0"),
    ("batch", [], "a batch of 2 replicas; name one of its replica folders"),
    ("no checkpoint", [], "no checkpoint that loads"),
])
def test_a_start_folder_that_does_not_fit_is_refused_before_anything_is_written(tmp_path, capsys, source, overrides,
                                                                                 message):
    folder = tmp_path / source
    if source != "missing":
        extra = ["--replicas", "2"] if source == "batch" else []
        assert main(["run", str(TINY), "--out", str(folder), "--quiet", "--set", "time.steps=10", *extra]) == 0
    if source == "no checkpoint":
        for name in (io.CHECKPOINT, io.CHECKPOINT_PREVIOUS):
            (folder / name).unlink(missing_ok=True)
    capsys.readouterr()
    argv = ["run", str(TINY), "--out", str(tmp_path / "new"), "--from", str(folder), "--quiet"]
    assert main(argv + [arg for item in overrides for arg in ("--set", item)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("sibm: error: run.start_from") and f"{str(folder)!r}: {message}" in err, err
    assert err.count("\n") == 1, err
    assert not (tmp_path / "new").exists()


@pytest.mark.parametrize("argv, message", [
    (["theory", "--particles", "-5"], "--particles -5"),
    (["theory", "--particles", "100", "--sigma", "0"], "--sigma 0.0"),
    (["theory", "--particles", "100", "--T", "inf"], "--T inf"),
    (["theory", "--particles", "100", "--vertices", "2"], "--vertices 2"),
    (["theory", "--particles", "101", "--dimers", "--spring-k", "1e4"], "--particles 101"),
    (["theory", "--particles", "100", "--dimers"], "needs --spring-k"),
    (["theory", "--particles", "100", "--spring-k", "1e4"], "needs --dimers"),
    (["theory", "--particles", "100", "--dimers", "--spring-k", "-1"], "--spring-k -1.0"),
    (["bench", "--sizes", "7"], "--sizes 7"),
    (["resume", "/nonexistent/run"], "not a run folder"),
    (["resume", str(TINY.parent), "--steps", "0"], "not a run folder"),
])
def test_bad_command_lines_exit_2_with_one_line(argv, message, capsys):
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert message in err and err.count("\n") == 1, err


def test_theory_json_is_valid(capsys):
    assert main(["theory", "--particles", "100", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["radius"] == pytest.approx(100.0, rel=1e-4)


def test_an_internal_error_exits_70_with_one_line_and_a_log(tmp_path, monkeypatch, capsys):
    def broken(config):
        raise RuntimeError("a bug")

    monkeypatch.setattr(runfolder, "build", broken)
    monkeypatch.chdir(tmp_path)
    assert main(["run", str(TINY), "--out", str(tmp_path / "run"), "--quiet"]) == 70
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "internal error: RuntimeError: a bug" in err
    assert "Traceback" in (tmp_path / "sibm-error.log").read_text()


def test_ctrl_c_before_the_first_block_leaves_a_resumable_folder(tmp_path):
    import signal
    import subprocess
    import sys
    import time

    out = tmp_path / "run"
    proc = subprocess.Popen([sys.executable, "-m", "sibm", "run", str(TINY), "--out", str(out), "--quiet"],
                            stderr=subprocess.PIPE, text=True)
    deadline = time.time() + 120
    while not (out / io.CONFIG).exists() and time.time() < deadline:
        time.sleep(0.01)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 130 and "Traceback" not in err, err
    assert main(["resume", str(out), "--quiet"]) == 0
    reference = tmp_path / "reference"
    assert main(["run", str(TINY), "--out", str(reference), "--quiet"]) == 0
    _assert_same_run(reference, out)


def test_plot_of_a_damaged_trajectory_is_bad_input(tmp_path, capsys):
    out = tmp_path / "run"
    assert main(["run", str(TINY), "--out", str(out), "--quiet", "--set", "time.steps=10"]) == 0
    (out / io.TRAJECTORY).write_bytes((out / io.TRAJECTORY).read_bytes()[:100])
    assert main(["plot", str(out)]) == 2
    assert "trajectory.h5': cannot be read" in capsys.readouterr().err
    good = tmp_path / "good"  # the damaged run as the reference of a good one is named as such
    assert main(["run", str(TINY), "--out", str(good), "--quiet", "--set", "time.steps=10"]) == 0
    assert main(["plot", str(good), "--reference", str(out)]) == 2
    assert f"--reference {str(out / io.TRAJECTORY)!r}: cannot be read" in capsys.readouterr().err


def test_a_series_folder_keeps_a_runs_records_for_compare_and_refuses_bad_names(tmp_path, monkeypatch, capsys):
    """`sibm export-series A S` writes A's config and every time series up to A's newest
    checkpoint, record for record, and nothing else; `sibm compare` reads S as it reads A (z = 0
    and D = 0 for every series) but will not pool S with A; plot, status and resume refuse S; a
    failed export leaves nothing behind."""
    monkeypatch.chdir(tmp_path)
    assert main(["run", str(TINY), "--out", "a", "--quiet", "--set", "time.steps=20", "--set", "output.equilibration=0"]) == 0
    records = io.read_series(tmp_path / "a")
    n = int(io.load_checkpoint(tmp_path / "a")["n_records"])
    assert n == min(values.shape[0] for values in records.values()) > 2
    io.append_block(tmp_path / "a", {"time": records["time"][-1:] + 1.0}, {})  # a block half-appended after it
    capsys.readouterr()
    assert main(["export-series", "a", "s"]) == 0
    assert f"s: {n} records of a's time series, up to its newest checkpoint" in capsys.readouterr().out
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a", "s"]
    assert sorted(p.name for p in (tmp_path / "s").iterdir()) == [io.CONFIG, io.TRAJECTORY]
    assert (tmp_path / "s" / io.CONFIG).read_bytes() == (tmp_path / "a" / io.CONFIG).read_bytes()
    assert io.series_source(tmp_path / "s") == str((tmp_path / "a").resolve()) and io.series_source(tmp_path / "a") is None
    kept, snapshots, _ = io.read_trajectory(tmp_path / "s")
    assert snapshots == {} and sorted(kept) == sorted(records)
    for name, values in records.items():
        np.testing.assert_array_equal(kept[name], values[:n], err_msg=name)
    assert main(["compare", "a", "s", "--json"]) in (0, 5)  # 5: agrees, but 20 steps are too few to judge
    rows = json.loads(capsys.readouterr().out)["series"]
    assert rows and all(row["z"] == 0.0 and row["ks_statistic"] == 0.0 for row in rows.values())
    assert main(["run", str(TINY), "--out", "b", "--quiet", "--set", "time.steps=20", "--set", "seed=3"]) == 0
    capsys.readouterr()
    assert main(["compare", "b", "a", "--pool-reference", "s"]) == 2
    assert "a series folder and the run it was exported from" in capsys.readouterr().err
    for command in (["plot", "s"], ["status", "s"], ["resume", "s"]):
        assert main(command) == 2, command
        assert f"'s': a series folder (sibm export-series of {(tmp_path / 'a').resolve()})" in capsys.readouterr().err
    assert main(["export-series", "a", "s"]) == 2
    assert "'s': exists; name a new folder" in capsys.readouterr().err
    assert main(["export-series", "nowhere", "t"]) == 2
    assert "'nowhere': not a run folder (no config.toml or trajectory.h5)" in capsys.readouterr().err
    assert main(["export-series", "a", "no/such/t"]) == 2
    assert "its folder 'no/such' does not exist" in capsys.readouterr().err
    (tmp_path / "new").mkdir()
    shutil.copy(tmp_path / "a" / io.CONFIG, tmp_path / "new" / io.CONFIG)
    io.create_trajectory(tmp_path / "new")
    assert main(["export-series", "new", "t"]) == 2  # a run not started: no checkpoint, no records
    assert "'new'" in capsys.readouterr().err
    (tmp_path / "a" / io.TRAJECTORY).write_bytes(b"not an HDF5 file")
    assert main(["export-series", "a", "t"]) == 2
    assert "trajectory.h5': cannot be read" in capsys.readouterr().err
    assert not (tmp_path / "t").exists() and not list(tmp_path.glob(".t.partial-*"))
    assert main(["run", str(TINY), "--out", "batch", "--quiet", "--set", "time.steps=10", "--replicas", "2"]) == 0
    assert main(["export-series", "batch", "t"]) == 2
    assert "'batch': a batch of 2 replicas" in capsys.readouterr().err
