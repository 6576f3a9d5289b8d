"""Build ArmPlant.fmu and TSPDCController.fmu with pythonfmu, then finish their
modelDescription.xml (units, InitialUnknowns) so that they validate as FMI 2.0.

Each FMU bundles the project's runtime modules under its own package name
(``armplant_rt``, ``tspdc_rt``): two pythonfmu FMUs in one process share one
interpreter, and a shared name would let one FMU run the other's copy.
"""

from __future__ import annotations

import json
import math
import re
import sys
import tempfile
import zipfile
from collections.abc import Callable
from dataclasses import asdict
from pathlib import Path
from xml.etree import ElementTree as ET

import numpy as np

import controller_fmu
import controller_lin
import fmu_common
import plant_fmu
from atomicio.files import atomic_path
from controller_fmu.interface import controller_units, gain_name, gain_unit
from cosim.build import BuildError
from cosim.build.metadata import provenance_attributes
from plant_fmu.interface import INTEGRATOR_PARAMETERS, UNIT_DEFINITIONS, plant_units
from plant_fmu.model import STATE_NAMES, STATE_UNITS, ArmParams

PLANT_DIR = Path(plant_fmu.__file__).parent
CONTROLLER_DIR = Path(controller_fmu.__file__).parent
LIN_DIR = Path(controller_lin.__file__).parent
COMMON_DIR = Path(fmu_common.__file__).parent
#: The design bundled in TSPDCController.fmu, under resources/ (controller_fmu.slave.DESIGN_FILE).
CONTROLLER_DESIGN_FILE = "tspdc_design.json"
LINEAR_FMU_NAME = f"{controller_lin.MODEL_NAME}.fmu"
LINEAR_GAIN_FILE = "linctl_gain.json"  # the slave's resources/ file (controller_lin.slave.GAIN_FILE)
#: The runtime modules bundled into each FMU beside its slave script (flat, so distinct basenames).
_SLAVE_RUNTIME = [COMMON_DIR / "slavebase.py", COMMON_DIR / "guards.py", PLANT_DIR / "model.py"]
PLANT_RUNTIME = [*_SLAVE_RUNTIME, PLANT_DIR / "integrator.py", PLANT_DIR / "interface.py"]
TSPDC_RUNTIME = [*_SLAVE_RUNTIME, CONTROLLER_DIR / "pdc.py", CONTROLLER_DIR / "interface.py",
                 CONTROLLER_DIR / "saturation.py"]
LINEAR_RUNTIME = [*_SLAVE_RUNTIME, CONTROLLER_DIR / "interface.py", CONTROLLER_DIR / "saturation.py"]


def stage_runtime(dest: Path, slave: Path, slave_name: str, package: str, modules: list[Path]) -> Path:
    """Copy the slave script and runtime modules into ``dest`` with renamed imports.

    The modules land flat in one package (``plant_fmu/model.py`` becomes ``package/model.py``),
    so two of them with one basename would overwrite each other: that raises BuildError.
    """
    names = [src.name for src in modules]
    clashes = [src for src in modules if names.count(src.name) > 1 or src.name == "__init__.py"]
    if clashes:
        raise BuildError(f"cannot bundle {', '.join(map(str, clashes))} into {package}: the bundle is flat, "
                         "so runtime modules need distinct basenames (and none may be __init__.py)")
    rename = re.compile(r"\b(plant_fmu|controller_fmu|fmu_common)\b")
    pkg = dest / package
    pkg.mkdir(parents=True)
    (pkg / "__init__.py").write_text(f'"""Runtime modules of the {slave_name} FMU (generated)."""\n')
    for src in modules:
        (pkg / src.name).write_text(rename.sub(package, src.read_text()))
    script = dest / f"{slave_name}.py"
    script.write_text(rename.sub(package, slave.read_text()))
    return script


def _forget_modules(*names: str) -> None:
    # pythonfmu imports the staged script by name; a stale copy from an earlier
    # build in this process would otherwise be reused.
    for mod in list(sys.modules):
        if mod.split(".")[0] in names:
            del sys.modules[mod]


def _pythonfmu_build(script: Path, package: Path, extra: list[Path], out: Path) -> Path:
    from pythonfmu.builder import FmuBuilder

    _forget_modules(script.stem, package.name)
    saved_path = list(sys.path)
    try:
        return Path(FmuBuilder.build_FMU(script, dest=out, project_files=[package, *extra],
                                         canGetAndSetFMUstate=True, canSerializeFMUstate=True))
    finally:
        sys.path[:] = saved_path
        _forget_modules(script.stem, package.name)


def finish_model_description(xml: bytes, units: dict[str, str], starts: dict[str, float]) -> bytes:
    """Add UnitDefinitions, a unit on every Real and the InitialUnknowns, and write
    the ``starts`` given with 17 significant digits (pythonfmu writes 16, which does
    not round-trip every double).

    Also stamps the project's version, license, copyright and generationTool (with pythonfmu's,
    which it replaces) on fmiModelDescription.

    Raises BuildError when a Real has no known unit or a variable no description.
    """
    root = ET.fromstring(xml)
    root.attrib.update(provenance_attributes(root.get("generationTool", "")))
    used = set()
    for sv in root.iter("ScalarVariable"):
        name = sv.get("name")
        if not sv.get("description"):
            raise BuildError(f"variable {name} has no description")
        real = sv.find("Real")
        if real is not None:
            if name not in units:
                raise BuildError(f"no unit known for Real variable {name}")
            real.set("unit", units[name])
            if name in starts and real.get("start") is not None:
                real.set("start", repr(float(starts[name])))
            used.add(units[name])
    unit_defs = ET.Element("UnitDefinitions")
    for unit in sorted(used):
        u = ET.SubElement(unit_defs, "Unit", name=unit)
        if UNIT_DEFINITIONS[unit]:
            ET.SubElement(u, "BaseUnit", {k: str(v) for k, v in UNIT_DEFINITIONS[unit].items()})
    children = list(root)
    cs_index = next(i for i, c in enumerate(children) if c.tag == "CoSimulation")
    root.insert(cs_index + 1, unit_defs)

    structure = root.find("ModelStructure")
    outputs = structure.find("Outputs")
    if outputs is not None and structure.find("InitialUnknowns") is None:
        initial = ET.Element("InitialUnknowns")
        for unknown in outputs:
            ET.SubElement(initial, "Unknown", index=unknown.get("index"))
        structure.insert(list(structure).index(outputs) + 1, initial)
    ET.indent(root)
    return ET.tostring(root, encoding="UTF-8", xml_declaration=True)


def write_with_model_description(built: Path, target: Path, edit: Callable[[bytes], bytes]) -> Path:
    """Write the FMU ``built`` to ``target`` with its modelDescription.xml replaced by ``edit(xml)``.

    The new FMU replaces ``target`` in one rename (atomicio): a reader of the folder, or a
    concurrent build, sees the old FMU or the new one, never half of one.
    """
    with zipfile.ZipFile(built) as z:
        entries = {info: z.read(info.filename) for info in z.infolist()}
    with atomic_path(target) as tmp, zipfile.ZipFile(tmp, "w", zipfile.ZIP_DEFLATED) as z:
        for info, data in entries.items():
            if info.filename == "modelDescription.xml":
                data = edit(data)
            z.writestr(info.filename, data)
    return target


def _finish(built: Path, target: Path, units: dict[str, str], starts: dict[str, float]) -> Path:
    """Write the FMU pythonfmu ``built`` to ``target`` with its modelDescription finished."""
    return write_with_model_description(built, target, lambda xml: finish_model_description(xml, units, starts))


def build_plant(out_dir: str | Path) -> Path:
    """Build ``ArmPlant.fmu`` into ``out_dir``; returns its path."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix="armplant_") as tmp:
        script = stage_runtime(Path(tmp), PLANT_DIR / "slave.py", "armplant_slave", "armplant_rt", PLANT_RUNTIME)
        built = _pythonfmu_build(script, Path(tmp) / "armplant_rt", [], Path(tmp) / "ArmPlant.fmu")
        defaults = asdict(ArmParams())
        defaults.update({name: info[1] for name, info in INTEGRATOR_PARAMETERS.items()})
        return _finish(built, out / "ArmPlant.fmu", plant_units(), defaults)


def build_controller(design: dict, out_dir: str | Path) -> Path:
    """Build ``TSPDCController.fmu`` for a design (its JSON dict) into ``out_dir``."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix="tspdc_") as tmp:
        script = stage_runtime(Path(tmp), CONTROLLER_DIR / "slave.py", "tspdc_slave", "tspdc_rt", TSPDC_RUNTIME)
        design_file = Path(tmp) / CONTROLLER_DESIGN_FILE
        design_file.write_text(json.dumps(design, indent=1))
        built = _pythonfmu_build(script, Path(tmp) / "tspdc_rt", [design_file], Path(tmp) / "TSPDCController.fmu")
        starts = dict(design["params"])
        for j, row in enumerate(design["gains"], start=1):
            starts.update({gain_name(j, i): k for i, k in enumerate(row, start=1)})
        for k, premise in enumerate(design["premises"], start=1):
            starts[f"z_min[{k}]"], starts[f"z_max[{k}]"] = premise["z_min"], premise["z_max"]
        units = controller_units(design["structure"], len(design["gains"]))
        return _finish(built, out / "TSPDCController.fmu", units, starts)


def runtime_sources(fmu: str | Path) -> dict[str, str]:
    """Python sources bundled in an FMU's resources, excluding pythonfmu itself."""
    with zipfile.ZipFile(fmu) as z:
        return {n: z.read(n).decode() for n in z.namelist()
                if n.startswith("resources/") and n.endswith(".py") and "/pythonfmu/" not in n}


def linear_units() -> dict[str, str]:
    """Unit of every Real variable of LinearController."""
    units = dict(zip(STATE_NAMES, STATE_UNITS))
    units.update({"theta_ref": "rad", "tau_in": "N.m", "tau_max": "N.m"})
    units.update({gain_name(1, i): gain_unit(i) for i in range(1, 7)})
    return units


def build_linear_controller(K, out_dir: str | Path, info: dict | None = None) -> Path:
    """Build ``LinearController.fmu`` with default gain row ``K`` (6 values, N·m/rad and
    N·m·s/rad) into ``out_dir``; ``info`` (e.g. the LQR weights) is stored beside the gain
    in ``resources/linctl_gain.json``. Returns the FMU's path."""
    gains = [float(v) for v in np.asarray(K, dtype=float).ravel()]
    if len(gains) != 6 or not all(math.isfinite(v) for v in gains):
        raise ValueError(f"K must be 6 finite gains, got {K!r}")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix="linctl_") as tmp:
        script = stage_runtime(Path(tmp), LIN_DIR / "slave.py", "linctl_slave", "linctl_rt", LINEAR_RUNTIME)
        gain_file = Path(tmp) / LINEAR_GAIN_FILE
        gain_file.write_text(json.dumps({"format": "linctl-gain/1", "K": gains, **(info or {})}, indent=1))
        built = _pythonfmu_build(script, Path(tmp) / "linctl_rt", [gain_file], Path(tmp) / LINEAR_FMU_NAME)
        starts = {gain_name(1, i): k for i, k in enumerate(gains, start=1)}
        return _finish(built, out / LINEAR_FMU_NAME, linear_units(), starts)


def bundled_design(fmu: str | Path) -> dict | None:
    """The design (JSON dict) bundled in one of our TSPDCController FMUs, or None for another FMU."""
    try:
        with zipfile.ZipFile(fmu) as z:
            return json.loads(z.read(f"resources/{CONTROLLER_DESIGN_FILE}"))
    except (OSError, KeyError, zipfile.BadZipFile, json.JSONDecodeError):
        return None
