"""Configs, the CLI, output files, checkpoints and resume."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import h5py
import numpy as np
import pytest

from sibm.cli import EXIT_BAD_INPUT, main
from sibm.config import ConfigError, load_config, parse_config
from sibm.io import load_checkpoint, read_modal_temperature, read_trajectory

ROOT = Path(__file__).resolve().parents[1]
TINY = ROOT / "examples" / "tiny.toml"


def _write(tmp_path, text, name="c.toml"):
    p = tmp_path / name
    p.write_text(text)
    return p


BAD_INPUTS = {
    "wrong type": ("[grid]\nN = 'sixty-four'\n", "grid.N = 'sixty-four'"),
    "unknown key": ("[grid]\nN = 8\nspacing = 3.0\n", "grid.spacing: unknown key"),
    "unknown section": ("[fluids]\nT = 300.0\n", "fluids: unknown key"),
    "non-positive viscosity": ("[fluid]\nmu = 0.0\n", "fluid.mu = 0.0"),
    "non-positive temperature": ("[fluid]\nT = -5.0\n", "fluid.T = -5.0"),
    "unusable grid": ("[grid]\nN = 9\nL = 100.0\n", "grid.N = 9"),
    "vesicle larger than box": ("[grid]\nN = 16\nL = 125.0\n[membrane]\nenabled = true\nradius = 70.0\n", "membrane.radius = 70"),
    "more solutes than fit": ("[grid]\nN = 16\nL = 250.0\n[solutes]\ncount = 100000\nstokes_radius = 2.0\n"
                              "[confinement]\nkind = 'sphere'\nradius = 60.0\n", "do not fit"),
}


@pytest.mark.parametrize("case", sorted(BAD_INPUTS))
def test_bad_input_is_refused_and_nothing_is_written(tmp_path, case, capsys):
    text, expected = BAD_INPUTS[case]
    path = _write(tmp_path, text)
    with pytest.raises(ConfigError, match=expected.replace("(", r"\(").replace(".", r"\.")):
        load_config(path)
    out = tmp_path / "run"
    assert main(["run", str(path), "--out", str(out), "--quiet"]) == 2
    assert expected.split(":")[0].split(" =")[0] in capsys.readouterr().err
    assert not out.exists()


def test_unreadable_files_and_positions_outside_the_box(tmp_path, capsys):
    out = tmp_path / "run"
    assert main(["run", str(tmp_path / "missing.toml"), "--out", str(out)]) == 2
    assert "cannot be read" in capsys.readouterr().err
    assert main(["run", str(_write(tmp_path, "[grid\nN=8")), "--out", str(out)]) == 2
    assert "not valid TOML" in capsys.readouterr().err
    cfg = "[grid]\nN = 8\nL = 62.5\n[solutes]\ncount = 2\npositions = 'p.txt'\n"
    assert main(["run", str(_write(tmp_path, cfg)), "--out", str(out)]) == 2
    assert "solutes.positions" in capsys.readouterr().err
    (tmp_path / "p.txt").write_text("1 2 3\n70 1 1\n")
    assert main(["run", str(_write(tmp_path, cfg)), "--out", str(out)]) == 2
    assert "solute 1 at [70.0, 1.0, 1.0] is outside the box" in capsys.readouterr().err
    assert main(["run", str(TINY), "--set", "grid.N", "--out", str(out)]) == 2
    assert not out.exists()


def test_cross_key_checks():
    with pytest.raises(ConfigError, match="needs membrane.enabled"):
        parse_config({"confinement": {"kind": "membrane"}, "solutes": {"count": 3}})
    with pytest.raises(ConfigError, match="multiple of output.every"):
        parse_config({"output": {"every": 3, "checkpoint_every": 10}})
    with pytest.raises(ConfigError, match="even number"):
        parse_config({"solutes": {"count": 3, "dimers": True}})


def _series(folder):
    return read_trajectory(folder)


def _assert_same_run(a, b):
    sa, na, fa = _series(a)
    sb, nb, fb = _series(b)
    assert sa.keys() == sb.keys() and na.keys() == nb.keys()
    for k in sa:
        np.testing.assert_array_equal(sa[k], sb[k], err_msg=k)
    for k in na:
        np.testing.assert_array_equal(na[k], nb[k], err_msg=k)
    ca, cb = load_checkpoint(a), load_checkpoint(b)
    for k in ca:
        np.testing.assert_array_equal(ca[k], cb[k], err_msg=k)


def test_end_to_end_run_plot_check_and_summary(tmp_path, capsys):
    out = tmp_path / "run"
    assert main(["run", str(TINY), "--out", str(out), "--quiet", "--set", "output.equilibration=10.0"]) == 0
    for name in ("config.toml", "trajectory.h5", "trajectory.xdmf", "checkpoint.npz", "summary.json"):
        assert (out / name).exists(), name
    series, snapshots, faces = _series(out)
    assert series["step"][0] == 0 and series["step"][-1] == 40 and np.all(np.diff(series["step"]) == 2)
    assert snapshots["solutes"].shape == (5, 5, 3) and faces is None
    assert "volume" not in series and "wall_pressure" not in series  # absent, not zero
    summary = json.loads((out / "summary.json").read_text())
    keep = series["time"] >= 10.0
    assert abs(summary["temperature"]["mean"] - series["temperature"][keep].mean()) < 1e-9
    assert summary["temperature"]["stderr"] > 0
    modal, on_K = read_modal_temperature(out)
    assert modal.shape == ((8**3 - 8) // 2 + 7,) and on_K.sum() == 7 and np.all(modal > 0)
    assert main(["plot", str(out)]) == 0 and (out / "plot.png").stat().st_size > 1000
    assert main(["check", str(TINY)]) == 0
    assert main(["check", str(TINY), "--probe-steps", "-1"]) == 2
    assert main(["theory", "--particles", "100"]) == 0
    assert "radius: 99.999" in capsys.readouterr().out
    assert main(["theory", "--particles", "100", "--vertices", "642", "--json"]) == 0
    assert '"radius_literal_model": 272.21' in capsys.readouterr().out
    assert main(["run", str(TINY), "--out", str(out)]) == 2  # refuses to overwrite a run


def test_resolved_config_reruns_identically(tmp_path):
    a, b = tmp_path / "a", tmp_path / "b"
    assert main(["run", str(TINY), "--out", str(a), "--quiet"]) == 0
    assert main(["run", str(a / "config.toml"), "--out", str(b), "--quiet"]) == 0
    _assert_same_run(a, b)
    assert (a / "config.toml").read_text() == (b / "config.toml").read_text()


@pytest.mark.parametrize("slip_noise", ["independent", "averaged"])
def test_resume_is_bit_for_bit(tmp_path, slip_noise):
    """Also with the averaged slip noise, whose step n draws step n + 1's 𝒩 from that step's key."""
    full, part = tmp_path / "full", tmp_path / "part"
    noise = ["--set", f"time.slip_noise={slip_noise}"]
    assert main(["run", str(TINY), "--out", str(full), "--quiet", *noise]) == 0
    assert main(["run", str(TINY), "--out", str(part), "--quiet", "--set", "time.steps=20", *noise]) == 0
    assert main(["resume", str(part), "--steps", "20", "--quiet"]) == 0
    _assert_same_run(full, part)


def test_a_run_from_before_a_new_key_resumes(tmp_path):
    """A checkpoint written before a key existed (its config lacks implicit.divergence_correction)
    resumes: a key at its default is no difference; the run is still bit for bit the whole one."""
    from sibm.io import save_checkpoint

    full, part = tmp_path / "full", tmp_path / "part"
    assert main(["run", str(TINY), "--out", str(full), "--quiet"]) == 0
    assert main(["run", str(TINY), "--out", str(part), "--quiet", "--set", "time.steps=20"]) == 0
    ck = dict(load_checkpoint(part))
    text = str(ck["config"])
    assert "divergence_correction = false" in text
    ck["config"] = np.asarray(text.replace("divergence_correction = false\n", ""))
    save_checkpoint(part, ck)
    assert main(["resume", str(part), "--steps", "20", "--quiet"]) == 0
    _assert_same_run(full, part)


def _cli(*args):
    return [sys.executable, "-m", "sibm", *args]


KILL_CONFIG = """seed = 3
[grid]
N = 16
L = 125.0
[time]
steps = 100000
[solutes]
count = 20
[output]
every = 5
snapshot_every = 50
checkpoint_every = 50
"""


def test_a_closed_output_pipe_is_not_an_internal_error(tmp_path, monkeypatch):
    """`sibm status DIR | head`: the write that meets the closed pipe ends the command with 141,
    without an internal-error line or a sibm-error.log in the folder it only reads."""
    out = tmp_path / "run"
    assert main(["run", str(TINY), "--out", str(out), "--quiet", "--set", "time.steps=10"]) == 0

    class ClosedPipe:
        def write(self, text):
            raise BrokenPipeError(32, "Broken pipe")

        def flush(self):
            pass

    monkeypatch.setattr(sys, "stdout", ClosedPipe())
    assert main(["status", str(out)]) == 141
    assert not (out / "sibm-error.log").exists()


def test_status_of_several_folders_checks_them_all_before_printing(tmp_path, capsys):
    """`sibm status A B`: one block of lines per folder in the order given, `--json` a list of the
    one-folder objects; a folder that is not a run refuses the command before anything is printed."""
    import json

    a, b = tmp_path / "a", tmp_path / "b"
    assert main(["run", str(TINY), "--out", str(a), "--quiet", "--set", "time.steps=10"]) == 0
    assert main(["run", str(TINY), "--out", str(b), "--quiet", "--set", "time.steps=20"]) == 0
    capsys.readouterr()
    assert main(["status", str(a), str(b)]) == 0
    heads = [line for line in capsys.readouterr().out.splitlines() if not line.startswith(" ")]
    assert heads == [f"{a}: 1 run: 1 done; 100.0 % of all steps", f"{b}: 1 run: 1 done; 100.0 % of all steps"]
    assert main(["status", str(a), str(b), "--json"]) == 0
    objects = json.loads(capsys.readouterr().out)
    assert [o["folder"] for o in objects] == [str(a), str(b)]
    assert [o["runs"][0]["steps"] for o in objects] == [10, 20]
    assert main(["status", str(a), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["folder"] == str(a)  # one folder: the object itself
    assert main(["status", str(a), str(tmp_path / "missing")]) == 2
    captured = capsys.readouterr()
    assert captured.out == "" and "missing" in captured.err


def test_a_reader_holding_the_trajectory_open_does_not_stop_the_run(tmp_path):
    """A notebook (here this process) keeps trajectory.h5 open with HDF5's default file locking
    while the run appends its blocks: with HDF5's lock on the writer too, the first append would
    fail ("unable to lock file"); the writer opens without it (the folder lock keeps one writer)."""
    config = _write(tmp_path, KILL_CONFIG.replace("steps = 100000", "steps = 600"))
    out = tmp_path / "run"
    proc = subprocess.Popen(_cli("run", str(config), "--out", str(out), "--quiet"), stderr=subprocess.PIPE, text=True)
    deadline = time.time() + 120
    while not (out / "trajectory.h5").exists() and time.time() < deadline:
        time.sleep(0.05)
    reader = None
    while reader is None and time.time() < deadline:
        try:
            reader = h5py.File(out / "trajectory.h5", "r")
        except OSError:  # created but not yet closed by the writer
            time.sleep(0.05)
    assert reader is not None and proc.poll() is None  # held open while the run still has blocks to append
    try:
        assert proc.wait(timeout=300) == 0, proc.stderr.read()
    finally:
        reader.close()
    assert int(load_checkpoint(out)["step"]) == 600
    assert len(read_trajectory(out)[0]["time"]) == 600 // 5 + 1


@pytest.mark.parametrize("sig", [signal.SIGKILL, signal.SIGINT])
def test_killed_run_stays_readable_and_resumes(tmp_path, sig):
    config = _write(tmp_path, KILL_CONFIG)
    out = tmp_path / "run"
    proc = subprocess.Popen(_cli("run", str(config), "--out", str(out), "--quiet"), stderr=subprocess.PIPE)
    deadline = time.time() + 120
    while time.time() < deadline:
        if (out / "checkpoint.npz").exists() and int(load_checkpoint(out)["step"]) >= 200:
            break
        time.sleep(0.2)
    proc.send_signal(sig)
    proc.wait(timeout=120)
    if sig == signal.SIGINT:
        assert proc.returncode == 130
    with h5py.File(out / "trajectory.h5", "r") as f:  # readable after the kill
        written = f["series/time"].shape[0]
    ck = load_checkpoint(out)
    step = int(ck["step"])
    # at most one block of records beyond the checkpoint is lost (it is recomputed on resume)
    assert int(ck["n_records"]) <= written <= int(ck["n_records"]) + 50 // 5
    assert subprocess.run(_cli("resume", str(out), "--steps", "50", "--quiet")).returncode == 0
    reference = tmp_path / "reference"
    assert main(["run", str(config), "--out", str(reference), "--quiet", "--set", f"time.steps={step + 50}"]) == 0
    _assert_same_run(out, reference)


@pytest.mark.parametrize("extra, expected", [
    (["membrane.enabled=true", "membrane.subdivisions=2", "membrane.radius=30.0", "membrane.gamma=5e8",
      "membrane.kappa_s=2.5871e6", "solutes.count=6", "confinement.kind=membrane"],
     {"volume", "radius", "pressure_jump", "energy_bending", "energy_tension", "energy_shear", "energy_interaction"}),
    (["solutes.count=6", "confinement.kind=sphere", "confinement.radius=30.0"], {"wall_pressure", "energy_interaction"}),
])
def test_vesicle_and_well_runs_record_their_series_and_plot(tmp_path, extra, expected):
    out = tmp_path / "run"
    sets = [f"--set={s}" for s in ["grid.N=16", "grid.L=125.0", "time.steps=20", *extra]]
    assert main(["run", str(TINY), "--out", str(out), "--quiet", *sets]) == 0
    series, snapshots, faces = read_trajectory(out)
    assert expected <= set(series) and np.all(np.isfinite(series["temperature"]))
    assert ("membrane" in snapshots) == ("volume" in expected) == (faces is not None)
    if "volume" in expected:
        assert abs(series["radius"][0] / 30.0 - 1) < 0.02
    assert main(["plot", str(out)]) == 0 and (out / "plot.png").exists()
    assert (out / "snapshots.png").exists() == ("volume" in expected)
    if "volume" in expected:  # drawn against a reference run (itself here, then its series folder); a folder
        assert main(["plot", str(out), "--reference", str(out)]) == 0  # without a trajectory is refused
        assert main(["export-series", str(out), str(tmp_path / "series")]) == 0
        assert main(["plot", str(out), "--reference", str(tmp_path / "series")]) == 0
        assert main(["plot", str(out), "--reference", str(tmp_path)]) == EXIT_BAD_INPUT
    else:
        assert main(["plot", str(out), "--reference", str(out)]) == EXIT_BAD_INPUT  # not a vesicle run
    assert main(["check", str(TINY), "--probe-steps", "5", *sets]) == 0  # stable, and a free solute sets no limit
    text = (out / "trajectory.xdmf").read_text()
    assert text.count("<Time Value=") == len(snapshots["time"]) and ("Triangle" in text) == (faces is not None)
    import xml.etree.ElementTree as ET

    root = ET.fromstring(text)  # well-formed XML
    assert root.tag == "Xdmf" and len(root.find("Domain/Grid")) == len(snapshots["time"])


def test_compare_agrees_with_itself_and_sees_a_changed_temperature(tmp_path, capsys):
    a, b = tmp_path / "a", tmp_path / "b"
    assert main(["run", str(TINY), "--out", str(a), "--quiet"]) == 0
    assert main(["run", str(TINY), "--out", str(b), "--quiet", "--set", "fluid.T=622.32", "--set", "seed=2"]) == 0
    capsys.readouterr()
    # 21 records are at most 21 effective samples: too short to judge by default (exit 5) ...
    assert main(["compare", str(a), str(a), "--json"]) == 5
    short = json.loads(capsys.readouterr().out)
    assert not short["agree"] and short["verdict"] == "inconclusive" and short["too_short"] == list(short["series"])
    assert all(row["verdict"] == "too short" and row["effective_samples"] < 100 for row in short["series"].values())
    # ... and judged with a lower bar
    assert main(["compare", str(a), str(a), "--json", "--min-samples", "10"]) == 0
    same = json.loads(capsys.readouterr().out)
    assert same["agree"] and "temperature" in same["series"] and not same["too_short"]
    assert all(row["z"] == 0 and row["ks_statistic"] == 0 for row in same["series"].values())
    # twice the temperature: the measured fluid temperature differs by ~311 K against SEs of ~10 K
    assert main(["compare", str(b), str(a), "--series", "temperature", "--json", "--min-samples", "10"]) == 4
    hot = json.loads(capsys.readouterr().out)
    assert hot["verdict"] == "disagree" and hot["differs"] == ["temperature"]
    row = hot["series"]["temperature"]
    assert row["z"] > 10 and not row["agree"]
    assert abs(row["run"]["mean"] / row["reference"]["mean"] - 2) < 0.2
    assert main(["compare", str(a), str(b), "--series", "radius"]) == 2
    assert "not recorded by every run compared" in capsys.readouterr().err
    assert main(["compare", str(a), str(tmp_path)]) == 2
    assert main(["compare", str(a), str(b), "--after", "1e9"]) == 2
    assert main(["compare", str(a), str(b), "--min-samples", "0"]) == 2
    assert main(["compare", str(a), str(b), "--max-z", "nan"]) == 2


def test_compare_pools_chains_and_sees_a_pooled_chain_of_another_law(tmp_path, capsys):
    """Two seeds of one config pooled as the reference: the records add up and the pooled SE is
    smaller than either seed's. A reference pooled from a run at T and one at 2T has the mean of a
    run at 1.5T, which its z cannot tell apart; its chains disagree among themselves, and that
    alone makes it differ (exit 4), with the KS test's bar lowered below its p. A folder named
    twice is refused."""
    a, b, hot, mid = tmp_path / "a", tmp_path / "b", tmp_path / "hot", tmp_path / "mid"
    assert main(["run", str(TINY), "--out", str(a), "--quiet"]) == 0
    assert main(["run", str(TINY), "--out", str(b), "--quiet", "--set", "seed=2"]) == 0
    assert main(["run", str(TINY), "--out", str(hot), "--quiet", "--set", "fluid.T=622.32", "--set", "seed=3"]) == 0
    assert main(["run", str(TINY), "--out", str(mid), "--quiet", "--set", "fluid.T=466.74", "--set", "seed=4"]) == 0
    capsys.readouterr()
    args = ["--series", "temperature", "--json", "--min-samples", "10"]
    assert main(["compare", str(hot), str(a), *args]) == 4
    alone = json.loads(capsys.readouterr().out)["series"]["temperature"]
    assert main(["compare", str(hot), str(a), "--pool-reference", str(b), *args]) == 4
    pooled = json.loads(capsys.readouterr().out)
    row = pooled["series"]["temperature"]
    assert pooled["pool_reference"] == [str(b)] and row["reference"]["n"] == 2 * alone["reference"]["n"]
    assert row["reference"]["stderr"] < alone["reference"]["stderr"] and row["chains_agree"]
    # --min-p 0.001: the KS test sees the mixture of two laws (p = 0.003 here); only the chains' spread should decide
    assert main(["compare", str(mid), str(a), "--pool-reference", str(hot), *args, "--min-p", "0.001"]) == 4
    mixed = json.loads(capsys.readouterr().out)["series"]["temperature"]
    assert abs(mixed["z"]) <= 3 and mixed["ks_p_value"] >= 0.001  # the pooled mean agrees ...
    assert not mixed["chains_agree"] and mixed["chains_z"] > 10 and mixed["verdict"] == "differs"  # ... its chains do not
    assert main(["compare", str(mid), str(a), "--pool-reference", str(hot), "--series", "temperature",
                 "--min-samples", "10"]) == 4
    assert "DIFFERS among the pooled chains: temperature" in capsys.readouterr().out
    assert main(["compare", str(a), str(b), "--pool-reference", str(tmp_path)]) == 2
    assert "not a run folder" in capsys.readouterr().err
    assert main(["compare", str(a), str(b), "--pool-run", str(a)]) == 2
    assert "named twice" in capsys.readouterr().err


def test_snapshot_picks_add_the_cut_and_halfway_after_it():
    from sibm.plots import snapshot_picks

    times = np.arange(11) * 100.0
    assert snapshot_picks(times) == [0, 10]
    assert snapshot_picks(times, 420.0) == [0, 4, 7, 10]  # halfway from 400 to 1000 is 700
    assert snapshot_picks(times, 2000.0) == [0, 10]  # a cut after the run's end draws none
