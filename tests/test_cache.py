"""JAX's persistent compilation cache (sibm.cache): where it lives, how it is turned off, and that
a second `sibm run` of one config loads its programs instead of compiling them."""

import os
import subprocess
import sys
from pathlib import Path

import jax

from sibm.cache import CACHE_ENV, cache_folder, enable_compilation_cache

from test_cli import TINY


def test_the_cache_folder_follows_the_environment(monkeypatch, tmp_path):
    monkeypatch.delenv(CACHE_ENV, raising=False)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    assert cache_folder() == tmp_path / "sibm" / "jax"
    monkeypatch.delenv("XDG_CACHE_HOME")
    assert cache_folder() == Path.home() / ".cache" / "sibm" / "jax"
    monkeypatch.setenv(CACHE_ENV, str(tmp_path / "mine"))
    assert cache_folder() == tmp_path / "mine"
    for off in ("off", "OFF", "0", ""):
        monkeypatch.setenv(CACHE_ENV, off)
        assert cache_folder() is None


def test_a_configured_cache_is_kept_and_a_folder_that_cannot_be_made_is_reported(tmp_path, capsys):
    configured = jax.config.jax_compilation_cache_dir  # the test session's (conftest)
    assert enable_compilation_cache(tmp_path / "other") == Path(configured)
    assert jax.config.jax_compilation_cache_dir == configured and not (tmp_path / "other").exists()
    (tmp_path / "file").write_text("")
    jax.config.update("jax_compilation_cache_dir", None)
    try:
        assert enable_compilation_cache(tmp_path / "file" / "cache") is None
        assert jax.config.jax_compilation_cache_dir is None
    finally:
        jax.config.update("jax_compilation_cache_dir", configured)
    err = capsys.readouterr().err
    assert "cannot be created" in err and CACHE_ENV in err and err.count("\n") == 1


def test_a_second_run_of_a_config_loads_its_programs_from_the_cache(tmp_path):
    """Two `sibm run` processes of the tiny example with one cache folder: the first stores its
    programs, the second finds every one and stores none."""
    cache = tmp_path / "cache"
    env = {**os.environ, CACHE_ENV: str(cache), "JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS": "0"}

    def run(name):
        subprocess.run([sys.executable, "-m", "sibm", "run", str(TINY), "--out", str(tmp_path / name), "--quiet"],
                       env=env, check=True)
        return {p.name for p in cache.iterdir()}

    first = run("first")
    assert len(first) >= 3  # the step's block, the observers, the checkpoint's programs
    assert run("second") == first


def test_the_compiler_options_are_probed_and_can_be_turned_off(monkeypatch):
    """On the CPU the options are the ones XLA accepts; an option this XLA does not know leaves
    none (the probe's error is caught, not raised at a run's first block); SIBM_COMPILER_OPTIONS=off
    leaves none."""
    import pytest

    from sibm import cache

    if jax.default_backend() != "cpu":
        pytest.skip("the options are CPU options")
    monkeypatch.delenv(cache.OPTIONS_ENV, raising=False)
    try:
        cache.compiler_options.cache_clear()
        assert cache.compiler_options() == cache.CPU_COMPILER_OPTIONS
        cache.compiler_options.cache_clear()
        monkeypatch.setattr(cache, "CPU_COMPILER_OPTIONS", {"xla_no_such_option_in_any_xla": ""})
        assert cache.compiler_options() == {}
        monkeypatch.undo()
        cache.compiler_options.cache_clear()
        monkeypatch.setenv(cache.OPTIONS_ENV, "off")
        assert cache.compiler_options() == {}
    finally:
        monkeypatch.undo()
        cache.compiler_options.cache_clear()


def test_a_step_compiled_with_the_options_agrees_with_xla_defaults_to_round_off():
    """The options may change only the order of floating-point sums: 20 explicit steps of the tiny
    vesicle agree with the same steps compiled with XLA's defaults to 1e-12 of the positions' size.
    jit keeps jax.jit's static arguments (two step counts, two programs), and inside another trace
    (here a vmap) it traces its function inline, where compiler options would be refused."""
    import jax.numpy as jnp

    from sibm import cache
    from sibm.builder import build
    from sibm.config import load_config
    from sibm.integrator import advance

    sim = build(load_config(TINY))
    state = sim.initial_state()
    run = lambda s, n: advance(sim.stepper, s, sim.key, n)  # noqa: E731
    with_options = cache.jit(run, static_argnames="n")
    defaults = jax.jit(run, static_argnames="n")
    a, b = with_options(state, 20).X, defaults(state, 20).X
    assert with_options._cache_size() == 1 and with_options.__wrapped__ is run
    assert float(jnp.max(jnp.abs(a - b))) <= 1e-12 * float(jnp.max(jnp.abs(b)))
    with_options(state, 10)
    assert with_options._cache_size() == 2
    assert jax.default_backend() != "cpu" or cache.compiler_options() == cache.CPU_COMPILER_OPTIONS
    batched = cache.jit(jax.vmap(lambda s: with_options(s, 2).X))
    stacked = jax.tree_util.tree_map(lambda leaf: jnp.stack([leaf, leaf]), state)
    assert batched(stacked).shape == (2,) + state.X.shape


def test_jit_takes_compiler_options_of_its_own_beside_sibms():
    """A caller's compiler_options reach XLA beside sibm's own (no duplicate keyword): the same
    option as sibm's compiles and runs; an option no XLA knows is refused by XLA, so it was passed."""
    import pytest

    from sibm import cache

    if jax.default_backend() != "cpu":
        pytest.skip("the options are CPU options")
    same = cache.jit(lambda x: 2.0 * x, compiler_options=dict(cache.CPU_COMPILER_OPTIONS))
    assert float(same(1.5)) == 3.0
    assert float(cache.jit(lambda x: 2.0 * x, compiler_options=None)(1.5)) == 3.0  # as jax.jit takes it
    unknown = cache.jit(lambda x: 2.0 * x, compiler_options={"xla_no_such_option_in_any_xla": ""})
    with pytest.raises(Exception, match="xla_no_such_option_in_any_xla"):
        unknown(1.5)
