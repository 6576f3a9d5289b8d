"""A C FMU against its Python twin: the parts of the modelDescription that must be equal."""

from __future__ import annotations

from pathlib import Path

from fmpy import read_model_description


def variable_table(path: Path) -> list[tuple]:
    """Every ScalarVariable of the FMU at ``path`` as (name, vr, type, causality, variability,
    initial, unit, description, start)."""
    md = read_model_description(str(path))
    return [(v.name, v.valueReference, v.type, v.causality, v.variability, v.initial, v.unit, v.description,
             v.start) for v in md.modelVariables]


def assert_same_interface(c_path: Path, py_path: Path):
    """The variables, unit definitions, outputs, initial unknowns and default experiment of the two
    FMUs are equal; returns both model descriptions (C first) for further checks."""
    assert variable_table(c_path) == variable_table(py_path)
    c, py = read_model_description(str(c_path)), read_model_description(str(py_path))
    assert [(u.name, str(u.baseUnit)) for u in c.unitDefinitions] == [(u.name, str(u.baseUnit))
                                                                      for u in py.unitDefinitions]
    assert [v.variable.name for v in c.outputs] == [v.variable.name for v in py.outputs]
    assert [v.variable.name for v in c.initialUnknowns] == [v.variable.name for v in py.initialUnknowns]
    assert (c.defaultExperiment.startTime, c.defaultExperiment.stopTime, c.defaultExperiment.stepSize) == \
           (py.defaultExperiment.startTime, py.defaultExperiment.stopTime, py.defaultExperiment.stepSize)
    return c, py
