"""Build ArmLoop.fmu: one FMI 2.0 co-simulation FMU holding a plant and a controller in closed loop.

The container is made by fmu-manipulation-toolbox's ``FMUContainer`` (its prebuilt runtime,
``container.so`` / ``container.dll``, steps the embedded FMUs), not written here. It runs in
*sequential* mode with the controller first: at each internal step the controller reads the
plant's latest state and steps, then the plant reads the new torque and steps, which is
``cosim run --ordering gauss-seidel`` (the zero-delay sample-and-hold loop) step for step.

Two things are set beyond the library's defaults, each for a reason:

* the initialization order is plant first (:class:`_PlantFirstContainer`): the library cuts the
  loop before the first FMU of the configuration, which would initialize the controller without
  the plant's initial state and make ``tau_in`` read 0 at t = 0 where ``cosim run`` reads the torque
  of the initial state. The plant's outputs depend on its state alone, so plant first is exact;
* units: the library writes no ``unit`` attributes, so each exposed Real gets the unit of the
  variable it stands for, with its ``<Unit>`` definition copied from the embedded FMU.

fmpy's own container (``fmpy.container_fmu``, 0.1.0) was measured and not used: with
``parallelDoStep=False`` it steps every FMU and exchanges afterwards (one step of delay, like
Jacobi) and, on this pair, fails at t = 0.255 s (docs/fmus.md, "ArmLoop.fmu").
"""

from __future__ import annotations

import logging
import shutil
import tempfile
from collections.abc import Sequence
from pathlib import Path
from xml.etree import ElementTree as ET

from control_design.scenario import PAPER_STEP, PAPER_T_END, PAPER_X0
from cosim.build import BuildError
from cosim.build.metadata import PROJECT, provenance_attributes
from cosim.build.pythonfmus import write_with_model_description
from plant_fmu.model import STATE_NAMES

#: File and model identifier of the closed-loop FMU.
LOOP_NAME = "ArmLoop"
#: Names of the embedded FMUs inside the container (they prefix its local link variables).
PLANT, CONTROLLER = "plant", "controller"
#: The exposed set-point: container input -> controller input.
SET_POINT = "theta_ref"
#: The exposed torque, the controller's output.
TORQUE = "tau_in"
#: Initial-state parameter of the plant (and of ArmLoop) for each state.
INITIAL = {s: f"{s}_0" for s in STATE_NAMES}
#: What each role must declare: causality -> variable names (docs/model.md §4).
NEEDS = {
    PLANT: {"input": (TORQUE,), "output": STATE_NAMES, "parameter": tuple(INITIAL.values())},
    CONTROLLER: {"input": (*STATE_NAMES, SET_POINT), "output": (TORQUE,)},
}


def _library_version() -> str:
    from importlib import metadata

    try:
        return metadata.version("fmu-manipulation-toolbox")
    except metadata.PackageNotFoundError:
        return "(version unknown)"


def _library():
    """The container class of fmu-manipulation-toolbox, with the plant initialized first."""
    try:
        from fmu_manipulation_toolbox.container import FMUContainer, FMUContainerError
    except ImportError:
        raise BuildError("--closed-loop needs fmu-manipulation-toolbox (pip install fmu-manipulation-toolbox)") \
            from None

    class _PlantFirstContainer(FMUContainer):
        def initialization_order(self, fmu_rank: dict[str, int]) -> list[int]:
            # The plant's outputs need no input, so initializing it first breaks the loop exactly.
            return [fmu_rank[f"{PLANT}.fmu"], fmu_rank[f"{CONTROLLER}.fmu"]]

    return _PlantFirstContainer, FMUContainerError


def check_interface(role: str, fmu: str | Path):
    """The fmpy model description of ``fmu`` once it has the variables its ``role`` needs.

    Parameters
    ----------
    role : {"plant", "controller"}
        What the FMU is used as.
    fmu : str or pathlib.Path
        The FMU file.

    Raises
    ------
    BuildError
        One line: the file is missing or unreadable, not FMI 2.0 co-simulation, or lacks variables.
    """
    from fmpy import read_model_description

    path = Path(fmu)
    if not path.is_file():
        raise BuildError(f"{role} FMU {path}: file not found")
    try:
        md = read_model_description(str(path), validate=False)
    except Exception as e:  # noqa: BLE001 - any unreadable FMU is one line for the user
        raise BuildError(f"{role} FMU {path}: cannot read its modelDescription.xml ({e})") from None
    if md.fmiVersion != "2.0" or md.coSimulation is None:
        raise BuildError(f"{role} FMU {path}: need an FMI 2.0 co-simulation FMU (it is FMI {md.fmiVersion}"
                         f"{'' if md.coSimulation else ', model exchange only'})")
    have = {(v.causality, v.name) for v in md.modelVariables if v.type == "Real"}
    missing = [f"{name} ({causality})" for causality, names in NEEDS[role].items() for name in names
               if (causality, name) not in have]
    if missing:
        raise BuildError(f"{role} FMU {path} lacks the Real variables {', '.join(missing)} of the {role} interface")
    return md


def build_closed_loop(plant_fmu: str | Path, controller_fmu: str | Path, out_dir: str | Path, *,
                      x0: Sequence[float] = PAPER_X0, step: float = PAPER_STEP, stop_time: float = PAPER_T_END,
                      name: str = LOOP_NAME, sequential: bool = True) -> Path:
    """Wrap a plant and a controller into one closed-loop FMI 2.0 co-simulation FMU.

    Parameters
    ----------
    plant_fmu, controller_fmu : str or pathlib.Path
        Any pair with the interfaces of ArmPlant and TSPDCController (docs/model.md §4).
    out_dir : str or pathlib.Path
        Folder for ``<name>.fmu`` (created if needed); the file is replaced in one rename.
    x0 : sequence of 6 floats
        Start values of the initial-state parameters ``theta_motor_0 … omega_arm_0`` (rad, rad/s);
        default the paper's (arm at 2°).
    step : float
        Internal step of the container (s): the loop is sampled at this step whatever the
        importer's communication step (docs/fmus.md). Default the paper's 1 ms.
    stop_time : float
        Stop time of the DefaultExperiment (s).
    name : str
        File name (without ``.fmu``) and model identifier.
    sequential : bool
        The library's sequential mode (the default, and the only one equal to ``cosim run``);
        False builds its parallel mode, every FMU stepped from the previous exchange, to measure it
        (``bench/closed_loop.py``).

    Returns
    -------
    pathlib.Path
        ``out_dir/<name>.fmu``: input ``theta_ref`` (rad); outputs the six states and ``tau_in``
        (N.m); parameters ``<state>_0``.

    Raises
    ------
    BuildError
        One line: an FMU missing or without the expected variables, the library missing, or
        the library refusing the container.
    """
    if len(x0) != len(STATE_NAMES):
        raise BuildError(f"x0 needs {len(STATE_NAMES)} values (one per state), got {len(x0)}")
    if not step > 0:
        raise BuildError(f"the container step must be > 0 s, got {step!r}")
    container_class, container_error = _library()
    mds = {PLANT: check_interface(PLANT, plant_fmu), CONTROLLER: check_interface(CONTROLLER, controller_fmu)}
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    target = out / f"{name}.fmu"
    log = logging.getLogger("fmu_manipulation_toolbox")
    problems = _Collect()
    saved = log.propagate, log.level
    log.addHandler(problems)
    log.propagate, log.level = False, logging.WARNING  # its warnings (unconnected w[k], y) are expected
    try:
        with tempfile.TemporaryDirectory(prefix="armloop_") as tmp:
            stage = Path(tmp)
            # Copied under their roles' names: the container designates them by file name.
            shutil.copyfile(controller_fmu, stage / f"{CONTROLLER}.fmu")
            shutil.copyfile(plant_fmu, stage / f"{PLANT}.fmu")
            c = container_class(name, stage)
            c.start_time, c.stop_time = 0.0, float(stop_time)
            p, k = f"{PLANT}.fmu", f"{CONTROLLER}.fmu"
            c.get_fmu(k)  # the controller first: sequential mode steps in this order
            c.get_fmu(p)
            for s in STATE_NAMES:
                c.add_link(p, s, k, s)
                c.add_output(p, s, s)
            c.add_link(k, TORQUE, p, TORQUE)
            c.add_output(k, TORQUE, TORQUE)
            c.add_input(SET_POINT, k, SET_POINT)
            for s, value in zip(STATE_NAMES, x0):
                c.add_input(INITIAL[s], p, INITIAL[s])
                c.add_start_value(p, INITIAL[s], repr(float(value)))
            c.make_fmu(f"{name}.fmu", step, sequential=sequential)
            if problems.errors:
                raise BuildError(f"fmu-manipulation-toolbox: {problems.errors[0]}")
            # the library writes no units: each exposed Real gets its embedded FMU's
            write_with_model_description(stage / f"{name}.fmu", target, lambda xml: add_units(xml, mds))
    except container_error as e:
        raise BuildError(f"fmu-manipulation-toolbox cannot build {name}.fmu: {e}") from None
    finally:
        log.removeHandler(problems)
        log.propagate, log.level = saved
    return target


class _Collect(logging.Handler):
    """Keeps the library's error messages (it logs some problems instead of raising)."""

    def __init__(self):
        super().__init__(logging.ERROR)
        self.errors: list[str] = []

    def emit(self, record: logging.LogRecord) -> None:
        self.errors.append(record.getMessage())


def _source(name: str) -> tuple[str, str]:
    """``(role, variable)`` an ArmLoop variable stands for (exposed names, and ``role.var`` links)."""
    if name == SET_POINT or name == TORQUE:
        return CONTROLLER, name
    role, dot, var = name.partition(".")
    if dot and role in (PLANT, CONTROLLER):
        return role, var
    return PLANT, name


def add_units(xml: bytes, mds: dict) -> bytes:
    """The container's modelDescription.xml with the embedded FMUs' units on its Reals.

    ``mds`` maps each role to its fmpy model description; the ``<Unit>`` definitions come from the
    embedded FMU's own modelDescription (read by fmpy), so a unit means what it meant there.
    """
    root = ET.fromstring(xml)
    units = {role: {v.name: v.unit or (v.declaredType.unit if v.declaredType else None) for v in md.modelVariables}
             for role, md in mds.items()}
    definitions = {u.name: u for md in mds.values() for u in md.unitDefinitions}
    used = set()
    for sv in root.iter("ScalarVariable"):
        real = sv.find("Real")
        if real is None:
            continue
        if sv.get("causality") == "independent":
            unit = "s"
            sv.set("description", sv.get("description") or "simulation time")  # the container gives none
        else:
            role, var = _source(sv.get("name"))
            unit = units[role].get(var)
        if unit:
            real.set("unit", unit)
            used.add(unit)
    unit_defs = ET.Element("UnitDefinitions")
    for unit in sorted(used):
        u = ET.SubElement(unit_defs, "Unit", name=unit)
        base = definitions[unit].baseUnit if unit in definitions else None
        if unit == "s" and base is None:
            ET.SubElement(u, "BaseUnit", s="1")
        elif base is not None:
            exps = {k: getattr(base, k) for k in ("kg", "m", "s", "A", "K", "mol", "cd", "rad")}
            attrs = {k: str(v) for k, v in exps.items() if v}
            if base.factor != 1.0:
                attrs["factor"] = repr(base.factor)
            if base.offset != 0.0:
                attrs["offset"] = repr(base.offset)
            ET.SubElement(u, "BaseUnit", attrs)
    children = list(root)
    cs_index = next(i for i, el in enumerate(children) if el.tag == "CoSimulation")
    root.insert(cs_index + 1, unit_defs)
    root.set("description", f"{root.get('modelName')}: {mds[CONTROLLER].modelName} and {mds[PLANT].modelName} in "
             "closed loop, stepped controller first (zero-delay sample-and-hold)")
    # ours, like every FMU we build; the container library stays named as what made it
    root.attrib.update(provenance_attributes(f"{root.get('generationTool') or 'FMUContainer'}, "
                                             f"fmu-manipulation-toolbox {_library_version()}"),
                       author=PROJECT)  # the library puts the login name of whoever built it
    ET.indent(root)
    return ET.tostring(root, encoding="UTF-8", xml_declaration=True)
