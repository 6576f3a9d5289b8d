"""The shared FMI 2.0 layer (native/fmi2/): a second C model needs only its model file.

A "Gain" model, y = k·u, is written here as a model file and a twin modelDescription.xml, and
nothing else: ``build_c_fmu`` compiles it with the repository's layer and CMakeLists.txt, and
fmpy runs it. Each test builds what it needs in temporary folders.
"""

from __future__ import annotations

import math
import re
import subprocess
import zipfile
from pathlib import Path

import numpy as np
import pytest
from fmi_calls import status_of
from fmpy import extract, read_model_description, simulate_fmu
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import FMU2Slave, fmi2LastSuccessfulTime
from fmpy.validation import validate_fmu

from cosim.build import BuildError
from cosim.build.native import LAYER_FILES, NATIVE_DIR, CModel, build_c_fmu, fmi_include_dir
from cosim.master.fmu import FMUError

FMI2_ERROR = 3

#: The whole model: the hooks of native/fmi2/fmi2_model.h. A step writes before it checks, so a
#: refused step shows that the layer, not the model, undoes it.
GAIN_C = r"""/* Gain: y = k * u, with the time of the last step and a step count. */
#include <math.h>
#include <stdio.h>

#include "fmi2/fmi2_model.h"

struct ModelData {
    double u, k, limit, y, t_step;
    fmi2Integer n_steps;
};

const size_t model_data_size = sizeof(struct ModelData);

void model_set_start_values(ModelData *m)
{
    m->u = START_u;
    m->k = START_k;
    m->limit = START_limit;
    m->y = m->k * m->u;
}

int model_exit_initialization(ModelData *m, fmi2Real t, char *msg, size_t n)
{
    char r[40];
    (void)t;
    if (!isfinite(m->k)) {
        fmi2_py_repr(m->k, r, sizeof r);
        snprintf(msg, n, "parameter k must be finite, got %s", r);
        return 1;
    }
    m->y = m->k * m->u;
    return 0;
}

static double *slot(ModelData *m, fmi2ValueReference vr)
{
    switch (vr) {
    case VR_u: return &m->u;
    case VR_k: return &m->k;
    case VR_limit: return &m->limit;
    case VR_y: return &m->y;
    case VR_t_step: return &m->t_step;
    default: return NULL;
    }
}

int model_get_real(const ModelData *m, fmi2ValueReference vr, fmi2Real *value)
{
    const double *s = slot((ModelData *)m, vr);
    if (s == NULL) return 1;
    *value = *s;
    return 0;
}

int model_set_real(ModelData *m, fmi2ValueReference vr, fmi2Real value)
{
    double *s = slot(m, vr);
    if (s == NULL) return 1;
    *s = value;
    return 0;
}

int model_get_integer(const ModelData *m, fmi2ValueReference vr, fmi2Integer *value)
{
    if (vr != VR_n_steps) return 1;
    *value = m->n_steps;
    return 0;
}

int model_set_integer(ModelData *m, fmi2ValueReference vr, fmi2Integer value)
{
    (void)m; (void)vr; (void)value;
    return 1; /* n_steps is an output: the layer never asks */
}

int model_get_boolean(const ModelData *m, fmi2ValueReference vr, fmi2Boolean *value)
{
    (void)m; (void)vr; (void)value;
    return 1; /* no Boolean variable: the layer never asks */
}

int model_do_step(ModelData *m, fmi2Real t, fmi2Real h, char *msg, size_t n)
{
    m->n_steps += 1;
    m->t_step = t + h;
    m->y = m->k * m->u;
    if (fabs(m->y) > m->limit) {
        snprintf(msg, n, "|y| = %g exceeds limit %g at t = %g s", fabs(m->y), m->limit, t);
        return 1;
    }
    return 0;
}
"""

GAIN_MD = """<?xml version="1.0" encoding="UTF-8"?>
<fmiModelDescription fmiVersion="2.0" modelName="Gain" guid="{00000000-0000-0000-0000-000000000001}"
    description="y = k u" variableNamingConvention="flat">
  <CoSimulation modelIdentifier="Gain"/>
  <DefaultExperiment startTime="0.0" stopTime="1.0" stepSize="0.1"/>
  <ModelVariables>
    <ScalarVariable name="u" valueReference="0" causality="input" variability="continuous"><Real start="0.0"/>
    </ScalarVariable>
    <ScalarVariable name="k" valueReference="1" causality="parameter" variability="fixed"><Real start="2.0"/>
    </ScalarVariable>
    <ScalarVariable name="limit" valueReference="2" causality="parameter" variability="tunable">
      <Real start="100.0"/></ScalarVariable>
    <ScalarVariable name="y" valueReference="3" causality="output" variability="continuous"><Real/>
    </ScalarVariable>
    <ScalarVariable name="t_step" valueReference="4" causality="output" variability="discrete"><Real/>
    </ScalarVariable>
    <ScalarVariable name="n_steps" valueReference="5" causality="output" variability="discrete"><Integer/>
    </ScalarVariable>
  </ModelVariables>
  <ModelStructure>
    <Outputs><Unknown index="4"/><Unknown index="5"/><Unknown index="6"/></Outputs>
    <InitialUnknowns><Unknown index="4"/><Unknown index="5"/><Unknown index="6"/></InitialUnknowns>
  </ModelStructure>
</fmiModelDescription>
"""
VR = {"u": 0, "k": 1, "limit": 2, "y": 3, "t_step": 4, "n_steps": 5}


def write_gain(root: Path, code: str = GAIN_C) -> CModel:
    """The Gain model's two files under ``root``: ``gain/model.c`` and its twin modelDescription.xml."""
    (root / "gain").mkdir(parents=True)
    (root / "gain" / "model.c").write_text(code)
    (root / "modelDescription.xml").write_text(GAIN_MD)
    return CModel("GainC", root / "gain", root / "modelDescription.xml")


@pytest.fixture(scope="module")
def gain_fmu(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("gain")
    return build_c_fmu(write_gain(root), root / "out")


@pytest.fixture
def slave(gain_fmu, tmp_path):
    """Factory of instantiated FMU2Slave objects of GainC.fmu, freed after the test."""
    md = read_model_description(str(gain_fmu))
    unzip = extract(str(gain_fmu), str(tmp_path / "unzip"))
    made = []

    def make(name: str = "gain") -> FMU2Slave:
        s = FMU2Slave(guid=md.guid, unzipDirectory=unzip, modelIdentifier="GainC", instanceName=name)
        s.instantiate()
        made.append(s)
        return s

    yield make
    for s in made:
        s.freeInstance()
    for s in made:
        s.freeLibrary()


def initialized(s: FMU2Slave, k: float = 3.0) -> FMU2Slave:
    s.setupExperiment(startTime=0.0)
    s.enterInitializationMode()
    s.setReal([VR["k"]], [k])
    s.exitInitializationMode()
    return s


# --------------------------------------------------------------------------- one model file is enough


def test_the_fmu_is_the_layer_plus_the_model_file(gain_fmu):
    with zipfile.ZipFile(gain_fmu) as z:
        sources = {n for n in z.namelist() if n.startswith("sources/")}
        assert sources == {"sources/CMakeLists.txt", "sources/fmi2/fmi2_model.h", "sources/fmi2/fmi2_layer.c",
                           "sources/gain/model.c", "sources/model_vars.h"}
        for name in LAYER_FILES:
            assert z.read(f"sources/{name}") == (NATIVE_DIR / name).read_bytes()
        assert z.read("sources/CMakeLists.txt") == (NATIVE_DIR / "CMakeLists.txt").read_bytes()
        assert z.read("sources/gain/model.c").decode() == GAIN_C
        header = z.read("sources/model_vars.h").decode()
        assert "binaries/linux64/GainC.so" in z.namelist()
    md = read_model_description(str(gain_fmu))
    assert md.modelName == md.coSimulation.modelIdentifier == "GainC"
    assert md.buildConfigurations[0].sourceFileSets[0].sourceFiles == ["fmi2/fmi2_layer.c", "gain/model.c"]
    assert f'#define MODEL_GUID "{md.guid}"' in header and '#define MODEL_IDENTIFIER "GainC"' in header
    assert "#define MODEL_N_VARS 6" in header and "#define START_k 2.0" in header
    assert [(v.name, v.causality, v.variability) for v in md.modelVariables] == [
        ("u", "input", "continuous"), ("k", "parameter", "fixed"), ("limit", "parameter", "tunable"),
        ("y", "output", "continuous"), ("t_step", "output", "discrete"), ("n_steps", "output", "discrete")]
    assert validate_fmu(str(gain_fmu)) == []


def test_y_is_k_times_u_after_do_step(slave):
    s = initialized(slave(), k=3.0)
    assert s.getReal([VR["y"]]) == [0.0]  # u starts at 0
    s.setReal([VR["u"]], [1.5])
    s.doStep(0.0, 0.1)
    assert s.getReal([VR["y"], VR["t_step"], VR["k"], VR["u"]]) == [4.5, 0.1, 3.0, 1.5]
    assert s.getInteger([VR["n_steps"]]) == [1]
    s.setReal([VR["u"]], [-2.0])
    s.doStep(0.1, 0.25)
    assert s.getReal([VR["y"], VR["t_step"]]) == [-6.0, 0.1 + 0.25]
    assert s.getInteger([VR["n_steps"]]) == [2]
    s.terminate()


def test_simulate_fmu_runs_it(gain_fmu):
    table = np.array([(0.0, 2.0), (1.0, 2.0)], dtype=[("time", float), ("u", float)])
    r = simulate_fmu(str(gain_fmu), start_values={"k": -1.5}, input=table, validate=True,
                     output=["y", "t_step", "n_steps"])  # stop time and step from DefaultExperiment
    assert np.all(r["y"][1:] == -3.0)
    assert r["n_steps"][-1] == 10 and r["t_step"][-1] == pytest.approx(1.0, abs=1e-12)


# --------------------------------------------------------------------------- the layer's checks, for any model


def test_wrong_value_reference_or_type_is_an_error(slave):
    s = initialized(slave())
    assert status_of(s.getReal, [99]) == FMI2_ERROR
    assert status_of(s.getReal, [VR["n_steps"]]) == FMI2_ERROR  # an Integer
    assert status_of(s.getInteger, [VR["y"]]) == FMI2_ERROR  # a Real
    assert status_of(s.setInteger, [VR["u"]], [1]) == FMI2_ERROR
    assert status_of(s.getBoolean, [VR["u"]]) == FMI2_ERROR
    assert status_of(s.setReal, [VR["u"], 99], [1.0, 1.0]) == FMI2_ERROR
    assert s.getReal([VR["u"]]) == [0.0]  # a refused call changes nothing
    assert status_of(s.getReal, [VR["u"], VR["y"]]) == 0


def test_causality_and_variability_are_enforced(component, gain_fmu):
    g = component(gain_fmu)
    g.initialize({"k": 2.0})
    with pytest.raises(FMUError, match="GainC: fmi2SetReal: y is an output"):
        g.set({"y": 1.0})
    with pytest.raises(FMUError, match="parameter k is fixed"):
        g.set({"k": 5.0})
    g.set({"limit": 7.0, "u": 3.0})  # a tunable parameter may change between steps
    g.step(0.0, 0.1)
    assert g.get(["limit", "y"]) == [7.0, 6.0]
    g.terminate()
    with pytest.raises(FMUError, match="terminated"):
        g.step(0.1, 0.1)


def test_a_failed_step_is_logged_and_changes_nothing(component, gain_fmu):
    g = component(gain_fmu)
    g.initialize({"k": 2.0})
    g.set({"u": 1.0})
    g.step(0.0, 0.1)
    before = g.get(["y", "t_step", "n_steps"])
    g.set({"u": 60.0})  # y = 120 > limit 100
    with pytest.raises(FMUError, match=re.escape("GainC: |y| = 120 exceeds limit 100 at t = 0.1 s")):
        g.step(0.1, 0.1)
    assert g.get(["y", "t_step", "n_steps"]) == before  # model_do_step had written them all
    g.set({"u": math.nan})
    with pytest.raises(FMUError, match=re.escape("GainC: input u is nan at t = 0.1 s")):
        g.step(0.1, 0.1)
    with pytest.raises(FMUError, match=re.escape("GainC: step size must be > 0 s, got -0.1")):
        g.step(0.1, -0.1)
    g.set({"u": 4.0})
    g.step(0.1, 0.1)
    assert g.get(["y", "n_steps"]) == [8.0, 2]


def test_do_step_starts_where_the_last_one_ended(component, gain_fmu):
    g = component(gain_fmu)
    g.initialize({"k": 2.0}, start_time=1.0)
    with pytest.raises(FMUError, match=re.escape("GainC: fmi2DoStep from t = 0.0 s, but the instance is at "
                                                 "t = 1.0 s (the end of the last step, or the start time)")):
        g.step(0.0, 0.1)  # the start time of setupExperiment, not 0
    g.step(1.0, 0.1)
    with pytest.raises(FMUError, match=re.escape("but the instance is at t = 1.1 s")):
        g.step(1.0, 0.1)  # not the same step twice
    with pytest.raises(FMUError, match=re.escape("GainC: fmi2DoStep from t = 1.2 s")):
        g.step(1.2, 0.1)  # nor one skipped
    g.step(1.1 + 1e-10, 0.1)  # rounding is not a skipped step
    assert g.get(["n_steps"]) == [2]
    assert g.slave.getRealStatus(fmi2LastSuccessfulTime) == pytest.approx(1.2)  # the instance's time
    g.reset()
    g.initialize({"k": 2.0})  # fmi2Reset and setupExperiment set the time anew
    g.step(0.0, 0.1)
    g.reset()
    g.setup(0.0)
    with pytest.raises(FMUError, match=re.escape("GainC: fmi2SetupExperiment: start time must be finite, got nan")):
        g.setup(math.nan)


def test_no_step_or_initialization_ends_with_a_non_finite_output(component, gain_fmu):
    g = component(gain_fmu)
    g.initialize({"k": 2.0})
    g.set({"limit": math.inf, "u": 1.0})  # the model's own check lets y = inf pass
    g.step(0.0, 0.1)
    before = g.get(["y", "t_step", "n_steps"])
    g.set({"u": 1e308})
    with pytest.raises(FMUError, match=re.escape("GainC: output y is inf after the step at t = 0.1 s")):
        g.step(0.1, 0.1)
    assert g.get(["y", "t_step", "n_steps"]) == before  # the layer undid it
    g.set({"u": 1.5})
    g.step(0.1, 0.1)
    assert g.get(["y", "n_steps"]) == [3.0, 2]
    fresh = component(gain_fmu, "fresh")
    fresh.setup()
    fresh.enter_initialization()
    fresh.set({"u": -math.inf})
    with pytest.raises(FMUError, match=re.escape("GainC refuses to initialize: output y is -inf")):
        fresh.exit_initialization()
    with pytest.raises(FMUError, match="refuses to initialize"):
        fresh.step(0.0, 0.1)


def test_refusal_at_exit_initialization_lasts_until_reset(component, gain_fmu):
    g = component(gain_fmu)
    g.setup()
    g.enter_initialization()
    g.set({"k": math.inf})
    with pytest.raises(FMUError, match=re.escape("GainC refuses to initialize: parameter k must be finite, got inf")):
        g.exit_initialization()
    with pytest.raises(FMUError, match="refuses to initialize"):
        g.step(0.0, 0.1)
    g.reset()
    assert g.get(["k", "u", "y"]) == [2.0, 0.0, 0.0]  # start values again
    g.initialize({"k": 0.5, "u": 3.0})
    g.step(0.0, 0.1)
    assert g.get(["y"]) == [1.5]


def test_fmu_state_round_trips(slave):
    s = initialized(slave("a"))
    s.setReal([VR["u"]], [1.0])
    s.doStep(0.0, 0.1)
    state = s.getFMUstate()
    s.setReal([VR["u"]], [5.0])
    s.doStep(0.1, 0.1)
    after = (s.getReal([VR["y"], VR["t_step"], VR["u"]]), s.getInteger([VR["n_steps"]]))
    assert after == ([15.0, 0.1 + 0.1, 5.0], [2])
    s.setFMUstate(state)
    assert (s.getReal([VR["y"], VR["t_step"], VR["u"]]), s.getInteger([VR["n_steps"]])) == ([3.0, 0.1, 1.0], [1])
    blob = s.serializeFMUstate(state)
    s.freeFMUstate(state)
    other = slave("b")  # never initialized: the state brings its mode along
    restored = other.deSerializeFMUstate(blob)
    other.setFMUstate(restored)
    other.freeFMUstate(restored)
    assert status_of(other.doStep, 0.0, 0.1) == FMI2_ERROR  # and its time: the next step starts at 0.1
    other.setReal([VR["u"]], [5.0])
    other.doStep(0.1, 0.1)
    assert (other.getReal([VR["y"], VR["t_step"], VR["u"]]), other.getInteger([VR["n_steps"]])) == after
    with pytest.raises(FMICallException):
        other.deSerializeFMUstate(bytes(len(blob)))
    with pytest.raises(FMICallException):
        other.deSerializeFMUstate(blob[:-1])


# --------------------------------------------------------------------------- building


def test_sources_rebuild_with_their_own_cmakelists(gain_fmu, component, tmp_path):
    """sources/ is complete: its CMakeLists.txt builds the binary again from it alone."""
    unzip = Path(extract(str(gain_fmu), str(tmp_path / "fmu")))
    build = tmp_path / "build"
    for cmd in (["cmake", "-S", str(unzip / "sources"), "-B", str(build), f"-DFMI_INCLUDE_DIR={fmi_include_dir()}",
                 "-DMODEL_IDENTIFIER=GainC", "-DMODEL_DIR=gain"], ["cmake", "--build", str(build)]):
        subprocess.run(cmd, check=True, capture_output=True, timeout=300)
    binary = unzip / "binaries" / "linux64" / "GainC.so"
    binary.write_bytes((build / "GainC.so").read_bytes())
    rebuilt = tmp_path / "rebuilt.fmu"
    with zipfile.ZipFile(rebuilt, "w") as z:
        for f in sorted(unzip.rglob("*")):
            if f.is_file():
                z.write(f, f.relative_to(unzip).as_posix())
    g = component(rebuilt)
    g.initialize({"k": 4.0, "u": 0.25})
    g.step(0.0, 0.1)
    assert g.get(["y", "n_steps"]) == [1.0, 1]


def test_a_missing_hook_fails_the_link(tmp_path):
    code = GAIN_C.replace("int model_set_integer(", "static int unused_set_integer(")
    with pytest.raises(BuildError, match=r"compiling GainC failed: .*undefined reference to .model_set_integer") as e:
        build_c_fmu(write_gain(tmp_path, code), tmp_path / "out")
    assert "\n" not in str(e.value)
    assert not (tmp_path / "out" / "GainC.fmu").exists()


def test_a_compile_error_names_the_model_file(tmp_path):
    code = GAIN_C.replace("m->y = m->k * m->u;\n    return 0;", "m->y = m->k * m->u\n    return 0;")
    with pytest.raises(BuildError, match=r"compiling GainC failed: gain/model\.c:\d+:\d+: error: ") as e:
        build_c_fmu(write_gain(tmp_path, code), tmp_path / "out")
    assert "\n" not in str(e.value)


def test_a_missing_model_file_is_a_build_error(tmp_path):
    model = write_gain(tmp_path)
    (model.model_dir / "model.c").unlink()
    with pytest.raises(BuildError, match="missing C sources: .*gain/model.c"):
        build_c_fmu(model, tmp_path / "out")


def test_the_layer_names_no_model():
    """fmi2/ and CMakeLists.txt serve every model: nothing of the arm plant in them."""
    plant_words = re.compile(r"theta|omega|tau|armplant|plant|dormand|dopri|rk4|J_motor|fixed_substeps",
                             re.IGNORECASE)
    for path in [*(NATIVE_DIR / name for name in LAYER_FILES), NATIVE_DIR / "CMakeLists.txt"]:
        found = plant_words.findall(path.read_text())
        assert not found, f"{path.relative_to(NATIVE_DIR)} names {sorted(set(found))}"
