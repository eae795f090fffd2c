"""The shipped vesicle experiments (examples/table1_*.toml, examples/reduced/, fig7_dimers_cut.toml):
each validates, builds, and keeps its solutes by `sibm check`'s barrier rule, on its initial mesh
and on the mesh scaled to its expected equilibrium (docs/theory.md). The full `sibm check` with its
thermal probe and stability estimate, a few minutes at N = 64, is slow-marked."""

import contextlib
import io
from pathlib import Path

import pytest

from sibm.builder import build
from sibm.cli import _check_vesicle, main
from sibm.config import load_config

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"
VESICLES = sorted(p for p in [*EXAMPLES.glob("*.toml"), *EXAMPLES.glob("reduced/*.toml")]
                  if load_config(p).membrane.enabled and load_config(p).confinement.kind == "membrane")


def test_the_vesicle_experiments_are_found():
    names = {p.relative_to(EXAMPLES).as_posix() for p in VESICLES}
    assert {f"table1_np{n}.toml" for n in (50, 100, 200, 300)} <= names
    assert {f"reduced/table1_np{n}.toml" for n in (24, 48, 96, 144)} <= names
    assert "fig7_dimers_cut.toml" in names


@pytest.mark.parametrize("path", VESICLES, ids=lambda p: p.relative_to(EXAMPLES).as_posix())
def test_shipped_vesicle_holds_its_solutes(path):
    text = io.StringIO()
    with contextlib.redirect_stdout(text):
        held = _check_vesicle(build(load_config(path)))
    assert held, text.getvalue()
    assert "enough" in text.getvalue() and "WARNING" not in text.getvalue()  # nor does it crumple


@pytest.mark.slow
@pytest.mark.parametrize("path", VESICLES, ids=lambda p: p.relative_to(EXAMPLES).as_posix())
def test_shipped_vesicle_passes_sibm_check(path):
    assert main(["check", str(path)]) == 0
