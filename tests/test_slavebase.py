"""fmu_common.slavebase and the slaves built on it: staging, refusal of broken resources,
torque overflow, FMU state round trips, and interfaces identical to the recorded ones.

``data/slave_interfaces.json`` holds the modelDescription of the three FMUs as built by the
slaves before they were rewritten on SlaveBase (recorded from that code with :func:`interface`).
"""

from __future__ import annotations

import json
import math
import zipfile
from dataclasses import asdict
from pathlib import Path
from xml.etree import ElementTree as ET

import pytest
from pythonfmu import Fmi2Slave

from control_design.design import design_to_dict
from controller_fmu.pdc import STRUCTURES
from controller_fmu.slave import DESIGN_FILE, TSPDCController
from controller_lin.slave import GAIN_FILE, LinearController
from cosim.build.pythonfmus import (
    COMMON_DIR,
    CONTROLLER_DIR,
    PLANT_DIR,
    BuildError,
    build_controller,
    build_linear_controller,
    stage_runtime,
)
from cosim.master.fmu import FMUError
from plant_fmu.model import PARAMETER_INFO, STATE_NAMES, ArmParams
from plant_fmu.slave import ArmPlant

INTERFACES = Path(__file__).parent / "data" / "slave_interfaces.json"
LINEAR_K = [-40.5, 30.25, -2.0, -1.0, -0.5, -0.2]


def synthetic_design(structure: str) -> dict:
    """A small deterministic design (the solver's gains vary in their last digits between machines)."""
    names = STRUCTURES[structure]
    return {"structure": structure,
            "premises": [{"name": p, "z_min": -1.5 - k, "z_max": 2.25 + k / 3} for k, p in enumerate(names)],
            "gains": [[-(j + 1) * 1.1 - i / 7 for i in range(6)] for j in range(2 ** len(names))],
            "params": asdict(ArmParams())}


def interface(fmu: Path) -> dict:
    """What a host sees of an FMU's interface: every variable's attributes, the model structure,
    the model's name, description, author, default experiment and co-simulation flags."""
    with zipfile.ZipFile(fmu) as z:
        root = ET.fromstring(z.read("modelDescription.xml"))
    variables = []
    for sv in root.iter("ScalarVariable"):
        (typ,) = list(sv)
        variables.append({**sv.attrib, "type": typ.tag, **{f"{typ.tag}.{k}": v for k, v in typ.attrib.items()}})
    return {"model": {k: root.get(k) for k in ("modelName", "description", "author", "fmiVersion")},
            "default_experiment": root.find("DefaultExperiment").attrib,
            "co_simulation": root.find("CoSimulation").attrib,
            "units": [{**u.attrib, **{f"{b.tag}.{k}": v for b in u for k, v in b.attrib.items()}}
                      for u in root.iter("Unit")],
            "structure": [[c.tag, [u.attrib for u in c]] for c in root.find("ModelStructure")],
            "variables": variables}


@pytest.fixture(scope="module")
def linear_path(tmp_path_factory):
    return build_linear_controller(LINEAR_K, tmp_path_factory.mktemp("lin"), {"note": "test"})


@pytest.fixture(scope="module")
def design_dict(default_design):
    return design_to_dict(default_design)


# --------------------------------------------------------------------------- staging


def test_stage_refuses_two_runtime_modules_with_one_basename(tmp_path):
    with pytest.raises(BuildError, match="distinct basenames") as e:
        stage_runtime(tmp_path / "a", PLANT_DIR / "slave.py", "x_slave", "x_rt",
               [PLANT_DIR / "model.py", PLANT_DIR / "interface.py", CONTROLLER_DIR / "interface.py"])
    assert "plant_fmu/interface.py" in str(e.value) and "controller_fmu/interface.py" in str(e.value)
    with pytest.raises(BuildError, match="__init__"):
        stage_runtime(tmp_path / "b", PLANT_DIR / "slave.py", "x_slave", "x_rt", [COMMON_DIR / "__init__.py"])
    script = stage_runtime(tmp_path / "c", PLANT_DIR / "slave.py", "x_slave", "x_rt", [PLANT_DIR / "model.py"])
    assert script.name == "x_slave.py" and (tmp_path / "c" / "x_rt" / "model.py").is_file()


def test_every_fmu_bundles_the_base_and_the_controllers_the_saturation(plant_path, controller_path, linear_path):
    for path, package, saturation in ((plant_path, "armplant_rt", False), (controller_path, "tspdc_rt", True),
                                      (linear_path, "linctl_rt", True)):
        with zipfile.ZipFile(path) as z:
            names = set(z.namelist())
        assert f"resources/{package}/slavebase.py" in names and f"resources/{package}/guards.py" in names
        assert (f"resources/{package}/saturation.py" in names) == saturation


# --------------------------------------------------------------------------- interfaces


@pytest.mark.parametrize("which", ["ArmPlant", "TSPDC_paper16", "TSPDC_reduced4", "LinearController"])
def test_interfaces_are_the_recorded_ones(which, plant_path, linear_path, tmp_path):
    """Names, causalities, variabilities, value references, starts, units and descriptions as the
    slaves gave them before the base class (and the structure, units and flags around them)."""
    if which == "ArmPlant":
        fmu = plant_path
    elif which == "LinearController":
        fmu = linear_path
    else:
        fmu = build_controller(synthetic_design(which.split("_")[1]), tmp_path)
    recorded = json.loads(INTERFACES.read_text())[which]
    got = interface(fmu)
    assert got["variables"] == recorded["variables"]
    assert got == recorded


# --------------------------------------------------------------------------- broken resources


def _broken_designs(design: dict) -> dict[str, object]:
    """Name -> the content of a broken tspdc_design.json (bytes, or None for a missing file)."""
    def edit(**changes):
        return json.dumps({**design, **changes}).encode()

    short_row = [row[:5] if j == 3 else row for j, row in enumerate(design["gains"])]
    nan_row = [[math.nan] * 6 if j == 0 else row for j, row in enumerate(design["gains"])]
    params = {k: v for k, v in design["params"].items() if k != "J_arm"}
    return {"missing": None, "not JSON": b'{"structure": "paper16", ', "not an object": b"[1, 2]",
            "unknown structure": edit(structure="paper8"),
            "no gains": json.dumps({k: v for k, v in design.items() if k != "gains"}).encode(),
            "gains not r rows": edit(gains=design["gains"][:15]), "gain row of 5": edit(gains=short_row),
            "non-finite gain": edit(gains=nan_row), "gain as text": edit(gains=[["1"] * 6] * 16),
            "premises of another structure": edit(premises=design["premises"][:2]),
            "premise misnamed": edit(premises=[{**design["premises"][0], "name": "K_gb"}, *design["premises"][1:]]),
            "missing param": edit(params=params), "params not an object": edit(params=[1.0])}


def _why(case: str) -> str:
    return {"missing": "cannot read", "not JSON": "cannot read"}.get(case, "cannot use")


@pytest.mark.parametrize("case", list(_broken_designs(synthetic_design("paper16"))))
def test_a_broken_design_file_refuses_initialization_in_process(case, tmp_path, design_dict):
    content = _broken_designs(design_dict)[case]
    if content is not None:
        (tmp_path / DESIGN_FILE).write_bytes(content)
    s = TSPDCController(instance_name="broken", resources=str(tmp_path))  # does not raise
    assert s.load_problem.startswith(f"{_why(case)} resources/{DESIGN_FILE}: ")
    # a consistent interface without the design: no weights, gains or premise bounds
    assert [v.name for v in s.vars.values()] == [*STATE_NAMES, "theta_ref", "tau_in", "in_region", "tau_max",
                                                 *PARAMETER_INFO]
    assert s.get_real(s._output_vrs) == [0.0] and s.get_boolean([s._flag_vr]) == [True]
    s.exit_initialization_mode()
    assert s.log_queue[-1].status.name == "error"
    assert s.log_queue[-1].msg == f"TSPDCController refuses to initialize: {s.load_problem}"
    assert not s.do_step(0.0, 1e-3) and s.log_queue[-1].msg == s.refused
    assert s._get_fmu_state()["refused"] == s.refused


@pytest.mark.parametrize("content", [None, b"not json", b'{"K": [1, 2, 3]}', b'{"K": [1, 2, 3, 4, 5, NaN]}',
                                     b'{"gains": [1, 2, 3, 4, 5, 6]}', b'[1, 2, 3, 4, 5, 6]'])
def test_a_broken_gain_file_refuses_initialization_in_process(content, tmp_path):
    if content is not None:
        (tmp_path / GAIN_FILE).write_bytes(content)
    s = LinearController(instance_name="broken", resources=str(tmp_path))
    assert f"resources/{GAIN_FILE}" in s.load_problem and s.K == [0.0] * 6
    assert len(s.vars) == 15
    s.exit_initialization_mode()
    assert s.log_queue[-1].status.name == "error"
    assert s.log_queue[-1].msg.startswith(f"LinearController refuses to initialize: {s.load_problem}")
    assert not s.do_step(0.0, 1e-3)


def _rewrite_resource(fmu: Path, dest: Path, name: str, content: bytes | None) -> Path:
    """A copy of ``fmu`` whose ``resources/name`` is ``content`` (None: removed)."""
    with zipfile.ZipFile(fmu) as z:
        entries = {i.filename: z.read(i.filename) for i in z.infolist()}
    if content is None:
        del entries[f"resources/{name}"]
    else:
        entries[f"resources/{name}"] = content
    out = dest / fmu.name
    with zipfile.ZipFile(out, "w", zipfile.ZIP_DEFLATED) as z:
        for filename, data in entries.items():
            z.writestr(filename, data)
    return out


@pytest.mark.parametrize("case", ["missing", "not JSON", "gain row of 5", "unknown structure", "missing param"])
def test_a_broken_design_resource_refuses_initialization_in_the_fmu(case, component, controller_path, design_dict,
                                                                     tmp_path):
    fmu = _rewrite_resource(controller_path, tmp_path, DESIGN_FILE, _broken_designs(design_dict)[case])
    ctrl = component(fmu)  # instantiation succeeds: nothing raised inside pythonfmu
    with pytest.raises(FMUError, match=f"refuses to initialize: {_why(case)} resources/{DESIGN_FILE}"):
        ctrl.initialize()
    assert any(m.status == "ERROR" and "TSPDCController refuses to initialize" in m.text for m in ctrl.log)
    with pytest.raises(FMUError, match="status 2 \\(discard\\).*refuses to initialize"):
        ctrl.step(0.0, 1e-3)


@pytest.mark.parametrize("content", [None, b'{"K": [1.0, 2.0]}'])
def test_a_broken_gain_resource_refuses_initialization_in_the_fmu(content, component, linear_path, tmp_path):
    ctrl = component(_rewrite_resource(linear_path, tmp_path, GAIN_FILE, content))
    why = f"LinearController refuses to initialize: cannot (read|use) resources/{GAIN_FILE}"
    with pytest.raises(FMUError, match=why):
        ctrl.initialize()
    with pytest.raises(FMUError, match="status 2 \\(discard\\).*refuses to initialize"):
        ctrl.step(0.0, 1e-3)


# --------------------------------------------------------------------------- torque overflow


def _huge_gains(which: str) -> dict:
    rows = 16 if which == "tspdc" else 1
    return {f"K[{j},{i}]": 1e308 for j in range(1, rows + 1) for i in range(1, 7)}


#: inputs whose torque overflows with the given gains (and not with the small state below)
_OVERFLOWING = {("tspdc", "huge input"): {"omega_gear": 1e308, "omega_arm": 1e308},  # default design: -inf
                ("linear", "huge input"): {"theta_motor": 1e308},  # K[1,1] = -40.5: -inf
                ("tspdc", "huge gains"): {"theta_arm": 3.0}, ("linear", "huge gains"): {"theta_arm": 3.0}}


@pytest.mark.parametrize("which", ["tspdc", "linear"])
@pytest.mark.parametrize("how", ["huge input", "huge gains"])
def test_an_overflowing_torque_is_an_error_and_keeps_the_output(which, how, component, controller_path, linear_path):
    ctrl = component(controller_path if which == "tspdc" else linear_path)
    ctrl.initialize(_huge_gains(which) if how == "huge gains" else {"tau_max": 5.0})
    small = dict(zip(STATE_NAMES, [0.0, 0.0, 1e-309, 0.0, 0.0, 0.0]))  # finite torque even with huge gains
    ctrl.set(small)
    ctrl.step(0.0, 1e-3)
    before = ctrl.get(["tau_in"])
    assert math.isfinite(before[0])
    ctrl.set(_OVERFLOWING[which, how])
    with pytest.raises(FMUError, match=r"status 2 \(discard\).*torque is -?inf at t = 0.001 s \(overflow\)"):
        ctrl.step(1e-3, 1e-3)
    assert any(m.status == "ERROR" and "(overflow)" in m.text for m in ctrl.log)
    assert ctrl.get(["tau_in"]) == before  # the output is not the overflow
    ctrl.set(small)
    ctrl.step(1e-3, 1e-3)  # and it goes on, from where it was, once the torque is finite again
    assert ctrl.get(["tau_in"]) == before


def test_an_overflowing_torque_at_initialization_is_an_error(component, linear_path):
    ctrl = component(linear_path)
    with pytest.raises(FMUError, match="overflow"):
        ctrl.initialize({"omega_arm": 1e308, "K[1,6]": 1e10})


# --------------------------------------------------------------------------- FMU state


def _slaves(tmp_path, design_dict):
    (tmp_path / DESIGN_FILE).write_text(json.dumps(design_dict))
    (tmp_path / GAIN_FILE).write_text(json.dumps({"K": LINEAR_K}))
    plant = ArmPlant(instance_name="plant", resources=None)
    plant.set_real([_vr(plant, "theta_arm_0")], [0.035])
    return {"plant": plant, "tspdc": TSPDCController(instance_name="tspdc", resources=str(tmp_path)),
            "linear": LinearController(instance_name="linear", resources=str(tmp_path))}


def _vr(slave, name: str) -> int:
    return next(vr for vr, v in slave.vars.items() if v.name == name)


def _run(s, k0, n):
    """n steps from step k0 with inputs that vary, the outputs (and flag) after each."""
    out = []
    for k in range(k0, k0 + n):
        values = [0.02 * math.sin(0.7 * k + i) for i in range(len(s._input_vrs))]
        s.set_real(s._input_vrs, values)
        assert s.do_step(k * 1e-3, 1e-3)
        out.append((s.get_real(s._output_vrs), s.get_boolean([s._flag_vr]) if s._flag_vr is not None else None))
    return out


@pytest.mark.parametrize("which", ["plant", "tspdc", "linear"])
def test_state_round_trip_in_process(which, tmp_path, design_dict):
    s = _slaves(tmp_path, design_dict)[which]
    s.exit_initialization_mode()
    _run(s, 0, 20)
    state = s._get_fmu_state()
    blob = Fmi2Slave._fmu_state_to_bytes(state)  # what serializeFMUstate does
    first = _run(s, 20, 30)
    s._set_fmu_state(state)
    assert _run(s, 20, 30) == first
    s._set_fmu_state(state)  # a state can be set more than once
    assert _run(s, 20, 30) == first
    s._set_fmu_state(Fmi2Slave._fmu_state_from_bytes(blob))
    assert _run(s, 20, 30) == first
    assert json.loads(blob) == state  # plain JSON: nothing lost in serialization


@pytest.mark.parametrize("which", ["plant", "tspdc", "linear"])
def test_parameters_still_reach_the_slave_after_a_restore(which, tmp_path, design_dict):
    """setFMUstate replaces the state's lists and dicts: the setters must find the new ones."""
    s = _slaves(tmp_path, design_dict)[which]
    state = s._get_fmu_state()
    s._set_fmu_state(state)
    name = {"plant": "J_arm", "tspdc": "K[2,3]", "linear": "K[1,3]"}[which]
    vr = _vr(s, name)
    s.set_real([vr], [0.75])
    assert s.get_real([vr]) == [0.75]
    got = s.par["J_arm"] if which == "plant" else s.K[1][2] if which == "tspdc" else s.K[2]
    assert got == 0.75
    assert s._get_fmu_state() != state


def test_linear_controller_state_round_trip_in_the_fmu(component, linear_path):
    ctrl = component(linear_path)
    ctrl.initialize({"tau_max": 3.0})
    xs = [[0.01 * math.sin(k + i) for i in range(6)] for k in range(20)]

    def run():
        out = []
        for k, x in enumerate(xs):
            ctrl.set(dict(zip(STATE_NAMES, x)))
            ctrl.step(k * 1e-3, 1e-3)
            out.append(ctrl.get(["tau_in"])[0])
        return out

    state = ctrl.slave.getFMUstate()
    first = run()
    ctrl.slave.setFMUstate(state)
    assert run() == first
    blob = ctrl.slave.serializeFMUstate(state)
    ctrl.slave.freeFMUstate(state)
    restored = ctrl.slave.deSerializeFMUstate(blob)
    ctrl.slave.setFMUstate(restored)
    ctrl.slave.freeFMUstate(restored)
    assert run() == first


def test_a_refused_slave_stays_refused_across_a_restore(tmp_path):
    s = ArmPlant(instance_name="p", resources=None)
    s.par["J_arm"] = -1.0
    s.exit_initialization_mode()
    state = s._get_fmu_state()
    fresh = ArmPlant(instance_name="q", resources=None)
    fresh._set_fmu_state(json.loads(json.dumps(state)))
    assert not fresh.do_step(0.0, 1e-3)
    assert fresh.log_queue[-1].msg.startswith("ArmPlant refuses to initialize: ") and "J_arm" in fresh.refused


def test_misuse_of_add_input_is_caught_at_build_time():
    class Bad(ArmPlant):
        def __init__(self, **kwargs):
            super().__init__(**kwargs)
            self.add_input("late", "connected after theta_ref", connected=False)
            self.add_input("later", "connected after an unconnected input")

    with pytest.raises(ValueError, match="after an unconnected one"):
        Bad(instance_name="bad", resources=None)
