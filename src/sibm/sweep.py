"""Parameter sweeps (``sibm sweep``): one ordinary run folder per value and seed, run on Dask.

A sweep folder holds ``sweep.json`` (the resolved base config, the varied keys and values, the
seeds, the points), one run folder per point under ``runs/``, and ``results.csv`` /
``results.json`` (each point's varied values, outcome and the summary means and standard errors
of its series; rewritten after every point that ends). Each point is a plain ``sibm run`` of the
base config with its overrides, with its own checkpoints, so a sweep that is stopped continues
where it was: rerun the same command (or ``sibm resume SWEEP_DIR``) and finished points are
skipped, interrupted ones resume from their checkpoints, new ones start. A point that diverged is
not rerun (its run would diverge again, bit for bit); its outcome says so.

The points run as tasks on a Dask distributed cluster: a ``LocalCluster`` of ``workers`` processes
(one thread each; JAX threads each step itself) by default, or the scheduler at ``scheduler`` (a
cluster started by dask-jobqueue, dask-kubernetes or ``dask scheduler``/``dask worker``; the sweep
folder must then be on a file system every worker sees, at the same path). Dask is the optional
dependency ``sibm[sweep]``.
"""

import csv
import itertools
import json
import logging
import os
import sys
import time
import tomllib
from pathlib import Path
from typing import NamedTuple, Optional

import numpy as np

from sibm import io
from sibm.config import ConfigError, RunConfig, apply_overrides, parse_config, to_toml

SWEEP = "sweep.json"
RESULTS_CSV, RESULTS_JSON = "results.csv", "results.json"
RUNS = "runs"


class Point(NamedTuple):
    """One run of a sweep: its folder name under runs/, its varied values (and seed), and the
    ``section.key=value`` overrides of the base config that make it."""

    name: str
    values: dict
    overrides: tuple


def parse_vary(item: str) -> tuple[str, list]:
    """``KEY=v1,v2,...`` → (KEY, [v1, v2, ...]), each value parsed as TOML (as ``--set`` does)."""
    key, raw = _split(item, "--vary")
    values = [_toml_value(v.strip()) for v in raw.split(",") if v.strip()]
    if not values:
        raise ConfigError(f"--vary {item!r}: no values after '='")
    return key, values


def parse_vary_log(item: str) -> tuple[str, list]:
    """``KEY=start:stop:num`` → (KEY, num values from start to stop, equally spaced in log)."""
    key, raw = _split(item, "--vary-log")
    parts = raw.split(":")
    try:
        start, stop, num = float(parts[0]), float(parts[1]), int(parts[2])
    except (IndexError, ValueError):
        raise ConfigError(f"--vary-log {item!r}: expected KEY=start:stop:num, e.g. solutes.spring_k=0.1:1000:9") from None
    if len(parts) != 3 or not (start > 0 and stop > 0 and np.isfinite(start) and np.isfinite(stop)) or num < 2:
        raise ConfigError(f"--vary-log {item!r}: needs positive finite start and stop and num ≥ 2")
    return key, [float(f"{v:.12g}") for v in np.geomspace(start, stop, num)]


def _split(item: str, option: str) -> tuple[str, str]:
    if "=" not in item:
        raise ConfigError(f"{option} {item!r}: expected section.key=values")
    key, raw = item.split("=", 1)
    key = key.strip()
    if not key:
        raise ConfigError(f"{option} {item!r}: name a config key")
    return key, raw


def _toml_value(raw: str):
    try:
        return tomllib.loads(f"v = {raw}")["v"]
    except tomllib.TOMLDecodeError:
        return raw


def points(varied: list[tuple[str, list]], seeds: Optional[list[int]], zipped: bool = False) -> list[Point]:
    """Every combination of the varied values (the first key varies slowest) and the seeds; with
    ``zipped``, the keys vary together (the i-th value of each) and only the seeds multiply them.
    A zipped key ``seed`` gives each point its own seed instead (``seeds`` is then None)."""
    keys = [k for k, _ in varied]
    if len(set(keys)) != len(keys):
        raise ConfigError(f"--vary: a key is varied twice ({', '.join(keys)})")
    if zipped and len({len(v) for _, v in varied}) > 1:
        counts = ", ".join(f"{k}: {len(v)}" for k, v in varied)
        raise ConfigError(f"--zip varies the keys together, so each needs the same number of values ({counts})")
    if ("seed" in keys) != (zipped and seeds is None):
        raise ConfigError("--vary seed=...: seeds are varied with --seeds, or as one of the keys of --zip (then "
                          "without --seeds)" if "seed" in keys else "points: give the seeds, or zip a key 'seed'")
    combos = list(zip(*[v for _, v in varied])) if zipped else itertools.product(*[v for _, v in varied])
    out = []
    for i, combo in enumerate(itertools.product(combos, [None] if seeds is None else seeds)):
        (*values,), seed = combo
        chosen = dict(zip(keys, values))
        seed = chosen.pop("seed", seed)
        if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
            raise ConfigError(f"--vary seed=...: {seed!r} is not an integer seed ≥ 0")
        label = "_".join(f"{k.split('.')[-1]}={_label(v)}" for k, v in chosen.items())
        name = f"{i:03d}_{label}_seed={seed}" if label else f"{i:03d}_seed={seed}"
        overrides = tuple(f"{k}={_toml(v)}" for k, v in chosen.items()) + (f"seed={seed}",)
        out.append(Point(name, {**chosen, "seed": seed}, overrides))
    return out


def _label(value) -> str:
    text = f"{value:g}" if isinstance(value, float) else str(value)
    return "".join(c if c.isalnum() or c in ".-+" else "-" for c in text)


def _toml(value) -> str:
    return json.dumps(value) if isinstance(value, str) else repr(value).lower() if isinstance(value, bool) else repr(value)


def plan(config: RunConfig, varied: list[tuple[str, list]], seeds: Optional[list[int]], folder: Path,
         zipped: bool = False) -> dict:
    """The sweep of ``config`` in ``folder`` (:func:`points`): validate every point's config (naming
    the point that fails), and write sweep.json, or check that the one there is this same sweep."""
    base_text = to_toml(config)
    base = tomllib.loads(base_text)
    pts = points(varied, seeds, zipped)
    for p in pts:
        try:
            point = parse_config(apply_overrides(base, p.overrides))
        except ConfigError as error:
            raise ConfigError(f"sweep point {p.name} ({', '.join(p.overrides)}): {error}") from None
        if point.run.replicas > 1:
            raise ConfigError(f"sweep point {p.name}: run.replicas = {point.run.replicas}; a sweep's copies are its "
                              "--seeds (one run folder per point and seed)")
    spec = {"config": base_text, "vary": [[k, v] for k, v in varied], "zip": zipped, "seeds": seeds and list(seeds),
            "points": [{"name": p.name, "values": p.values, "overrides": list(p.overrides)} for p in pts]}
    path = folder / SWEEP
    if path.exists():
        stored = read_spec(folder)
        stored["config"] = to_toml(parse_config(tomllib.loads(stored["config"])))  # keys added since: defaults
        stored.setdefault("zip", False)  # sweeps planned before --zip
        if stored != json.loads(json.dumps(spec)):
            raise io.FolderError(f"{str(folder)!r}: holds a different sweep (its sweep.json differs in the config, the "
                                 "varied values or the seeds); continue it with `sibm resume`, or choose another --out")
    elif folder.exists() and any(folder.iterdir()):
        raise io.FolderError(f"--out {str(folder)!r}: a non-empty folder that is not a sweep; choose an empty or new folder")
    else:
        try:
            (folder / RUNS).mkdir(parents=True, exist_ok=True)
        except OSError as error:
            raise io.FolderError(f"--out {str(folder)!r}: cannot be written ({error.strerror or error})") from None
        io.atomic_write_bytes(path, lambda f: f.write(json.dumps(spec, indent=2).encode()))
    return spec


def read_spec(folder: Path) -> dict:
    try:
        return json.loads((Path(folder) / SWEEP).read_text())
    except (OSError, ValueError) as error:
        raise io.FolderError(f"{str(Path(folder) / SWEEP)!r}: cannot be read ({error})") from None


STARTED_FILES = {io.LOCK, io.CONFIG}
"""What a run folder holds before its step-0 checkpoint (runfolder.start writes config.toml, then the
checkpoint, then trajectory.h5)."""


def point_state(folder: Path) -> str:
    """'new', 'done', 'diverged' or 'unfinished' (resumable from its checkpoint): :func:`sibm.io.run_state`."""
    return io.run_state(folder).state


def run_point(base_text: str, overrides: list, folder: str) -> dict:
    """One point, on a worker: start it, resume it, or skip it when it has ended already.
    Returns {"outcome": done/diverged/interrupted, "ran": whether it ran now, "seconds"}."""
    from sibm import runfolder
    from sibm.cache import enable_compilation_cache

    enable_compilation_cache()  # a Dask worker is a process of its own
    folder = Path(folder)
    state = point_state(folder)
    if state in ("done", "diverged"):
        return {"outcome": state, "ran": False, "seconds": 0.0}
    t0 = time.perf_counter()
    if state == "new":
        if folder.exists() and io.lock_holder(folder) is None and {p.name for p in folder.iterdir()} <= STARTED_FILES:
            for name in STARTED_FILES:  # a start killed before its step-0 checkpoint: nothing to resume
                (folder / name).unlink(missing_ok=True)
        config = parse_config(apply_overrides(tomllib.loads(base_text), overrides))
        outcome = runfolder.start(config, folder, quiet=True)
    else:
        outcome = runfolder.resume(folder, quiet=True)
    return {"outcome": outcome.value, "ran": True, "seconds": time.perf_counter() - t0}


def default_workers() -> int:
    """Half the cores, at least one (each run's JAX step threads over the cores it finds)."""
    return max(1, (os.cpu_count() or 1) // 2)


def run_sweep(folder: Path, scheduler: Optional[str] = None, workers: Optional[int] = None,
              quiet: bool = False) -> dict:
    """Run (or continue) the sweep in ``folder`` on Dask; returns {point name: outcome} (a
    task's error as "failed: ..."). Progress goes to stderr; results are rewritten as points end."""
    try:
        from dask.distributed import Client, LocalCluster, as_completed
    except ImportError:
        raise ConfigError("sibm sweep needs Dask: pip install 'sibm[sweep]' (dask[distributed])") from None
    spec = read_spec(folder)
    folder = Path(folder).resolve()
    pts = spec["points"]
    outcomes = {p["name"]: point_state(folder / RUNS / p["name"]) for p in pts}
    todo = [p for p in pts if outcomes[p["name"]] in ("new", "unfinished")]
    say = (lambda m: None) if quiet else (lambda m: print(f"sweep: {m}", file=sys.stderr, flush=True))
    say(f"{len(pts)} point{'s' if len(pts) > 1 else ''}, {len(pts) - len(todo)} ended before, {len(todo)} to run")
    write_results(folder, spec, outcomes)
    if not todo:
        return outcomes
    if scheduler is None:
        workers = workers or default_workers()
        cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, dashboard_address=None,
                               # no dashboard; the scheduler's HTTP routes on a free port (8787, its default,
                               # warns when another cluster holds it)
                               scheduler_kwargs={"dashboard": False, "dashboard_address": "127.0.0.1:0"},
                               silence_logs=logging.ERROR)
        client = Client(cluster)
    else:
        cluster, client = None, Client(scheduler)
    t0 = time.perf_counter()
    try:
        futures = {client.submit(run_point, spec["config"], p["overrides"], str(folder / RUNS / p["name"]),
                                 key=f"sibm-{folder.name}-{p['name']}", pure=False): p["name"] for p in todo}
        for n, future in enumerate(as_completed(futures), 1):
            name = futures[future]
            try:
                result = future.result()
                outcomes[name] = result["outcome"]
                detail = f"{result['outcome']} in {result['seconds']:.1f} s"
            except Exception as error:  # a bad point must not stop the others
                outcomes[name] = f"failed: {type(error).__name__}: {error}"
                detail = outcomes[name]
            write_results(folder, spec, outcomes)
            elapsed = time.perf_counter() - t0
            left = elapsed / n * (len(todo) - n)
            say(f"[{n}/{len(todo)}] {name}: {detail}; elapsed {_hms(elapsed)}, about {_hms(left)} left")
    except KeyboardInterrupt:
        say(f"interrupted; the points that were running resume from their checkpoints: `sibm resume {folder}`")
        raise
    finally:
        client.close()
        if cluster is not None:
            cluster.close()
    return outcomes


def _hms(seconds: float) -> str:
    s = int(round(seconds))
    return f"{s // 3600}:{s // 60 % 60:02d}:{s % 60:02d}"


def write_results(folder: Path, spec: dict, outcomes: dict) -> list[dict]:
    """results.json and results.csv: one row per point with its varied values, outcome and
    ``NAME.mean`` / ``NAME.stderr`` of every series in its summary.json; results.json also has
    ``by_value``, the mean over seeds of each varied combination with its standard error
    (independent runs: √(Σ SE²)/n), for the points that are done."""
    rows = []
    for p in spec["points"]:
        row = {"name": p["name"], **p["values"], "outcome": outcomes.get(p["name"], "new")}
        summary = Path(folder) / RUNS / p["name"] / io.SUMMARY
        if row["outcome"] == "done" and summary.exists():
            for series, est in json.loads(summary.read_text()).items():
                if isinstance(est, dict) and "mean" in est:
                    row[f"{series}.mean"], row[f"{series}.stderr"] = est["mean"], est["stderr"]
        rows.append(row)
    keys = [k for k, _ in spec["vary"]]
    groups = {}
    for row in rows:
        if row["outcome"] == "done":
            groups.setdefault(tuple(row[k] for k in keys), []).append(row)
    by_value = []
    for combo, members in groups.items():
        entry = {**dict(zip(keys, combo)), "runs": len(members)}
        for column in sorted({c for m in members for c in m if c.endswith(".mean")}):
            series = column[: -len(".mean")]
            ok = [m for m in members if column in m]
            if len(ok) == len(members):
                entry[column] = float(np.mean([m[column] for m in ok]))
                entry[f"{series}.stderr"] = float(np.sqrt(np.sum([m[f"{series}.stderr"] ** 2 for m in ok])) / len(ok))
        by_value.append(entry)
    folder = Path(folder)
    io.atomic_write_bytes(folder / RESULTS_JSON, lambda f: f.write(
        json.dumps({"vary": spec["vary"], "seeds": spec["seeds"], "runs": rows, "by_value": by_value}, indent=2).encode()))
    columns = list(dict.fromkeys(c for row in rows for c in row))

    def write_csv(f):
        import io as _io

        text = _io.StringIO()
        writer = csv.DictWriter(text, columns)
        writer.writeheader()
        writer.writerows(rows)
        f.write(text.getvalue().encode())

    io.atomic_write_bytes(folder / RESULTS_CSV, write_csv)
    return rows


def is_sweep(folder: Path) -> bool:
    return (Path(folder) / SWEEP).exists()
