"""System description of a co-simulation: components, connections, parameters.

Read from and written to SSP 1.0 ``SystemStructure.ssd`` files (fmpy's reader, with
schema validation), and checked before any FMU is instantiated: each component's archive
against the rules of :mod:`cosim.master.archive`, the connections and parameters against
the components' modelDescriptions (:func:`check_system`), and a system connected by name
against the connections the plant-controller loop needs (:func:`missing_connections`).
"""

from __future__ import annotations

import math
import tempfile
import zipfile
from dataclasses import dataclass, field
from pathlib import Path
from xml.etree import ElementTree as ET

from fmpy import read_model_description

from atomicio.files import atomic_path
from cosim.master import archive

NS = {
    "ssd": "http://ssp-standard.org/SSP1/SystemStructureDescription",
    "ssc": "http://ssp-standard.org/SSP1/SystemStructureCommon",
    "ssv": "http://ssp-standard.org/SSP1/SystemStructureParameterValues",
}


class SystemError_(Exception):  # noqa: N801 - "SystemError" is a builtin
    """The system cannot be run; the message lists every problem, one per line."""


@dataclass(frozen=True)
class Connection:
    start_element: str
    start_connector: str
    end_element: str
    end_connector: str

    def __str__(self) -> str:
        return f"{self.start_element}.{self.start_connector} -> {self.end_element}.{self.end_connector}"


@dataclass(frozen=True)
class System:
    """Components (name → FMU path, in Gauss–Seidel order), connections, parameter values."""

    components: dict[str, Path]
    connections: tuple[Connection, ...]
    parameters: dict[str, dict[str, float]] = field(default_factory=dict)
    name: str = "ArmLoop"


def describe_fmu(path: Path):
    """``(model description, None)`` of the FMU at ``path``, or ``(None, why it cannot be read)``."""
    try:
        return read_model_description(str(path), validate=False), None
    except FileNotFoundError:
        return None, f"{path}: file not found"
    except zipfile.BadZipFile:
        return None, f"{path}: not an FMU (not a zip archive)"
    except Exception as e:  # noqa: BLE001 - any unreadable modelDescription is reported, not raised
        return None, f"{path}: cannot read modelDescription.xml ({e})"


def connect_by_name(components: dict[str, Path]) -> tuple[Connection, ...]:
    """Every output of one component feeding the same-named input of another (docs/model.md §4)."""
    mds = {name: describe_fmu(path)[0] for name, path in components.items()}
    outputs = {n: {v.name for v in md.modelVariables if v.causality == "output"} for n, md in mds.items() if md}
    inputs = {n: [v.name for v in md.modelVariables if v.causality == "input"] for n, md in mds.items() if md}
    conns = []
    for dst, names in inputs.items():
        for var in names:
            for src, outs in outputs.items():
                if src != dst and var in outs:
                    conns.append(Connection(src, var, dst, var))
    return tuple(conns)


#: The six states the plant feeds the controller (docs/model.md §4), in the plant's order.
ARM_STATES = ("theta_motor", "theta_gear", "theta_arm", "omega_motor", "omega_gear", "omega_arm")
#: The connections of the plant-controller loop (docs/model.md §4): the torque from the
#: controller to the plant and the six states back.
ARM_LOOP = (Connection("controller", "tau_in", "plant", "tau_in"),
            *(Connection("plant", s, "controller", s) for s in ARM_STATES))


def missing_connections(system: System, required: tuple[Connection, ...] = ARM_LOOP) -> list[Connection]:
    """The connections of ``required`` (by default the plant-controller loop) that ``system`` lacks, in order.

    A system connected by name (:func:`connect_by_name`) whose FMUs use other names, or have the
    roles swapped, comes out with some loop connections missing and would otherwise run open.
    """
    have = set(system.connections)
    return [c for c in required if c not in have]


def loop_problem(system: System, required: tuple[Connection, ...] = ARM_LOOP) -> str | None:
    """One line saying which connections of ``required`` are missing from ``system``, or None."""
    missing = missing_connections(system, required)
    if not missing:
        return None
    return f"the loop needs {', '.join(map(str, missing))}; these are missing (docs/model.md §4)"


def check_system(system: System) -> list[str]:
    """Everything that would make the run fail, as one message per problem (empty: runnable).

    Each component's FMU is inspected first (:func:`cosim.master.archive.inspect`: a safe,
    sound FMI 2.0 co-simulation archive with this platform's binary), extracting nothing; an FMU
    with a problem there is reported as ``<component>: <path>: <rule broken>`` and its variables
    are not looked at.
    """
    problems: list[str] = []
    variables = {}
    for name, path in system.components.items():
        inspection = archive.inspect(path)
        if inspection.problems:
            problems += [f"{name}: {message}" for message in inspection.messages()]
            continue
        variables[name] = {v.name: v for v in inspection.md.modelVariables}
    for c in system.connections:
        ends = ((c.start_element, c.start_connector, "output"), (c.end_element, c.end_connector, "input"))
        found = []
        for comp, var, causality in ends:
            if comp not in system.components:
                problems.append(f"connection {c}: no component named {comp!r}")
            elif comp in variables and var not in variables[comp]:
                problems.append(f"connection {c}: {comp} has no variable {var!r}")
            elif comp in variables and variables[comp][var].causality != causality:
                problems.append(f"connection {c}: {comp}.{var} is {variables[comp][var].causality}, "
                                f"must be {causality}")
            elif comp in variables:
                found.append(variables[comp][var])
        if len(found) == 2:
            a, b = found
            if a.type != b.type:
                problems.append(f"connection {c}: type {a.type} -> {b.type}")
            elif a.unit and b.unit and a.unit != b.unit:  # a side without a unit is not a mismatch
                problems.append(f"connection {c}: unit {a.unit or 'none'} -> {b.unit or 'none'}")
    fed = {(c.end_element, c.end_connector) for c in system.connections}
    if len(fed) != len(system.connections):
        problems.append("an input is fed by more than one connection")
    for comp, values in system.parameters.items():
        if comp not in system.components:
            problems.append(f"parameter binding for unknown component {comp!r}")
        elif comp in variables:
            for var in values:
                if var not in variables[comp]:
                    problems.append(f"parameter {comp}.{var}: no such variable")
    return problems


# -- SSD --------------------------------------------------------------------------------------

def write_ssd(system: System, path: str | Path) -> Path:
    """Write ``system`` as an SSP 1.0 SystemStructure.ssd (component sources relative to it)."""
    path = Path(path)
    for prefix, uri in NS.items():
        ET.register_namespace(prefix, uri)
    q = lambda ns, tag: f"{{{NS[ns]}}}{tag}"  # noqa: E731
    root = ET.Element(q("ssd", "SystemStructureDescription"), version="1.0", name=system.name,
                      generationTool="ts-pdc-cosim")
    sysel = ET.SubElement(root, q("ssd", "System"), name=system.name)
    elements = ET.SubElement(sysel, q("ssd", "Elements"))
    connected: dict[str, dict[str, str]] = {}
    for c in system.connections:
        connected.setdefault(c.start_element, {})[c.start_connector] = "output"
        connected.setdefault(c.end_element, {})[c.end_connector] = "input"
    for name, fmu in system.components.items():
        md, _ = describe_fmu(fmu)
        units = {v.name: v.unit for v in md.modelVariables} if md else {}
        try:
            source = Path(fmu).resolve().relative_to(path.parent.resolve()).as_posix()
        except ValueError:
            source = Path(fmu).resolve().as_uri()
        comp = ET.SubElement(elements, q("ssd", "Component"), name=name, type="application/x-fmu-sharedlibrary",
                             source=source)
        conns = ET.SubElement(comp, q("ssd", "Connectors"))
        for var, kind in connected.get(name, {}).items():
            conn = ET.SubElement(conns, q("ssd", "Connector"), name=var, kind=kind)
            real = ET.SubElement(conn, q("ssc", "Real"))
            if units.get(var):
                real.set("unit", units[var])
        if system.parameters.get(name):
            bindings = ET.SubElement(comp, q("ssd", "ParameterBindings"))
            binding = ET.SubElement(bindings, q("ssd", "ParameterBinding"))
            values = ET.SubElement(binding, q("ssd", "ParameterValues"))
            pset = ET.SubElement(values, q("ssv", "ParameterSet"), version="1.0", name=f"{name}_parameters")
            params = ET.SubElement(pset, q("ssv", "Parameters"))
            for var, value in system.parameters[name].items():
                p = ET.SubElement(params, q("ssv", "Parameter"), name=var)
                ET.SubElement(p, q("ssv", "Real"), value=repr(float(value)))
    cons = ET.SubElement(sysel, q("ssd", "Connections"))
    for c in system.connections:
        ET.SubElement(cons, q("ssd", "Connection"), startElement=c.start_element, startConnector=c.start_connector,
                      endElement=c.end_element, endConnector=c.end_connector)
    ET.indent(root)
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(path) as tmp:
        ET.ElementTree(root).write(tmp, encoding="UTF-8", xml_declaration=True)
    return path


def read_system(path: str | Path) -> System:
    """Read an .ssd file (or an .ssp archive holding SystemStructure.ssd).

    Raises SystemError_ with one line when the file cannot be read or is not valid SSP.
    """
    from fmpy.ssp.ssd import read_ssd

    path = Path(path)
    if not path.is_file():
        raise SystemError_(f"system description not found: {path}")
    base = path.parent
    try:
        if zipfile.is_zipfile(path):
            ssd = read_ssd(str(path))
        else:
            with tempfile.TemporaryDirectory() as tmp:
                ssp = Path(tmp) / "system.ssp"
                with zipfile.ZipFile(ssp, "w") as z:
                    z.write(path, "SystemStructure.ssd")
                ssd = read_ssd(str(ssp))
    except Exception as e:  # noqa: BLE001 - XML and schema errors become one line
        raise SystemError_(f"{path} is not a valid SSP 1.0 system description: {str(e).splitlines()[0]}") from None
    components: dict[str, Path] = {}
    parameters: dict[str, dict[str, float]] = {}
    for el in ssd.system.elements:
        if el.source is None:
            continue
        src = el.source
        components[el.name] = Path(src[7:]) if src.startswith("file://") else (base / src)
        for binding in el.parameterBindings:
            for pset in binding.parameterValues:
                for p in pset.parameters:
                    try:
                        value = float(p.value)
                    except (TypeError, ValueError):
                        raise SystemError_(f"{path}: parameter {el.name}.{p.name} has the value {p.value!r}, "
                                           f"not a number") from None
                    if not math.isfinite(value):
                        raise SystemError_(f"{path}: parameter {el.name}.{p.name} = {p.value!r} is not finite")
                    parameters.setdefault(el.name, {})[p.name] = value
    conns = tuple(Connection(c.startElement, c.startConnector, c.endElement, c.endConnector)
                  for c in ssd.system.connections)
    return System(components, conns, parameters, ssd.system.name or "system")
