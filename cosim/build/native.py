"""Build native C FMI 2.0 co-simulation FMUs (``native/``), ArmPlantC.fmu among them.

All C code lives in ``native/``: the FMI 2.0 plumbing once, for every model, in
``native/fmi2/`` (``fmi2_model.h``: the hooks a model implements; ``fmi2_layer.c``: every
``fmi2XXX`` function), the arm's physics once (``native/arm/arm_physics.h``: the laws of
plant_fmu/model.py, included by the plant and the controller), and one folder per model holding
only its model file ``model.c`` (``native/armplant/model.c``: the arm plant).
``native/CMakeLists.txt`` builds any of them.

A C model is described by a :class:`CModel`: its model identifier, its folder, and a twin FMU
whose modelDescription.xml defines the variables. Its interface is not written twice: the
variable table of the C code (``model_vars.h``: value references, names, types, causalities,
variabilities, start values, units) and its modelDescription.xml are generated from the
twin's, so that the two FMUs have the same variables by construction. ArmPlantC's twin is the
Python plant ArmPlant.fmu; TSPDCControllerC's (``native/tspdc/model.c``) is the Python
controller TSPDCController.fmu built from the same design.

The C code is compiled with CMake and the system C compiler in a temporary folder, from
exactly the files the FMU then carries in ``sources/``, against the FMI 2.0 headers that fmpy
ships (``fmpy/c-code``).
"""

from __future__ import annotations

import hashlib
import os
import re
import shutil
import subprocess
import tempfile
import uuid
import zipfile
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from xml.etree import ElementTree as ET

import native
from atomicio.files import atomic_path
from cosim.build import BuildError
from cosim.build.metadata import generation_tool as project_tool
from cosim.build.metadata import provenance_attributes
from cosim.build.pythonfmus import build_plant

#: All C code: CMakeLists.txt, the shared layer fmi2/, one folder per model.
NATIVE_DIR = Path(native.__file__).resolve().parent  # package data: found in a checkout and a wheel alike
#: The shared FMI 2.0 layer, relative to NATIVE_DIR (and to an FMU's ``sources/``).
LAYER_FILES = ("fmi2/fmi2_model.h", "fmi2/fmi2_layer.c")
LAYER_SOURCE = "fmi2/fmi2_layer.c"
#: The arm's physics written once in C (the laws of plant_fmu/model.py), relative to NATIVE_DIR
#: and to ``sources/``: included by the arm plant's and the controller's model files.
ARM_FILES = ("arm/arm_physics.h",)
#: The one file of a model, in its folder.
MODEL_FILE = "model.c"
#: The generated variable table, included by fmi2_model.h.
HEADER_NAME = "model_vars.h"
MODEL_IDENTIFIER = "ArmPlantC"
#: The arm plant's folder (model.c) in NATIVE_DIR.
PLANT_FOLDER = "armplant"
#: The T–S PDC controller's model identifier and folder (model.c) in NATIVE_DIR.
CONTROLLER_IDENTIFIER = "TSPDCControllerC"
CONTROLLER_FOLDER = "tspdc"
#: Seconds allowed for each cmake call.
TIMEOUT_S = 300

_TYPE_CODES = {"Real": "R", "Integer": "I", "Boolean": "B", "String": "S", "Enumeration": "E"}
_CAUSALITY_CODES = {"input": "i", "output": "o", "parameter": "p", "calculatedParameter": "c",
                    "local": "l", "independent": "n"}
_VARIABILITY_CODES = {"constant": "c", "fixed": "f", "tunable": "t", "discrete": "d", "continuous": "n"}
_C_IDENTIFIER = re.compile(r"[A-Za-z_][A-Za-z0-9_]*\Z")
#: An FMI structured name with indices, e.g. ``K[1,2]`` (variableNamingConvention="structured").
_STRUCTURED_NAME = re.compile(r"[A-Za-z_][A-Za-z0-9_]*\[[0-9]+(,[0-9]+)*\]\Z")
#: The value of an extra #define of model_vars.h: a number or an identifier.
_DEFINE_VALUE = re.compile(r"[A-Za-z0-9_.+-]+\Z")
_FOLDER_NAME = re.compile(r"[A-Za-z0-9_][A-Za-z0-9_.-]*\Z")
#: The log categories of fmi2_layer.c (CATEGORIES there), declared in every modelDescription.
_LOG_CATEGORIES = (("logStatusWarning", "Log messages with fmi2Warning status."),
                   ("logStatusDiscard", "Log messages with fmi2Discard status."),
                   ("logStatusError", "Log messages with fmi2Error status."),
                   ("logStatusFatal", "Log messages with fmi2Fatal status."),
                   ("logAll", "Log all messages."))


@dataclass(frozen=True)
class CModel:
    """A native C model: what ``build_c_fmu`` needs besides the shared layer.

    Attributes
    ----------
    identifier : str
        FMI model identifier and model name, e.g. ``"ArmPlantC"``; names the binary.
    model_dir : pathlib.Path
        Folder holding the model file ``model.c`` (the hooks of ``fmi2/fmi2_model.h``);
        its name is the model's folder in ``sources/``.
    twin : pathlib.Path
        An FMU, or a bare modelDescription.xml, whose ModelVariables, UnitDefinitions,
        DefaultExperiment and ModelStructure the C FMU takes over.
    label : str
        How build messages name the model ("compiling <label> failed: …"); default the identifier.
    defines : tuple of (str, str)
        Extra ``#define NAME VALUE`` lines of ``model_vars.h``: what the model file needs to know
        of its structure at compile time (TSPDCControllerC: its numbers of premises and rules).
    shared : tuple of str
        Further files of the native folder the model file includes, relative to it and to
        ``sources/`` (ArmPlantC, TSPDCControllerC: ``ARM_FILES``); carried in ``sources/``.
    """

    identifier: str
    model_dir: Path
    twin: Path
    label: str = ""
    defines: tuple[tuple[str, str], ...] = ()
    shared: tuple[str, ...] = ()


def fmi_include_dir() -> Path:
    """The folder with the FMI 2.0 headers (``fmi2Functions.h`` …) that fmpy ships.

    Returns
    -------
    pathlib.Path
        ``<site-packages>/fmpy/c-code``.

    Raises
    ------
    BuildError
        If fmpy is not installed or ships no ``fmi2Functions.h``.
    """
    try:
        import fmpy
    except ImportError:
        raise BuildError("fmpy is not installed: it provides the FMI 2.0 C headers") from None
    path = Path(fmpy.__file__).parent / "c-code"
    if not (path / "fmi2Functions.h").is_file():
        raise BuildError(f"no fmi2Functions.h in {path}")
    return path


def _variables(md_xml: bytes) -> list[dict]:
    """The ScalarVariables of a modelDescription as dicts (name, vr, type, causality, variability, start, unit)."""
    out = []
    for sv in ET.fromstring(md_xml).iter("ScalarVariable"):
        typ = next(iter(sv))
        out.append({"name": sv.get("name"), "vr": int(sv.get("valueReference")), "type": typ.tag,
                    "causality": sv.get("causality", "local"), "variability": sv.get("variability", "continuous"),
                    "start": typ.get("start"), "unit": typ.get("unit")})
    return out


def c_name(name: str) -> str:
    """The C identifier of an FMI variable name in the macros of ``model_vars.h``.

    A plain name is itself; a structured one has its brackets and commas turned into
    underscores: ``K[1,2]`` -> ``K_1_2``, ``w[3]`` -> ``w_3``, ``z_min[1]`` -> ``z_min_1``.

    Raises
    ------
    BuildError
        If the name does not become a C identifier that way.
    """
    mapped = name.replace("[", "_").replace(",", "_").replace("]", "")
    if not _C_IDENTIFIER.match(mapped) or (mapped != name and not _STRUCTURED_NAME.match(name)):
        raise BuildError(f"variable name {name!r} has no C macro name (a C identifier, or one with [i,j] indices)")
    return mapped


def _c_literal(var: dict) -> str:
    """The start value of a variable as a C literal that parses to the same number."""
    if var["type"] == "Integer":
        return str(int(var["start"]))
    if var["type"] == "Boolean":
        return "1" if var["start"] in ("true", "1") else "0"
    value = float(var["start"])
    if value != value or value in (float("inf"), float("-inf")):
        raise BuildError(f"start value of {var['name']} is not finite: {var['start']}")
    return repr(value)  # shortest round-trip form; C reads it to the same double


def generate_header(md_xml: bytes, guid: str, model_identifier: str = MODEL_IDENTIFIER,
                    defines: tuple[tuple[str, str], ...] = ()) -> str:
    """The C variable table ``model_vars.h`` of a model, from its twin's modelDescription.

    Parameters
    ----------
    md_xml : bytes
        modelDescription.xml of the twin FMU (ArmPlant.fmu for ArmPlantC).
    guid : str
        GUID the binary checks in ``fmi2Instantiate``.
    model_identifier : str
        The C FMU's model identifier (``MODEL_IDENTIFIER``, the prefix of its log messages).
    defines : tuple of (str, str)
        Extra ``#define NAME VALUE`` lines for the model file (:attr:`CModel.defines`).

    Returns
    -------
    str
        C header text: ``MODEL_IDENTIFIER``, ``MODEL_GUID``, ``MODEL_N_VARS``, the extra
        defines, ``VR_<name>``, ``START_<name>`` and ``UNIT_<name>`` macros (``<name>`` is
        :func:`c_name` of the variable's name), and the table ``MODEL_VARS`` of FMI names
        indexed by value reference with the lists ``MODEL_REAL_INPUTS`` / ``MODEL_REAL_OUTPUTS``
        (``MODEL_N_REAL_INPUTS`` / ``MODEL_N_REAL_OUTPUTS`` of them, ascending), defined only
        where ``MODEL_VARS_DEFINE`` is, i.e. in fmi2_layer.c.

    Raises
    ------
    BuildError
        If a name has no C macro name or two share one, a type, causality or unit is not
        supported (a Boolean may only be an output or a local), an extra define is not
        ``IDENTIFIER`` = number or identifier, or the value references are not 0 … n−1 (the
        table is indexed by them).
    """
    if not _C_IDENTIFIER.match(model_identifier):
        raise BuildError(f"model identifier {model_identifier!r} is not a C identifier")
    twin = ET.fromstring(md_xml).get("modelName", "the twin FMU")
    variables = sorted(_variables(md_xml), key=lambda v: v["vr"])
    if not variables or [v["vr"] for v in variables] != list(range(len(variables))):
        raise BuildError(f"value references of {twin} are not 0..n-1; the C variable table needs them dense")
    lines = [
        f"/* Generated by cosim/build/native.py from the modelDescription.xml of {twin}: do not edit.",
        " * Included by fmi2/fmi2_model.h, which defines ModelVariable. */",
        "#ifndef MODEL_VARS_H",
        "#define MODEL_VARS_H",
        "",
        f'#define MODEL_IDENTIFIER "{model_identifier}"',
        f'#define MODEL_GUID "{guid}"',
        f"#define MODEL_N_VARS {len(variables)}",
        "",
    ]
    if defines:
        lines.append("/* the model's structure (CModel.defines) */")
        for key, value in defines:
            if not _C_IDENTIFIER.match(key) or not _DEFINE_VALUE.match(str(value)):
                raise BuildError(f"define {key}={value!r} cannot be a C macro")
            lines.append(f"#define {key} {value}")
        lines.append("")
    table, seen = [], {}
    for v in variables:
        name = v["name"]
        cname = c_name(name)
        if cname in seen:
            raise BuildError(f"variables {seen[cname]} and {name} have the same C macro name {cname}")
        seen[cname] = name
        if v["type"] not in ("Real", "Integer", "Boolean"):
            raise BuildError(f"variable {name}: type {v['type']} is not supported by the C layer")
        if v["type"] == "Boolean" and v["causality"] in ("input", "parameter"):
            raise BuildError(f"variable {name}: a Boolean {v['causality']} is not supported by the C layer "
                             "(Boolean outputs only)")
        if v["causality"] not in _CAUSALITY_CODES or v["variability"] not in _VARIABILITY_CODES:
            raise BuildError(f"variable {name}: causality {v['causality']} / variability {v['variability']} "
                             "is not FMI 2.0")
        lines.append(f"#define VR_{cname} {v['vr']}u")
        if v["start"] is not None:
            lines.append(f"#define START_{cname} {_c_literal(v)}")
        if v["unit"] is not None:
            if not re.fullmatch(r"[^\"\\\n]*", v["unit"]):
                raise BuildError(f"variable {name}: unit {v['unit']!r} cannot be a C string literal")
            lines.append(f'#define UNIT_{cname} "{v["unit"]}"')
        codes = (_TYPE_CODES[v["type"]], _CAUSALITY_CODES[v["causality"]], _VARIABILITY_CODES[v["variability"]])
        table.append(f'    {{"{name}", \'{codes[0]}\', \'{codes[1]}\', \'{codes[2]}\'}},')
    # The Real inputs and outputs, ascending: doStep checks them without a scan of every variable.
    # Each array has one unused last entry, so that none is empty (C has no zero-length arrays).
    lists = []
    for what, causality in (("INPUTS", "input"), ("OUTPUTS", "output")):
        vrs = [v["vr"] for v in variables if v["type"] == "Real" and v["causality"] == causality]
        lists += [f"#define MODEL_N_REAL_{what} {len(vrs)}",
                  f"static const fmi2ValueReference MODEL_REAL_{what}[MODEL_N_REAL_{what} + 1] = "
                  f"{{{', '.join(f'{vr}u' for vr in vrs + [0])}}};"]
    lines += [
        "",
        "#ifdef MODEL_VARS_DEFINE",
        "/* name, type, causality, variability: codes in fmi2/fmi2_model.h */",
        "const ModelVariable MODEL_VARS[MODEL_N_VARS] = {",
        *table,
        "};",
        "/* the Real inputs and outputs by value reference, ascending (and one unused last entry) */",
        *lists,
        "#endif",
        "",
        "#endif",
        "",
    ]
    return "\n".join(lines)


def _set_log_categories(root: ET.Element) -> None:
    """Declare the layer's log categories, in their place in the FMI 2.0 element order."""
    cats = root.find("LogCategories")
    if cats is None:
        cats = ET.Element("LogCategories")
        later = ("DefaultExperiment", "VendorAnnotations", "ModelVariables", "ModelStructure")
        index = next((i for i, child in enumerate(root) if child.tag in later), len(root))
        root.insert(index, cats)
    for child in list(cats):
        cats.remove(child)
    for name, description in _LOG_CATEGORIES:
        ET.SubElement(cats, "Category", name=name, description=description)


def c_model_description(md_xml: bytes, guid: str, generation_tool: str, *,
                        model_identifier: str = MODEL_IDENTIFIER,
                        source_files: tuple[str, ...] = (LAYER_SOURCE, f"{PLANT_FOLDER}/{MODEL_FILE}")) -> bytes:
    """The modelDescription.xml of a C FMU, made from its twin's.

    Parameters
    ----------
    md_xml : bytes
        modelDescription.xml of the twin FMU (for ArmPlantC: ArmPlant's, units and
        InitialUnknowns already added).
    guid : str
        The new GUID.
    generation_tool : str
        Value of ``generationTool``.
    model_identifier : str
        Model name and identifier of the C FMU.
    source_files : tuple of str
        The C files to compile, relative to ``sources/`` (FMI 2.0 ``SourceFiles``).

    Returns
    -------
    bytes
        The same ModelVariables, UnitDefinitions, DefaultExperiment and ModelStructure; model
        name and identifier ``model_identifier``, ``needsExecutionTool="false"``, FMU state
        get/set and serialization declared, the layer's log categories, ``source_files`` listed.

    Raises
    ------
    BuildError
        If the twin's modelDescription has no CoSimulation element.
    """
    root = ET.fromstring(md_xml)
    root.set("modelName", model_identifier)
    root.set("guid", guid)
    root.attrib.update({**provenance_attributes(), "generationTool": generation_tool})  # this build's, not the twin's
    root.set("generationDateAndTime", datetime.now(UTC).strftime("%Y-%m-%dT%H:%M:%SZ"))
    description = root.get("description")
    root.set("description", f"{description} (native C implementation)" if description else "native C implementation")
    cs = root.find("CoSimulation")
    if cs is None:
        raise BuildError(f"the modelDescription of {model_identifier}'s twin has no CoSimulation element")
    for key in list(cs.attrib):
        del cs.attrib[key]
    cs.attrib.update({
        "modelIdentifier": model_identifier,
        "needsExecutionTool": "false",
        "canHandleVariableCommunicationStepSize": "true",
        "canInterpolateInputs": "false",
        "maxOutputDerivativeOrder": "0",
        "canRunAsynchronuously": "false",
        "canBeInstantiatedOnlyOncePerProcess": "false",
        "canNotUseMemoryManagementFunctions": "true",
        "canGetAndSetFMUstate": "true",
        "canSerializeFMUstate": "true",
        "providesDirectionalDerivative": "false",
    })
    for child in list(cs):
        cs.remove(child)
    sources = ET.SubElement(cs, "SourceFiles")
    for name in source_files:
        ET.SubElement(sources, "File", name=name)
    _set_log_categories(root)
    ET.indent(root)
    return ET.tostring(root, encoding="UTF-8", xml_declaration=True)


def _first_error(output: str, staged: Path) -> str:
    """The most useful single line of a failed cmake or compiler run."""
    lines = [ln.rstrip() for ln in output.splitlines()]
    for i, line in enumerate(lines):
        if line.startswith("CMake Error"):
            detail = next((ln.strip() for ln in lines[i + 1:] if ln.strip()), "")
            return f"{line.strip()} {detail}".strip()
        if re.search(r"(\berror\b\s*:|undefined reference|fatal error)", line, re.IGNORECASE):
            # the temporary folder says nothing: name files as in sources/ ("armplant/model.c:12:3"),
            # others by their folder and name
            line = line.strip().replace(str(staged) + "/", "")
            return re.sub(r"\S*/([^/\s]+/[^/\s]+\.[ch]:)", r"\1", line)
    tail = [ln.strip() for ln in lines if ln.strip()]
    return tail[-1] if tail else "no output"


def _run(cmd: list[str], what: str, staged: Path, cwd: Path) -> str:
    """Run one build command; its combined output, or BuildError with the first error line."""
    try:
        done = subprocess.run(cmd, cwd=cwd, capture_output=True, text=True, timeout=TIMEOUT_S, check=False,
                              env={**os.environ, "LC_ALL": "C"})  # plain ASCII quotes in messages
    except FileNotFoundError:
        raise BuildError(f"{what}: {cmd[0]} not found") from None
    except subprocess.TimeoutExpired:
        raise BuildError(f"{what}: no result after {TIMEOUT_S} s") from None
    output = done.stdout + done.stderr
    if done.returncode != 0:
        raise BuildError(f"{what} failed: {_first_error(output, staged)}")
    return output


def _find_compiler() -> str:
    """The C compiler CMake will pick (CC, cc, gcc or clang), or BuildError if there is none."""
    candidates = [os.environ["CC"]] if os.environ.get("CC") else ["cc", "gcc", "clang"]
    for name in candidates:
        found = shutil.which(name.split()[0])
        if found:
            return found
    raise BuildError(f"no C compiler found on PATH (looked for {', '.join(candidates)}); "
                     "install gcc (Debian: apt-get install gcc) or set CC")


def _toolchain(identifier: str) -> tuple[str, Path]:
    """cmake and the FMI headers, after checking that a C compiler is there: BuildError if one is missing."""
    cmake = shutil.which("cmake")
    if cmake is None:
        raise BuildError(f"cmake not found on PATH; install CMake >= 3.16 to build {identifier}.fmu "
                         "(Debian: apt-get install cmake; or pip install cmake)")
    _find_compiler()
    return cmake, fmi_include_dir()


def _read_model_description(path: Path) -> bytes:
    """modelDescription.xml of an FMU archive, or the file itself if it is not an archive."""
    if not path.is_file():
        raise BuildError(f"no twin FMU or modelDescription.xml at {path}")
    if zipfile.is_zipfile(path):
        with zipfile.ZipFile(path) as z:
            return z.read("modelDescription.xml")
    return path.read_bytes()


def _source_files(model: CModel, native_dir: Path) -> dict[str, bytes]:
    """What ``sources/`` holds besides the generated header: path there -> content."""
    folder = model.model_dir.name
    taken = {name.split("/")[0] for name in (*LAYER_FILES, *model.shared)}
    if not _FOLDER_NAME.match(folder) or folder in taken:
        raise BuildError(f"model folder name {folder!r} cannot be a folder of sources/ "
                         f"(taken by shared files: {', '.join(sorted(f'{t}/' for t in taken))})")
    paths = {"CMakeLists.txt": native_dir / "CMakeLists.txt",
             **{name: native_dir / name for name in (*LAYER_FILES, *model.shared)},
             f"{folder}/{MODEL_FILE}": model.model_dir / MODEL_FILE}
    missing = [str(p) for p in paths.values() if not p.is_file()]
    if missing:
        raise BuildError(f"missing C sources: {', '.join(missing)}")
    return {name: path.read_bytes() for name, path in paths.items()}


def _guid(identifier: str, files: dict[str, bytes], header: str) -> str:
    """A GUID that is a digest of everything that makes the binary."""
    h = hashlib.sha256(identifier.encode() + b"\0" + header.encode())
    for name in sorted(files):
        h.update(b"\0" + name.encode() + b"\0" + str(len(files[name])).encode() + b"\0" + files[name])
    return "{" + str(uuid.uuid5(uuid.NAMESPACE_URL, f"ts-pdc-cosim/{identifier}/{h.hexdigest()}")) + "}"


def build_c_fmu(model: CModel, out_dir: str | Path, *, native_dir: str | Path | None = None) -> Path:
    """Compile a C model with the shared FMI 2.0 layer and package ``<identifier>.fmu``.

    Parameters
    ----------
    model : CModel
        Identifier, model folder (``model.c``) and twin of the model.
    out_dir : str or pathlib.Path
        Folder for the FMU (created if needed).
    native_dir : str or pathlib.Path, optional
        Folder with ``CMakeLists.txt`` and the layer ``fmi2/``; default the repository's ``native/``.

    Returns
    -------
    pathlib.Path
        ``out_dir/<identifier>.fmu`` holding modelDescription.xml,
        ``binaries/<platform>/<identifier><ext>`` and ``sources/``: CMakeLists.txt, the layer
        ``fmi2/``, the ``shared`` files, ``<model folder>/model.c`` and the generated
        ``model_vars.h``, everything the binary is built from. The FMU is written beside its
        target and renamed over it when complete (atomicio).

    Raises
    ------
    BuildError
        One line: cmake or a C compiler missing, sources missing, or configuring or compiling
        failed (with the compiler's first error line).
    """
    import fmpy

    native = Path(native_dir) if native_dir is not None else NATIVE_DIR
    ident, label = model.identifier, model.label or model.identifier
    if not _C_IDENTIFIER.match(ident):
        raise BuildError(f"model identifier {ident!r} is not a C identifier")
    files = _source_files(model, native)
    cmake, include = _toolchain(ident)
    md_twin = _read_model_description(Path(model.twin))
    guid = _guid(ident, files, generate_header(md_twin, "", ident, model.defines))
    files[HEADER_NAME] = generate_header(md_twin, guid, ident, model.defines).encode()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix=f"{ident.lower()}_") as tmp_name:
        tmp = Path(tmp_name)
        staged = tmp / "sources"  # built from exactly what the FMU carries
        for name, content in files.items():
            (staged / name).parent.mkdir(parents=True, exist_ok=True)
            (staged / name).write_bytes(content)
        build = tmp / "build"
        configured = _run([cmake, "-S", str(staged), "-B", str(build), f"-DFMI_INCLUDE_DIR={include}",
                           f"-DMODEL_IDENTIFIER={ident}", f"-DMODEL_DIR={model.model_dir.name}",
                           "-DCMAKE_BUILD_TYPE="], f"configuring {label} (cmake)", staged, tmp)
        _run([cmake, "--build", str(build)], f"compiling {label}", staged, tmp)
        library = build / f"{ident}{fmpy.sharedLibraryExtension}"
        if not library.is_file():
            raise BuildError(f"the build made no {library.name}")
        compiler = re.search(r"The C compiler identification is (.+)", configured)
        tool = project_tool(f"cosim/build/native.py, CMake, {compiler.group(1).strip() if compiler else 'C compiler'}")
        md = c_model_description(md_twin, guid, tool, model_identifier=ident,
                                 source_files=(LAYER_SOURCE, f"{model.model_dir.name}/{MODEL_FILE}"))
        fmu = out / f"{ident}.fmu"
        with atomic_path(fmu) as partial, zipfile.ZipFile(partial, "w", zipfile.ZIP_DEFLATED) as z:
            z.writestr("modelDescription.xml", md)
            z.write(library, f"binaries/{fmpy.platform}/{library.name}")
            for name in sorted(files):
                z.writestr(f"sources/{name}", files[name])
    return fmu


def build_c_plant(out_dir: str | Path, *, python_fmu: str | Path | None = None,
                  source_dir: str | Path | None = None) -> Path:
    """Compile the C plant and package ``ArmPlantC.fmu`` into ``out_dir``.

    Parameters
    ----------
    out_dir : str or pathlib.Path
        Folder for the FMU (created if needed).
    python_fmu : str or pathlib.Path, optional
        An ArmPlant.fmu whose modelDescription.xml defines the interface. By default
        ArmPlant.fmu is built afresh (``cosim.build.pythonfmus.build_plant``) in a temporary folder.
    source_dir : str or pathlib.Path, optional
        Folder laid out as ``native/`` (CMakeLists.txt, ``fmi2/``, ``arm/``, ``armplant/model.c``);
        default the repository's ``native/``.

    Returns
    -------
    pathlib.Path
        ``out_dir/ArmPlantC.fmu`` (see ``build_c_fmu``).

    Raises
    ------
    BuildError
        One line: cmake or a C compiler missing, or configuring or compiling failed
        (with the compiler's first error line).
    """
    native = Path(source_dir) if source_dir is not None else NATIVE_DIR

    def plant(twin: Path) -> CModel:
        return CModel(MODEL_IDENTIFIER, native / PLANT_FOLDER, twin, label="the C plant", shared=ARM_FILES)

    if python_fmu is not None:
        return build_c_fmu(plant(Path(python_fmu)), out_dir, native_dir=native)
    _source_files(plant(Path()), native)  # a missing file or tool fails before ArmPlant.fmu is built
    _toolchain(MODEL_IDENTIFIER)
    with tempfile.TemporaryDirectory(prefix="armplant_twin_") as tmp:
        return build_c_fmu(plant(build_plant(Path(tmp))), out_dir, native_dir=native)


def controller_defines(structure: str) -> tuple[tuple[str, str], ...]:
    """What ``native/tspdc/model.c`` is told of a T–S structure in ``model_vars.h``.

    Parameters
    ----------
    structure : str
        ``"paper16"`` (4 premises, 16 rules) or ``"reduced4"`` (2 premises, 4 rules).

    Returns
    -------
    tuple of (str, str)
        ``TSPDC_STRUCTURE_<NAME>`` = 1, ``TSPDC_N_PREMISES`` and ``TSPDC_N_RULES``.
    """
    from controller_fmu.pdc import STRUCTURES

    n = len(STRUCTURES[structure])
    return ((f"TSPDC_STRUCTURE_{structure.upper()}", "1"), ("TSPDC_N_PREMISES", str(n)),
            ("TSPDC_N_RULES", str(2 ** n)))


def _checked_design(design: dict | str | Path) -> dict:
    """The design JSON dict, if TSPDCController can run it (controller_fmu.slave.read_design); else BuildError."""
    import json

    from controller_fmu.slave import read_design

    if isinstance(design, (str, Path)):
        try:
            design = json.loads(Path(design).read_text())
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
            raise BuildError(f"cannot read the design {design}: {getattr(e, 'strerror', None) or e}") from None
    try:
        read_design(design)
    except (KeyError, TypeError, ValueError) as e:
        reason = f"no {e.args[0]!r} entry" if isinstance(e, KeyError) and e.args else str(e)
        raise BuildError(f"the design cannot make {CONTROLLER_IDENTIFIER}.fmu: {reason}") from None
    return design


def build_c_controller(design: dict | str | Path, out_dir: str | Path, *, python_fmu: str | Path | None = None,
                       source_dir: str | Path | None = None) -> Path:
    """Compile the C T–S PDC controller for a design and package ``TSPDCControllerC.fmu``.

    Parameters
    ----------
    design : dict or str or pathlib.Path
        The design as its JSON dict (``control_design.design.design_to_dict``) or a design file.
        Only its shape is checked here, as TSPDCController reads it (structure, premise bounds,
        an r × 6 gain matrix, the plant parameters); ``load_design`` re-verifies a file's gains.
    out_dir : str or pathlib.Path
        Folder for the FMU (created if needed).
    python_fmu : str or pathlib.Path, optional
        A TSPDCController.fmu built from this design, whose modelDescription.xml defines the
        interface. By default it is built afresh (``cosim.build.pythonfmus.build_controller``)
        in a temporary folder.
    source_dir : str or pathlib.Path, optional
        Folder laid out as ``native/`` (CMakeLists.txt, ``fmi2/``, ``arm/``, ``tspdc/model.c``);
        default the repository's ``native/``.

    Returns
    -------
    pathlib.Path
        ``out_dir/TSPDCControllerC.fmu`` (see ``build_c_fmu``): the variables, units, starts and
        timing of TSPDCController.fmu, the gains and bounds of the design as start values.

    Raises
    ------
    BuildError
        One line: a design of the wrong shape, a ``python_fmu`` of another design, cmake or a C
        compiler missing, or configuring or compiling failed (with the compiler's first error line).
    """
    from cosim.build.pythonfmus import build_controller, bundled_design

    data = _checked_design(design)
    native = Path(source_dir) if source_dir is not None else NATIVE_DIR

    def controller(twin: Path) -> CModel:
        return CModel(CONTROLLER_IDENTIFIER, native / CONTROLLER_FOLDER, twin, label="the C controller",
                      defines=controller_defines(data["structure"]), shared=ARM_FILES)

    if python_fmu is not None:
        bundled = bundled_design(python_fmu) if Path(python_fmu).is_file() else None
        keys = ("structure", "premises", "gains", "params")
        if bundled is None or any(bundled.get(k) != data.get(k) for k in keys):
            raise BuildError(f"{python_fmu} is not a TSPDCController.fmu of this design")
        return build_c_fmu(controller(Path(python_fmu)), out_dir, native_dir=native)
    _source_files(controller(Path()), native)  # a missing file or tool fails before the twin is built
    _toolchain(CONTROLLER_IDENTIFIER)
    with tempfile.TemporaryDirectory(prefix="tspdc_twin_") as tmp:
        return build_c_fmu(controller(build_controller(data, Path(tmp))), out_dir, native_dir=native)
