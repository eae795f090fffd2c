"""`sibm sweep` (sibm.sweep): the points of a sweep, each an ordinary run folder that is bit for bit
`sibm run` with the point's overrides; a stopped sweep continues (finished points skipped,
interrupted ones resumed bit for bit); bad input refused before anything runs; results and plot."""

import json
import os
import shutil
import signal
import subprocess
import sys
import threading
import time
import tomllib
from pathlib import Path

import h5py
import numpy as np
import pytest

from sibm import io, runfolder, sweep
from sibm.cli import main, parser
from sibm.config import ConfigError, load_config, parse_config

pytest.importorskip("distributed")

TINY = Path(__file__).parent.parent / "examples" / "tiny.toml"


def test_points_are_the_product_of_the_values_and_seeds():
    key, values = sweep.parse_vary("solutes.spring_k=1e-1, 1,10")
    assert key == "solutes.spring_k" and values == [0.1, 1, 10]
    assert sweep.parse_vary_log("solutes.spring_k=0.1:1000:5")[1] == [0.1, 1.0, 10.0, 100.0, 1000.0]
    pts = sweep.points([("solutes.count", [3, 6]), ("fluid.mu", [1.0, 2.0])], [4, 5])
    assert len(pts) == 8 and len({p.name for p in pts}) == 8
    assert pts[0].values == {"solutes.count": 3, "fluid.mu": 1.0, "seed": 4}
    assert pts[0].overrides == ("solutes.count=3", "fluid.mu=1.0", "seed=4")
    assert pts[-1].values == {"solutes.count": 6, "fluid.mu": 2.0, "seed": 5}
    assert [p.values["seed"] for p in pts[:2]] == [4, 5]  # seeds vary fastest, the first key slowest
    for bad, match in (("solutes.count", "expected section.key=values"), ("=1,2", "name a config key"),
                       ("solutes.count=", "no values")):
        with pytest.raises(ConfigError, match=match):
            sweep.parse_vary(bad)
    for bad in ("k=1:10", "k=0:10:3", "k=1:10:1", "k=a:b:c"):
        with pytest.raises(ConfigError, match="--vary-log"):
            sweep.parse_vary_log(bad)
    with pytest.raises(ConfigError, match="varied twice"):
        sweep.points([("solutes.count", [3]), ("solutes.count", [4])], [0])
    with pytest.raises(ConfigError, match="with --seeds"):
        sweep.points([sweep.parse_vary("seed=1,2")], [0])  # seeds vary with --seeds, or zipped


def test_zipped_keys_vary_together_in_the_command_lines_order(tmp_path):
    pts = sweep.points([("solutes.spring_k", [10.0, 100.0, 1000.0]), ("membrane.radius", [42.0, 41.0, 40.0])], [0, 1],
                       zipped=True)
    assert [p.values for p in pts[::2]] == [{"solutes.spring_k": k, "membrane.radius": r, "seed": 0}
                                            for k, r in ((10.0, 42.0), (100.0, 41.0), (1000.0, 40.0))]
    assert [p.values["seed"] for p in pts[:2]] == [0, 1] and len(pts) == 6
    own = sweep.points([("solutes.spring_k", [10.0, 100.0]), ("seed", [7, 3])], None, zipped=True)
    assert [(p.name, p.overrides) for p in own] == [("000_spring_k=10_seed=7", ("solutes.spring_k=10.0", "seed=7")),
                                                    ("001_spring_k=100_seed=3", ("solutes.spring_k=100.0", "seed=3"))]
    for seeds, values, match in (([0], [7, 3], "with --seeds"), (None, [7, -1], "-1 is not an integer seed"),
                                 (None, [7, True], "True is not an integer seed")):
        with pytest.raises(ConfigError, match=match):
            sweep.points([("solutes.spring_k", [10.0, 100.0]), ("seed", values)], seeds, zipped=True)
    with pytest.raises(ConfigError, match="give the seeds"):
        sweep.points([("solutes.spring_k", [10.0, 100.0])], None, zipped=True)
    with pytest.raises(ConfigError, match=r"same number of values \(solutes.count: 2, fluid.mu: 1\)"):
        sweep.points([("solutes.count", [3, 6]), ("fluid.mu", [1.0])], [0], zipped=True)
    args = parser().parse_args(["sweep", str(TINY), "--vary-log", "fluid.mu=1:4:2", "--vary", "solutes.count=3,6",
                                "--zip"])
    assert args.zip and args.varied == [("vary_log", "fluid.mu=1:4:2"), ("vary", "solutes.count=3,6")]
    config, varied = parse_config(tomllib.loads(TINY.read_text())), [("fluid.mu", [1.0, 4.0]), ("solutes.count", [3, 6])]
    spec = sweep.plan(config, varied, [0], tmp_path / "zipped", zipped=True)
    assert spec["zip"] and [p["overrides"][:2] for p in spec["points"]] == [["fluid.mu=1.0", "solutes.count=3"],
                                                                          ["fluid.mu=4.0", "solutes.count=6"]]
    assert sweep.plan(config, varied, [0], tmp_path / "zipped", zipped=True) == spec  # the same sweep again
    with pytest.raises(io.FolderError, match="holds a different sweep"):
        sweep.plan(config, varied, [0], tmp_path / "zipped")  # the product of the same values is another sweep


def _series(folder: Path) -> dict:
    with h5py.File(folder / io.TRAJECTORY, "r") as f:
        out = {f"series/{k}": f["series"][k][()] for k in f["series"]}
        out.update({f"snapshots/{k}": f["snapshots"][k][()] for k in f["snapshots"]})
    return out


def _assert_same_run(a: Path, b: Path):
    x, y = _series(a), _series(b)
    assert x.keys() == y.keys()
    for name in x:
        assert np.array_equal(x[name], y[name]), name


def test_sweep_runs_each_point_as_sibm_run_and_continues_where_it_stopped(tmp_path, capsys):
    out = tmp_path / "sweep"
    args = ["sweep", str(TINY), "--vary", "solutes.count=3,6", "--seeds", "2", "--out", str(out), "--workers", "2"]
    assert main(args) == 0
    spec = json.loads((out / sweep.SWEEP).read_text())
    names = [p["name"] for p in spec["points"]]
    assert names == ["000_count=3_seed=1", "001_count=3_seed=2", "002_count=6_seed=1", "003_count=6_seed=2"]
    # each point is the plain run of its overrides, bit for bit
    for point in spec["points"]:
        alone = tmp_path / f"alone-{point['name']}"
        runfolder.start(load_config(TINY, point["overrides"]), alone, quiet=True)
        _assert_same_run(out / "runs" / point["name"], alone)
    results = json.loads((out / sweep.RESULTS_JSON).read_text())
    assert [r["outcome"] for r in results["runs"]] == ["done"] * 4
    row = results["runs"][1]
    summary = json.loads((out / "runs" / names[1] / io.SUMMARY).read_text())
    assert row["solutes.count"] == 3 and row["seed"] == 2
    assert row["temperature.mean"] == summary["temperature"]["mean"]
    group = [g for g in results["by_value"] if g["solutes.count"] == 3][0]
    assert group["runs"] == 2
    means = [results["runs"][i]["temperature.mean"] for i in (0, 1)]
    ses = [results["runs"][i]["temperature.stderr"] for i in (0, 1)]
    assert group["temperature.mean"] == pytest.approx(np.mean(means), rel=1e-14)
    assert group["temperature.stderr"] == pytest.approx(np.hypot(*ses) / 2, rel=1e-14)
    csv_lines = (out / sweep.RESULTS_CSV).read_text().splitlines()
    assert len(csv_lines) == 5 and csv_lines[0].startswith("name,solutes.count,seed,outcome,")

    # stop it: point 1 as if killed one block before its end (its newest checkpoint lost), point 3
    # never started; the rest are done and must not run again
    reference = tmp_path / "reference"
    shutil.copytree(out / "runs" / names[1], reference)
    (out / "runs" / names[1] / io.CHECKPOINT).unlink()
    for path in (out / "runs" / names[3]).iterdir():  # as if killed before its step-0 checkpoint
        if path.name not in (io.CONFIG, io.LOCK):
            path.unlink()
    done_before = (out / "runs" / names[0] / io.TRAJECTORY).stat().st_mtime_ns
    assert sweep.point_state(out / "runs" / names[1]) == "unfinished"
    _assert_status(out, names, capsys)
    capsys.readouterr()
    assert main(["resume", str(out), "--workers", "2"]) == 0
    assert "4 points, 2 ended before, 2 to run" in capsys.readouterr().err
    assert (out / "runs" / names[0] / io.TRAJECTORY).stat().st_mtime_ns == done_before
    _assert_same_run(out / "runs" / names[1], reference)
    _assert_same_run(out / "runs" / names[3], tmp_path / f"alone-{names[3]}")
    assert main(args) == 0  # the same command again: nothing to run
    assert "0 to run" in capsys.readouterr().err

    # a different sweep in the same folder is refused; the plot is drawn
    assert main(["sweep", str(TINY), "--vary", "solutes.count=3,7", "--out", str(out)]) == 2
    assert "holds a different sweep" in capsys.readouterr().err
    assert main(["plot", str(out)]) == 0
    assert (out / "sweep.png").stat().st_size > 0


def _status(folder, capsys) -> dict:
    capsys.readouterr()
    assert main(["status", str(folder), "--json"]) == 0
    return json.loads(capsys.readouterr().out)


def _assert_status(out, names, capsys):
    """`sibm status` of the stopped sweep: point 1 unfinished at its older checkpoint, point 3 (its
    config written, no checkpoint yet) new with the planned steps. A folder whose lock is held is
    running, with the holder's PID, unless it has ended (a batch holds its ended replicas' locks);
    its rate comes from its two checkpoints only when both were written after the lock was taken."""
    steps = load_config(out / "runs" / names[0] / io.CONFIG).time.steps
    ck1 = int(io.load_checkpoint(out / "runs" / names[1])["step"])
    assert 0 < ck1 < steps
    status = _status(out, capsys)
    runs = {r["name"]: r for r in status["runs"]}
    assert [runs[n]["state"] for n in names] == ["done", "unfinished", "done", "new"]
    assert runs[names[1]]["checkpoint_step"] == ck1 and runs[names[1]]["step"] == steps  # its records ran ahead
    assert not any(r["monte_carlo"] for r in runs.values())
    assert (runs[names[3]]["steps"], runs[names[3]]["step"], runs[names[3]]["checkpoint_step"]) == (steps, 0, None)
    assert runs[names[3]]["total_time"] == steps * load_config(out / "runs" / names[0] / io.CONFIG).time.dt
    assert status["fraction_done"] == pytest.approx((3 * steps) / (4 * steps)) and status["seconds_left"] is None
    with io.FolderLock(out / "runs" / names[0]), io.FolderLock(out / "runs" / names[1]):
        runs = {r["name"]: r for r in _status(out, capsys)["runs"]}
        assert runs[names[0]]["state"] == "done" and runs[names[0]]["steps_per_s"] is None
        assert runs[names[1]]["state"] == "running" and runs[names[1]]["pid"] == str(os.getpid())
        assert runs[names[1]]["steps_per_s"] is None  # one checkpoint generation left
    longer = out.parent / "longer"  # point 0 with twice the steps: unfinished, and running while locked
    shutil.copytree(out / "runs" / names[0], longer)
    (longer / io.CONFIG).write_text((longer / io.CONFIG).read_text().replace(f"steps = {steps}\n", f"steps = {2 * steps}\n"))
    with io.FolderLock(longer):
        previous = int(np.load(longer / io.CHECKPOINT_PREVIOUS)["step"])
        later = (longer / io.LOCK).stat().st_mtime + 1.0
        os.utime(longer / io.CHECKPOINT_PREVIOUS, (later, later))
        os.utime(longer / io.CHECKPOINT, (later + 10.0, later + 10.0))
        status = _status(longer, capsys)
        row = status["runs"][0]
        assert row["state"] == "running" and row["steps_per_s"] == pytest.approx((steps - previous) / 10.0)
        assert status["seconds_left"] == pytest.approx(steps / row["steps_per_s"]) and status["fraction_done"] == 0.5
        assert main(["status", str(longer)]) == 0
        text = capsys.readouterr().out
        assert text.startswith(f"{longer}: 1 run: 1 running; 50.0 % of all steps, about ")
        assert f"running (PID {os.getpid()})" in text and "steps/s, about " in text
    assert main(["status", str(out)]) == 0
    assert capsys.readouterr().out.startswith(f"{out}: 4 runs: 2 done, 1 unfinished, 1 new; 75.0 % of all steps\n")
    assert main(["status", str(out / "runs")]) == 2
    assert "not a run, batch or sweep folder" in capsys.readouterr().err


def test_a_killed_sweep_resumes_its_point_bit_for_bit(tmp_path, capsys):
    """The whole sweep (client, cluster and worker) killed by SIGKILL while its point runs, as when
    a session ends: `sibm status` then says the point is unfinished (the lock died with its
    process), and the same command again resumes it from its checkpoint to the run that was never
    killed, bit for bit."""
    out = tmp_path / "sweep"
    args = ["sweep", str(TINY), "--vary", "solutes.count=5", "--out", str(out), "--workers", "1",
            "--set", "time.steps=6000", "--set", "output.checkpoint_every=100", "--set", "output.snapshot_every=1000"]
    proc = subprocess.Popen([sys.executable, "-m", "sibm", *args], stderr=subprocess.DEVNULL, start_new_session=True)
    point = out / "runs" / "000_count=5_seed=1"
    deadline = time.time() + 180
    try:
        while time.time() < deadline:
            if (point / io.CHECKPOINT).exists() and io.run_state(point).holder and io.run_state(point).step >= 300:
                break
            time.sleep(0.05)
    finally:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait(timeout=60)
    while io.lock_holder(point) and time.time() < deadline:  # the worker dies a moment after the client
        time.sleep(0.05)
    killed = _status(out, capsys)["runs"][0]
    assert killed["state"] == "unfinished" and killed["pid"] is None, killed
    assert 300 <= killed["checkpoint_step"] < 6000
    assert main(args) == 0
    assert "1 point, 0 ended before, 1 to run" in capsys.readouterr().err
    alone = tmp_path / "alone"
    runfolder.start(load_config(TINY, ["time.steps=6000", "output.checkpoint_every=100", "output.snapshot_every=1000",
                                       "solutes.count=5"]), alone, quiet=True)
    _assert_same_run(point, alone)


def test_bad_sweeps_are_refused_before_anything_runs(tmp_path, capsys):
    out = tmp_path / "bad"
    assert main(["sweep", str(TINY), "--vary", "solutes.count=3,-1", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "sweep point 001_count=-1_seed=1" in err and "solutes.count" in err
    assert not out.exists()
    for extra, match in ((["--seeds", "0"], "--seeds"), (["--seeds", "1,1"], "distinct"), ([], "at least one --vary"),
                         (["--seeds", "2", "--workers", "0"], "--workers")):
        assert main(["sweep", str(TINY), "--out", str(out)] + extra) == 2
        assert match in capsys.readouterr().err
    (tmp_path / "full").mkdir()
    (tmp_path / "full" / "x").write_text("")
    assert main(["sweep", str(TINY), "--seeds", "2", "--out", str(tmp_path / "full")]) == 2
    assert "not a sweep" in capsys.readouterr().err


def test_a_run_can_start_off_the_main_thread(tmp_path):
    """Dask runs each point in a worker thread, where Python cannot install a SIGINT handler."""
    outcome = {}
    worker = threading.Thread(target=lambda: outcome.setdefault(
        "value", runfolder.start(load_config(TINY, ["time.steps=10"]), tmp_path / "run", quiet=True)))
    worker.start()
    worker.join()
    assert outcome["value"].value == "done"
