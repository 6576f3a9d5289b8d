"""System description of a co-simulation: components, connections, parameters.

Read from and written to SSP 1.0 ``SystemStructure.ssd`` files and self-contained ``.ssp``
archives (fmpy's reader, with schema validation; the layout and the parameter bindings in
docs/cosim.md, "SSP files"), and checked before any FMU is instantiated: each component's archive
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
from xml.parsers import expat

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


# -- SSD and SSP ------------------------------------------------------------------------------

#: The system description at the top of an ``.ssp`` archive (SSP 1.0: the archive's default SSD).
SSD_NAME = "SystemStructure.ssd"
#: Where an ``.ssp`` written by :func:`write_ssp` holds its FMUs and parameter files.
RESOURCES = "resources"
#: The system-level parameter set of an ``.ssp``: names qualified by the component
#: (``plant.theta_arm_0``), the form ``fmpy.ssp.simulate_ssp`` takes as its ``parameter_set``.
SYSTEM_SSV = f"{RESOURCES}/parameters.ssv"
_BASE_UNITS = ("kg", "m", "s", "A", "K", "mol", "cd", "rad")
#: ``.ssp`` archives extracted by :func:`read_system` without a folder given: removed at exit.
_EXTRACTED: list[tempfile.TemporaryDirectory] = []


def _q(ns: str, tag: str) -> str:
    return f"{{{NS[ns]}}}{tag}"


def _parameter_set(parent: ET.Element | None, name: str, values: dict[str, float]) -> ET.Element:
    """An ``ssv:ParameterSet`` of Real values (under ``parent``, or a root element when None)."""
    attrs = {"version": "1.0", "name": name}
    pset = ET.Element(_q("ssv", "ParameterSet"), attrs) if parent is None else \
        ET.SubElement(parent, _q("ssv", "ParameterSet"), attrs)
    params = ET.SubElement(pset, _q("ssv", "Parameters"))
    for var, value in values.items():
        p = ET.SubElement(params, _q("ssv", "Parameter"), name=var)
        ET.SubElement(p, _q("ssv", "Real"), value=repr(float(value)))
    return pset


def _ssd_tree(system: System, sources: dict[str, str], stop_time: float | None,
              system_ssv: str | None = None) -> ET.Element:
    """The SystemStructureDescription of ``system``, its components' sources given as ``sources``.

    Element order as SSP 1.0 requires it: System (its ParameterBindings, Elements,
    Connections), then Units (every unit a connector uses, from the FMUs' UnitDefinitions),
    then DefaultExperiment (startTime 0, ``stop_time`` when given). Each component's
    parameters are an inline ParameterBinding (what libcosim and our reader apply);
    ``system_ssv`` adds a system-level binding referencing that file (qualified names).
    """
    for prefix, uri in NS.items():
        ET.register_namespace(prefix, uri)
    root = ET.Element(_q("ssd", "SystemStructureDescription"), version="1.0", name=system.name,
                      generationTool="ts-pdc-cosim")
    sysel = ET.SubElement(root, _q("ssd", "System"), name=system.name)
    if system_ssv:
        bindings = ET.SubElement(sysel, _q("ssd", "ParameterBindings"))
        ET.SubElement(bindings, _q("ssd", "ParameterBinding"), source=system_ssv)
    elements = ET.SubElement(sysel, _q("ssd", "Elements"))
    connected: dict[str, dict[str, str]] = {}
    for c in system.connections:
        connected.setdefault(c.start_element, {})[c.start_connector] = "output"
        connected.setdefault(c.end_element, {})[c.end_connector] = "input"
    used_units: dict[str, object] = {}
    for name, fmu in system.components.items():
        md, _ = describe_fmu(fmu)
        units = {v.name: v.unit for v in md.modelVariables} if md else {}
        # a unit is written only with its definition (ssd:Units needs the base unit)
        definitions = {u.name: u for u in md.unitDefinitions if u.baseUnit is not None} if md else {}
        comp = ET.SubElement(elements, _q("ssd", "Component"), name=name, type="application/x-fmu-sharedlibrary",
                             source=sources[name])
        conns = ET.SubElement(comp, _q("ssd", "Connectors"))
        for var, kind in connected.get(name, {}).items():
            conn = ET.SubElement(conns, _q("ssd", "Connector"), name=var, kind=kind)
            real = ET.SubElement(conn, _q("ssc", "Real"))
            unit = units.get(var)
            if unit and unit in definitions:
                real.set("unit", unit)
                used_units.setdefault(unit, definitions[unit])
        if system.parameters.get(name):
            bindings = ET.SubElement(comp, _q("ssd", "ParameterBindings"))
            binding = ET.SubElement(bindings, _q("ssd", "ParameterBinding"))
            values = ET.SubElement(binding, _q("ssd", "ParameterValues"))
            _parameter_set(values, f"{name}_parameters", system.parameters[name])
    cons = ET.SubElement(sysel, _q("ssd", "Connections"))
    for c in system.connections:
        ET.SubElement(cons, _q("ssd", "Connection"), startElement=c.start_element, startConnector=c.start_connector,
                      endElement=c.end_element, endConnector=c.end_connector)
    if used_units:
        units_el = ET.SubElement(root, _q("ssd", "Units"))
        for unit_name in sorted(used_units):
            base = used_units[unit_name].baseUnit
            attrs = {k: str(getattr(base, k)) for k in _BASE_UNITS if getattr(base, k)}
            if base.factor != 1.0:
                attrs["factor"] = repr(float(base.factor))
            if base.offset != 0.0:
                attrs["offset"] = repr(float(base.offset))
            unit_el = ET.SubElement(units_el, _q("ssc", "Unit"), name=unit_name)
            ET.SubElement(unit_el, _q("ssc", "BaseUnit"), attrs)
    experiment = ET.SubElement(root, _q("ssd", "DefaultExperiment"), startTime="0.0")
    if stop_time is not None:
        experiment.set("stopTime", repr(float(stop_time)))
    ET.indent(root)
    return root


def write_ssd(system: System, path: str | Path, stop_time: float | None = None) -> Path:
    """Write ``system`` as an SSP 1.0 SystemStructure.ssd (component sources relative to it).

    Parameters
    ----------
    system : System
        The components, connections and parameter values (an inline binding per component).
    path : str or Path
        The file to write (atomically).
    stop_time : float, optional
        The DefaultExperiment's stopTime (s); its startTime is 0.
    """
    path = Path(path)
    sources = {}
    for name, fmu in system.components.items():
        try:
            sources[name] = Path(fmu).resolve().relative_to(path.parent.resolve()).as_posix()
        except ValueError:
            sources[name] = Path(fmu).resolve().as_uri()
    root = _ssd_tree(system, sources, stop_time)
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(path) as tmp:
        ET.ElementTree(root).write(tmp, encoding="UTF-8", xml_declaration=True)
    return path


def ssp_sources(system: System) -> dict[str, str]:
    """Each component's source inside an ``.ssp``: ``resources/<FMU file name>`` (one copy of an
    FMU two components share; ``resources/<component>_<name>`` for another file of the same name)."""
    sources: dict[str, str] = {}
    taken: dict[str, Path] = {}
    for name, fmu in system.components.items():
        real = Path(fmu).resolve()
        member = f"{RESOURCES}/{real.name}"
        if taken.get(member, real) != real:
            member = f"{RESOURCES}/{name}_{real.name}"
        taken[member] = real
        sources[name] = member
    return sources


def write_ssp(system: System, path: str | Path, stop_time: float | None = None) -> Path:
    """Write ``system`` as a self-contained SSP 1.0 archive: SystemStructure.ssd and resources/.

    The archive holds ``SystemStructure.ssd`` (as :func:`write_ssd` writes it, with the
    sources ``resources/<fmu>``), each component's FMU under ``resources/`` and, when the
    system has parameters, ``resources/parameters.ssv``: the same values with qualified names
    (``plant.theta_arm_0``), referenced by a system-level ParameterBinding. libcosim and our
    reader apply the components' inline bindings; fmpy.ssp.simulate_ssp applies no binding
    of the SSD, only its ``parameter_set`` argument, which that file is (docs/cosim.md).

    Parameters
    ----------
    system : System
        Components (existing FMU files), connections, parameter values.
    path : str or Path
        The ``.ssp`` file to write (atomically).
    stop_time : float, optional
        The DefaultExperiment's stopTime (s); its startTime is 0.

    Raises
    ------
    SystemError_
        When a component's FMU is not a readable file.
    """
    path = Path(path)
    missing = [f"component {name}: {fmu}: file not found" for name, fmu in system.components.items()
               if not Path(fmu).is_file()]
    if missing:
        raise SystemError_(f"cannot write {path}: " + "; ".join(missing))
    sources = ssp_sources(system)
    qualified = {f"{comp}.{var}": value for comp, values in system.parameters.items() for var, value in values.items()}
    root = _ssd_tree(system, sources, stop_time, SYSTEM_SSV if qualified else None)
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(path) as tmp, zipfile.ZipFile(tmp, "w", zipfile.ZIP_DEFLATED) as z:
        z.writestr(SSD_NAME, ET.tostring(root, encoding="UTF-8", xml_declaration=True))
        if qualified:
            pset = _parameter_set(None, f"{system.name}_parameters", qualified)
            ET.indent(pset)
            z.writestr(SYSTEM_SSV, ET.tostring(pset, encoding="UTF-8", xml_declaration=True))
        written = set()
        for name, member in sources.items():
            if member not in written:  # an FMU is a zip already: stored, not compressed again
                z.write(system.components[name], member, compress_type=zipfile.ZIP_STORED)
                written.add(member)
    return path


def _binding_sources(ssd_file: Path) -> list[str]:
    """The ``source`` of every ParameterBinding and ParameterMapping of an SSD file."""
    try:
        root = ET.parse(ssd_file).getroot()
    except (ET.ParseError, OSError):
        return []  # reported by fmpy's reader, with its words
    tags = (_q("ssd", "ParameterBinding"), _q("ssd", "ParameterMapping"))
    return [el.get("source") for el in root.iter() if el.tag in tags and el.get("source")]


def _ssd_as_ssp(path: Path, tmp: Path) -> Path:
    """A bare .ssd with the parameter files it references, packed as an .ssp for fmpy's reader."""
    ssp = tmp / "system.ssp"
    with zipfile.ZipFile(ssp, "w") as z:
        z.write(path, SSD_NAME)
        for source in _binding_sources(path):
            why = archive.unsafe_name(source)
            if why is None and not (path.parent / source).is_file():
                why = "file not found"
            if why:
                raise SystemError_(f"{path}: parameter binding source {source!r}: {why}")
            z.write(path.parent / source, source)
    return ssp


def _extract_ssp(path: Path, folder: Path | None) -> Path:
    """The folder an ``.ssp`` is extracted into (the archive rules of :mod:`cosim.master.archive`)."""
    if folder is None:
        holder = tempfile.TemporaryDirectory(prefix="cosim-ssp-")
        _EXTRACTED.append(holder)
        folder = Path(holder.name) / path.stem
    try:
        archive.extract_zip(path, folder)
    except archive.ArchiveError as e:
        raise SystemError_("; ".join(e.problems)) from None
    return folder


class _Doctype(Exception):
    pass


def _doctype_problem(ssd_file: Path) -> str | None:
    """Why the SSD may not be parsed (a DOCTYPE: nothing SSP needs, and the door to entity
    expansion; the rule :mod:`cosim.master.archive` applies to a modelDescription), or None."""
    def refuse(*_args) -> None:
        raise _Doctype

    guard = expat.ParserCreate()
    guard.StartDoctypeDeclHandler = refuse
    guard.EntityDeclHandler = refuse
    try:
        with open(ssd_file, "rb") as f:
            guard.ParseFile(f)
    except _Doctype:
        return f"{ssd_file.name} declares a DOCTYPE (not accepted)"
    except (expat.ExpatError, OSError):
        pass  # reported by fmpy's reader, with its words
    return None


def read_system(path: str | Path, extract_to: str | Path | None = None) -> System:
    """Read an .ssd file or a self-contained .ssp archive holding SystemStructure.ssd.

    An ``.ssd``'s component sources are relative to its folder. An ``.ssp`` (any zip archive)
    is extracted, under the archive rules of :mod:`cosim.master.archive`, into ``extract_to``
    (created if absent; no file there is overwritten) or else into a temporary folder removed
    when the process exits; its components must be files inside the archive. Parameters come from the
    components' bindings (inline or a ``source`` .ssv) and from system-level bindings
    (qualified names ``component.variable``); a value bound twice must agree.

    Raises SystemError_ with one line when the file cannot be read, is not valid SSP, or an
    archive lacks its SSD or a component's FMU.
    """
    from fmpy.ssp.ssd import read_ssd

    path = Path(path)
    if not path.is_file():
        raise SystemError_(f"system description not found: {path}")
    is_archive = zipfile.is_zipfile(path)
    if is_archive:
        base = _extract_ssp(path, Path(extract_to) if extract_to is not None else None)
        if not (base / SSD_NAME).is_file():
            raise SystemError_(f"{path}: no {SSD_NAME} at the top of the archive (an SSP keeps its system there)")
    else:
        base = path.parent
    doctype = _doctype_problem(base / SSD_NAME if is_archive else path)
    if doctype:
        raise SystemError_(f"{path}: {doctype}")
    try:
        if is_archive:
            ssd = read_ssd(str(path))
        else:
            with tempfile.TemporaryDirectory() as tmp:
                ssd = read_ssd(str(_ssd_as_ssp(path, Path(tmp))))
    except SystemError_:
        raise
    except Exception as e:  # noqa: BLE001 - XML and schema errors become one line
        raise SystemError_(f"{path} is not a valid SSP 1.0 system description: {str(e).splitlines()[0]}") from None
    components: dict[str, Path] = {}
    parameters: dict[str, dict[str, float]] = {}

    def bind(comp: str, var: str, text) -> None:
        try:
            value = float(text)
        except (TypeError, ValueError):
            raise SystemError_(f"{path}: parameter {comp}.{var} has the value {text!r}, not a number") from None
        if not math.isfinite(value):
            raise SystemError_(f"{path}: parameter {comp}.{var} = {text!r} is not finite")
        before = parameters.setdefault(comp, {}).setdefault(var, value)
        if before != value:
            raise SystemError_(f"{path}: parameter {comp}.{var} is bound to {before!r} and to {value!r}")

    for el in ssd.system.elements:
        if el.source is None:
            continue
        src = el.source
        if is_archive:
            why = archive.unsafe_name(src)
            if why:
                raise SystemError_(f"{path}: component {el.name}: source {src!r} is not a file in the archive "
                                   f"({why})")
            components[el.name] = base / src
            if not components[el.name].is_file():
                raise SystemError_(f"{path}: component {el.name}: {src} is not in the archive")
        else:
            components[el.name] = Path(src[7:]) if src.startswith("file://") else (base / src)
        for binding in el.parameterBindings:
            for pset in binding.parameterValues:
                for p in pset.parameters:
                    bind(el.name, p.name, p.value)
    for binding in ssd.system.parameterBindings:  # names qualified by the component
        for pset in binding.parameterValues:
            for p in pset.parameters:
                comp, dot, var = (p.name or "").partition(".")
                if not dot or comp not in components:
                    raise SystemError_(f"{path}: the system's parameter {p.name!r} names no component "
                                       f"(need COMPONENT.VARIABLE, components {', '.join(components)})")
                bind(comp, var, p.value)
    conns = tuple(Connection(c.startElement, c.startConnector, c.endElement, c.endConnector)
                  for c in ssd.system.connections)
    return System(components, conns, parameters, ssd.system.name or "system")
