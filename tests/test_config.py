"""Config validation: every bad input gives one ConfigError line naming the key and value; good configs
load and round-trip through the resolved TOML. No simulation runs here."""

import tomllib
from pathlib import Path

import pytest

from sibm import config as config_module
from sibm.config import ConfigError, load_config, parse_config, to_toml

ROOT = Path(__file__).resolve().parents[1]
EXAMPLES = sorted((ROOT / "examples").glob("*.toml"))
GiB = 2**30
PHYSICAL_MEMORY = config_module._physical_memory
OUTPUT_EVERY_2 = "[output]\nevery = 2\nsnapshot_every = 10\ncheckpoint_every = 10\n"

# name: (file text (str or bytes), --set overrides, expected fragment of the message; {path} = the file)
BAD = {
    "string for an integer": ('[grid]\nN = "16"\n', (), "grid.N = '16': Input should be a valid integer"),
    "string for a bool": ('[fluid]\nthermal = "no"\n', (), "fluid.thermal = 'no': Input should be a valid boolean"),
    "bool for a count": ("[solutes]\ncount = true\n", (), "solutes.count = True: Input should be a valid integer"),
    "string for a float": ('[grid]\nL = "500"\n', (), "grid.L = '500': Input should be a valid number"),
    "bool for a float": ("[fluid]\nmu = true\n", (), "fluid.mu = True: Input should be a valid number"),
    "float for an integer": ("[time]\nsteps = 100.0\n", (), "time.steps = 100.0: Input should be a valid integer"),
    "number for a choice": ("[fluid]\nstart = 1\n", (), "fluid.start = 1: Input should be 'equilibrium' or 'rest'"),
    "section not a table": ("grid = 5\n", (), "grid = 5: Input should be a valid dictionary"),
    "infinite L": ("[grid]\nL = inf\n", (), "grid.L = inf: Input should be a finite number"),
    "infinite dt": ("[time]\ndt = inf\n", (), "time.dt = inf: Input should be a finite number"),
    "NaN T": ("[fluid]\nT = nan\n", (), "fluid.T = nan: Input should be a finite number"),
    "infinite mu": ("[fluid]\nmu = inf\n", (), "fluid.mu = inf: Input should be a finite number"),
    "infinite rho": ("[fluid]\nrho = inf\n", (), "fluid.rho = inf: Input should be a finite number"),
    "infinite kernel width": ("[fluid]\nkernel_width = inf\n", (), "fluid.kernel_width = inf: Input should be a finite number"),
    "infinite equilibration": ("[output]\nequilibration = inf\n", (), "output.equilibration = inf: Input should be a finite number"),
    "overflowing --set": ("", ("time.dt=1e400",), "time.dt = inf: Input should be a finite number"),
    "string --set for a float": ("", ("grid.L=abc",), "grid.L = 'abc': Input should be a valid number"),
    "negative seed": ("seed = -1\n", (), "seed = -1: Input should be greater than or equal to 0"),
    "seed of 2**70": (f"seed = {2**70}\n", (), f"seed = {2**70}: Input should be less than {2**63}"),
    "integer beyond 64 bits": (f"[output]\nevery = {2**64}\n", (), f"output.every = {2**64}: Input should be less than {2**63}"),
    "steps not a multiple of every": ("[time]\nsteps = 41\n" + OUTPUT_EVERY_2, (),
                                      "time.steps = 41: must be a multiple of output.every = 2"),
    "snapshots not a multiple of every": ("[output]\nevery = 2\nsnapshot_every = 15\ncheckpoint_every = 10\n", (),
                                          "output.snapshot_every = 15: must be a multiple of output.every = 2"),
    "checkpoints not a multiple of every": ("[time]\nsteps = 30\n[output]\nevery = 3\nsnapshot_every = 30\n", (),
                                            "output.checkpoint_every = 1000: must be a multiple of output.every = 3"),
    "equilibration as long as the run": ("[time]\ndt = 1.0\nsteps = 40\n[output]\nequilibration = 40.0\n", (),
                                         "output.equilibration = 40: must be shorter than the run, "
                                         "time.steps × time.dt = 40 ns"),
    "equilibration --set beyond the run": ("[time]\ndt = 0.5\nsteps = 40\n", ("output.equilibration=25.0",),
                                           "output.equilibration = 25: must be shorter than the run, "
                                           "time.steps × time.dt = 20 ns"),
    "averaged slip noise with the implicit step": ("[time]\nscheme = 'implicit'\nslip_noise = 'averaged'\n", (),
                                                   "time.slip_noise = 'averaged': is for time.scheme = 'explicit' "
                                                   "(the implicit step has its own slip noise)"),
    "spring without dimers": ("[solutes]\ncount = 2\nspring_k = 5.0\n", (), "solutes.spring_k = 5: needs solutes.dimers = true"),
    "cut time without dimers": ("[solutes]\ncount = 2\ncut_time = 0.0\n", (), "solutes.cut_time = 0: needs solutes.dimers = true"),
    "grid too large for memory": ("[grid]\nN = 4096\n", (), "grid.N = 4096: the run needs about 20 TiB of memory "
                                                            "(estimate), this machine has 24 GiB"),
    "vesicle inside its shell": ("[grid]\nN = 16\nL = 125.0\n[membrane]\nenabled = true\nradius = 5.0\n"
                                 "[solutes]\ncount = 1\n[confinement]\nkind = 'membrane'\n", (),
                                 "membrane.radius = 5: leaves no room inside the 2c"),
    "not UTF-8": (b"\xff\xfe[grid]", (), "config file '{path}': not UTF-8 text"),
}


@pytest.fixture(autouse=True)
def _machine_of_24_gib(monkeypatch):
    monkeypatch.setattr(config_module, "_physical_memory", lambda: 24 * GiB)


@pytest.mark.parametrize("case", BAD)
def test_bad_input_gives_one_line_naming_key_and_value(tmp_path, case):
    text, overrides, expected = BAD[case]
    path = tmp_path / "c.toml"
    (path.write_bytes if isinstance(text, bytes) else path.write_text)(text)
    with pytest.raises(ConfigError) as error:
        load_config(path, overrides)
    message = str(error.value)
    assert expected.replace("{path}", str(path)) in message
    assert "\n" not in message


@pytest.mark.parametrize("path", EXAMPLES, ids=lambda p: p.name)
def test_examples_load_and_round_trip(path):
    config = load_config(path)
    text = to_toml(config)
    again = parse_config(tomllib.loads(text))
    assert again == config_module.resolve(config)
    assert to_toml(again) == text


def test_integer_for_a_float_is_stored_and_written_as_a_float():
    config = parse_config({"grid": {"L": 500}, "fluid": {"kernel_width": 8}})
    assert type(config.grid.L) is float and config.grid.L == 500.0
    text = to_toml(config)
    assert "L = 500.0\n" in text and "kernel_width = 8.0\n" in text
    assert parse_config(tomllib.loads(text)) == config_module.resolve(config)


@pytest.mark.parametrize("data", [
    {"grid": {"N": 256, "L": 2000.0}},  # the paper's grid fits in 24 GiB
    {"seed": 2**63 - 1},
    {"fluid": {"thermal": False, "start": "rest"}, "membrane": {"slip": "normal"}},
    {"solutes": {"count": 2, "dimers": True, "spring_k": 5.0, "cut_time": 10.0}},
    {"time": {"steps": 40, "dt": 1.0}, "output": {"every": 2, "snapshot_every": 10, "checkpoint_every": 20,
                                                  "equilibration": 39.5}},
])
def test_valid_configs_are_accepted(data):
    parse_config(data)


def test_memory_check_uses_the_machine_and_is_skipped_where_it_does_not_say(monkeypatch):
    assert PHYSICAL_MEMORY() > GiB  # the real one (the fixture stands in a 24 GiB machine)
    monkeypatch.setattr(config_module, "_physical_memory", lambda: None)
    assert parse_config({"grid": {"N": 4096}}).grid.N == 4096


def test_parameters_page_is_generated_from_the_fields():
    """docs/parameters.md is `sibm parameters`: regenerate it when a Field changes."""
    assert (ROOT / "docs" / "parameters.md").read_text() == config_module.parameters_markdown()
