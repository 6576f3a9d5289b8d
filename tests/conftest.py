"""Shared fixtures: the default design and the two FMUs built from it (once per run), and a PATH
holding only chosen tools (for the build errors of a missing compiler or cmake)."""

from __future__ import annotations

import itertools
import shutil

import pytest

from control_design.conditions import DesignOptions
from control_design.design import Design, design_to_dict
from control_design.synthesis import synthesize
from control_design.tsmodel import build_ts_model


@pytest.fixture(scope="session")
def default_design() -> Design:
    return synthesize(build_ts_model(), DesignOptions())


@pytest.fixture(scope="session")
def fmu_dir(tmp_path_factory, default_design):
    from cosim.build.pythonfmus import build_controller, build_plant

    out = tmp_path_factory.mktemp("fmus")
    build_plant(out)
    build_controller(design_to_dict(default_design), out)
    return out


@pytest.fixture(scope="session")
def plant_path(fmu_dir):
    return fmu_dir / "ArmPlant.fmu"


@pytest.fixture(scope="session")
def controller_path(fmu_dir):
    return fmu_dir / "TSPDCController.fmu"


@pytest.fixture
def component():
    """Factory of instantiated cosim.master.fmu.Component objects, freed after the test."""
    from cosim.master.fmu import Component

    made = []

    def make(path, name="instance"):
        c = Component(path, name)
        c.instantiate()
        made.append(c)
        return c

    yield make
    for c in made:
        c.free()


@pytest.fixture
def path_with(tmp_path):
    """``path_with(*tools)``: a PATH (str) holding only links to the given tools, e.g. ``"cmake"``."""
    counter = itertools.count()

    def make(*tools: str) -> str:
        bin_dir = tmp_path / f"only_bin{next(counter)}"
        bin_dir.mkdir()
        for tool in tools:
            (bin_dir / tool).symlink_to(shutil.which(tool))
        return str(bin_dir)

    return make
