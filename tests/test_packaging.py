"""Packaging: the wheel and the sdist carry what the commands and the tests need; the FMUs say where
they come from; the command line names itself as invoked and tells its version.

The wheel and the sdist are built (``python -m build``) from a copy of this source tree; the wheel
is installed with its dependencies into a fresh virtual environment, whose console script then
builds, runs and checks the FMUs from an unrelated folder; the unpacked sdist's tests are collected.
Those tests take about a minute (the dependencies' install is most of it, from pip's cache). Set
``TS_PDC_SKIP_PACKAGING=1`` to skip them locally; under CI (``CI=true``) they always run.
Run with ``-s`` to see the measured times.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import sys
import tarfile
import time
import tomllib
import zipfile
from importlib import metadata
from pathlib import Path
from xml.etree import ElementTree as ET

import pytest
from fmpy.validation import validate_fmu

from cosim.build import metadata as project_metadata
from cosim.cli.main import invoked_name

#: The flags of ``cosim build`` the installed wheel is exercised with: each one's FMUs are built,
#: checked and (when a plant) run.
BUILD_FLAGS = ["--c-plant", "--c-controller", "--closed-loop"]
#: Set (to anything non-empty) to skip the slow tests below outside CI.
SKIP_ENV = "TS_PDC_SKIP_PACKAGING"
ROOT = Path(__file__).resolve().parents[1]
PYPROJECT = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
VERSION = PYPROJECT["version"]
#: The C sources that `build --c-plant` and its kin compile (package data of ``native``).
C_SOURCES = ("CMakeLists.txt", "fmi2/*.c", "fmi2/*.h", "*/*.h", "*/model.c")
#: Folders (relative to ROOT) that the sdist carries whole.
SDIST_TREES = ("docs", "tests", "bench", "native", ".ci")
#: What is never copied into the source tree that is packaged: at the top, VCS, venvs and build
#: results (``cosim/build/`` is a package); anywhere, caches and built files.
_TOP_JUNK = {".git", ".venv", "venv", "build", "dist", "results"}
_ANY_JUNK = shutil.ignore_patterns("__pycache__", "*.egg-info", ".pytest_cache", ".ruff_cache", ".hypothesis",
                                   "*.fmu", "*.so", "*.py[cod]", ".lock")


def _junk(folder: str, names: list[str]) -> set[str]:
    return set(_ANY_JUNK(folder, names)) | (_TOP_JUNK & set(names) if Path(folder) == ROOT else set())
TIMEOUT_S = 600

slow = pytest.mark.skipif(bool(os.environ.get(SKIP_ENV)) and os.environ.get("CI") != "true",
                          reason=f"{SKIP_ENV} is set (and CI is not)")


def _run(cmd: list[str], cwd: Path, env: dict | None = None, what: str = "") -> subprocess.CompletedProcess:
    """Run a command, timing it; fail the test with its output if it exits non-zero."""
    t0 = time.perf_counter()
    done = subprocess.run(cmd, cwd=cwd, env=env, capture_output=True, text=True, timeout=TIMEOUT_S, check=False)
    print(f"{what or ' '.join(map(str, cmd))}: {time.perf_counter() - t0:.1f} s")
    output = f"{done.stdout[-3000:]}\n{done.stderr[-3000:]}"
    assert done.returncode == 0, f"{what or cmd} exited {done.returncode}:\n{output}"
    return done


def _source_files(*trees: str, patterns: tuple[str, ...] = ("**/*",)) -> set[str]:
    """Files of the source tree under ``trees`` matching ``patterns``, relative to ROOT (caches excluded)."""
    out = set()
    for tree in trees:
        for pattern in patterns:
            for path in (ROOT / tree).glob(pattern):
                rel = path.relative_to(ROOT)
                if path.is_file() and "__pycache__" not in rel.parts and path.suffix not in (".pyc", ".fmu"):
                    out.add(rel.as_posix())
    return out


def _clean_env() -> dict[str, str]:
    """The environment without anything that points Python at this checkout."""
    return {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "PYTHONHOME", "PYTHONSTARTUP")}


def _model_description(fmu: Path) -> ET.Element:
    with zipfile.ZipFile(fmu) as z:
        return ET.fromstring(z.read("modelDescription.xml"))


def _license_copyright() -> str:
    return next(line.strip() for line in (ROOT / "LICENSE").read_text().splitlines() if line.startswith("Copyright"))


# --------------------------------------------------------------------------- the distributions


@pytest.fixture(scope="module")
def dists(tmp_path_factory) -> tuple[Path, Path]:
    """(wheel, sdist) built from a copy of the source tree (so the checkout gets no egg-info)."""
    tmp = tmp_path_factory.mktemp("dists")
    src = tmp / "src"
    shutil.copytree(ROOT, src, ignore=_junk)
    # build's default: the sdist first, then the wheel from the unpacked sdist, so the wheel's
    # contents prove the sdist holds the sources too
    _run([sys.executable, "-m", "build", "--outdir", str(tmp / "out"), str(src)], tmp, what="python -m build")
    wheel, = (tmp / "out").glob("*.whl")
    sdist, = (tmp / "out").glob("*.tar.gz")
    return wheel, sdist


@slow
def test_the_wheel_carries_the_c_sources_and_every_module_but_no_tests(dists):
    wheel, _ = dists
    with zipfile.ZipFile(wheel) as z:
        names = set(z.namelist())
        c_files = _source_files("native", patterns=C_SOURCES)
        assert {"native/CMakeLists.txt", "native/fmi2/fmi2_layer.c", "native/armplant/model.c"} <= c_files
        for name in c_files:
            assert name in names, f"the wheel lacks {name}"
            assert z.read(name) == (ROOT / name).read_bytes()
        find = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]["packages"]["find"]
        tops = [pattern.rstrip("*") for pattern in find["include"]]
        modules = _source_files(*tops, patterns=("**/*.py",))
        assert "cosim/cli/main.py" in modules and "native/__init__.py" in modules
        assert sorted(modules - names) == []
        assert not [n for n in names if n.split("/")[0] in ("tests", "bench", "docs") or n.endswith((".fmu", ".so"))]
        dist_info = f"ts_pdc_cosim-{VERSION}.dist-info"
        assert z.read(f"{dist_info}/licenses/LICENSE") == (ROOT / "LICENSE").read_bytes()
        meta = z.read(f"{dist_info}/METADATA").decode()
    assert "License-Expression: MIT" in meta and "License-File: LICENSE" in meta
    assert f"\nVersion: {VERSION}\n" in meta
    print(f"wheel {wheel.name}: {len(names)} files, {wheel.stat().st_size / 1e3:.0f} kB")


@slow
def test_the_sdist_carries_docs_tests_bench_native_and_the_build_files(dists):
    _, sdist = dists
    with tarfile.open(sdist) as tar:
        top = f"ts_pdc_cosim-{VERSION}/"
        names = {m.name.removeprefix(top) for m in tar.getmembers() if m.isfile()}
    wanted = _source_files(*SDIST_TREES) | {"LICENSE", "README.md", "Makefile", "pyproject.toml", "MANIFEST.in"}
    assert {"tests/conftest.py", "tests/zoh.py", "tests/data/slave_interfaces.json", "docs/cosim.md",
            ".ci/run", "native/fmi2/fmi2_model.h"} <= wanted
    assert sorted(wanted - names) == []
    print(f"sdist {sdist.name}: {len(names)} files, {sdist.stat().st_size / 1e3:.0f} kB")


@slow
def test_the_sdist_tests_collect_and_the_layout_test_passes_there(dists, tmp_path):
    _, sdist = dists
    with tarfile.open(sdist) as tar:
        tar.extractall(tmp_path, filter="data")
    unpacked = tmp_path / f"ts_pdc_cosim-{VERSION}"
    env = {**_clean_env(), "PYTHONPATH": str(unpacked)}
    pytest_cmd = [sys.executable, "-m", "pytest", "-p", "no:cacheprovider"]
    done = _run([*pytest_cmd, "--collect-only"], unpacked, env, what="pytest --collect-only in the sdist")
    collected = re.findall(r"^(tests/test_\w+\.py)::", done.stdout, re.M)
    checkout_tests = {p.relative_to(ROOT).as_posix() for p in (ROOT / "tests").glob("test_*.py")}
    assert set(collected) == checkout_tests, done.stdout[-3000:]  # every test module, each with a test at least
    print(f"{len(collected)} tests collected in the sdist")
    # the sources that are imported are the sdist's, not this checkout's
    probe = _run([sys.executable, "-c", "import cosim, native; print(cosim.__file__); print(native.__file__)"],
                 unpacked, env, what="import in the sdist")
    assert all(Path(line).is_relative_to(unpacked) for line in probe.stdout.split())
    _run([*pytest_cmd, "tests/test_layout.py"], unpacked, env, what="pytest tests/test_layout.py in the sdist")


# --------------------------------------------------------------------------- the installed wheel


@pytest.fixture(scope="module")
def venv(dists, tmp_path_factory) -> Path:
    """A fresh venv (no system site-packages) with the wheel and its dependencies installed; its bin/.

    pip is this interpreter's, pointed at the venv with ``--python`` (no pip of its own to set up);
    the dependencies come from the index, usually out of pip's cache.
    """
    wheel, _ = dists
    tmp = tmp_path_factory.mktemp("venv")
    _run([sys.executable, "-m", "venv", "--without-pip", str(tmp / "venv")], tmp, what="python -m venv")
    python = tmp / "venv" / "bin" / "python"
    _run([sys.executable, "-m", "pip", "--python", str(python), "install", "-q", "--disable-pip-version-check",
          str(wheel)], tmp, _clean_env(), what="pip install the wheel with its dependencies")
    return python.parent


@slow
def test_the_installed_wheel_builds_runs_and_checks_from_an_unrelated_folder(venv, tmp_path):
    elsewhere = tmp_path / "elsewhere"  # nothing of the project in or above it
    elsewhere.mkdir()
    env = _clean_env()
    script = str(venv / "ts-pdc-cosim")

    probe = _run([str(venv / "python"), "-c", "import cosim, native; print(cosim.__file__); print(native.__file__)"],
                 elsewhere, env, what="import from the venv")
    site = venv.parent / "lib"
    assert all(Path(line).is_relative_to(site) for line in probe.stdout.split()), probe.stdout

    assert _run([script, "--version"], elsewhere, env).stdout == f"ts-pdc-cosim {VERSION}\n"
    assert _run([script, "--help"], elsewhere, env).stdout.startswith("usage: ts-pdc-cosim ")

    built = _run([script, "build", *BUILD_FLAGS, "--out", "fmus"], elsewhere, env)
    written = re.findall(r"^wrote (\S+\.fmu)", built.stdout, re.M)
    fmus = sorted((elsewhere / "fmus").glob("*.fmu"))
    assert sorted(elsewhere / w for w in written) == fmus and len(fmus) >= 2 + len(BUILD_FLAGS), built.stdout
    for fmu in fmus:
        assert _model_description(fmu).get("generationTool").startswith(f"ts-pdc-cosim {VERSION} "), fmu.name
    if "--c-plant" in BUILD_FLAGS:
        # compiled from the wheel's package data
        installed_native = Path(probe.stdout.split()[1]).parent
        with zipfile.ZipFile(elsewhere / "fmus" / "ArmPlantC.fmu") as z:
            assert z.read("sources/armplant/model.c") == (installed_native / "armplant" / "model.c").read_bytes()
            assert z.read("sources/fmi2/fmi2_layer.c") == (installed_native / "fmi2" / "fmi2_layer.c").read_bytes()

    plant = ["--plant", "fmus/ArmPlantC.fmu"] if "--c-plant" in BUILD_FLAGS else []
    _run([script, "run", "--no-build", "--fmus", "fmus", *plant, "--t-end", "0.2", "--out", "results", "--quiet"],
         elsewhere, env)
    rows = (elsewhere / "results" / "trajectory.csv").read_text().splitlines()
    assert len(rows) == 1 + 201  # header, t = 0, 1 ms, ..., 0.2 s
    assert json.loads((elsewhere / "results" / "summary.json").read_text())

    _run([script, "check", "--quiet", *map(str, fmus)], elsewhere, env)


# --------------------------------------------------------------------------- metadata and the command line


def test_the_license_file_and_the_metadata_agree():
    assert PYPROJECT["license"] == project_metadata.LICENSE == "MIT"
    assert (ROOT / "LICENSE").read_text().startswith("MIT License\n")
    assert _license_copyright() == project_metadata.COPYRIGHT
    assert project_metadata.project_version() == VERSION


def test_the_version_falls_back_to_pyproject_when_not_installed(monkeypatch):
    def not_installed(name):
        raise metadata.PackageNotFoundError(name)

    monkeypatch.setattr(project_metadata.metadata, "version", not_installed)
    project_metadata.project_version.cache_clear()
    try:
        assert project_metadata.project_version() == VERSION
    finally:
        project_metadata.project_version.cache_clear()


@pytest.mark.parametrize("name", ["ArmPlant", "TSPDCController"])
def test_python_fmus_carry_version_license_copyright_and_generation_tool(fmu_dir, name):
    fmu = fmu_dir / f"{name}.fmu"
    root = _model_description(fmu)
    assert root.get("version") == VERSION
    assert root.get("license") == "MIT"
    assert root.get("copyright") == _license_copyright()
    assert root.get("author") == "ts-pdc-cosim"
    assert root.get("generationTool") == f"ts-pdc-cosim {VERSION} (PythonFMU {metadata.version('pythonfmu')})"
    assert validate_fmu(str(fmu)) == []


def test_the_c_fmu_carries_version_license_copyright_and_generation_tool(plant_path, tmp_path):
    from cosim.build.native import build_c_plant

    fmu = build_c_plant(tmp_path, python_fmu=plant_path)
    root = _model_description(fmu)
    assert (root.get("version"), root.get("license"), root.get("copyright")) == (VERSION, "MIT", _license_copyright())
    assert root.get("generationTool").startswith(f"ts-pdc-cosim {VERSION} (cosim/build/native.py, CMake, ")
    assert validate_fmu(str(fmu)) == []


def _cosim(args: list[str], tmp_path: Path, argv0: str | None = None) -> subprocess.CompletedProcess:
    """``python -m cosim ARGS``, or with ``argv0`` the CLI as a console script of that path would run it."""
    env = {**_clean_env(), "PYTHONPATH": str(ROOT)}
    if argv0 is None:
        cmd = [sys.executable, "-m", "cosim", *args]
    else:
        cmd = [sys.executable, "-c", f"import sys; sys.argv[0] = {argv0!r}; from cosim.cli.main import main; "
               "raise SystemExit(main())", *args]
    return subprocess.run(cmd, cwd=tmp_path, env=env, capture_output=True, text=True, timeout=120, check=False)


def test_version_and_usage_name_the_program_as_invoked(tmp_path):
    done = _cosim(["--version"], tmp_path)
    assert (done.returncode, done.stdout) == (0, f"ts-pdc-cosim {VERSION}\n")
    assert _cosim(["--help"], tmp_path).stdout.startswith("usage: python -m cosim [-h] [--version] COMMAND")
    script = "/opt/somewhere/bin/ts-pdc-cosim"
    assert _cosim(["--help"], tmp_path, script).stdout.startswith("usage: ts-pdc-cosim [-h] [--version] COMMAND")
    assert _cosim(["run", "--help"], tmp_path, script).stdout.startswith("usage: ts-pdc-cosim run ")
    bad = _cosim(["build", "--no-such-option"], tmp_path, script)
    assert bad.returncode == 2 and bad.stderr.strip().endswith("(see 'ts-pdc-cosim --help')"), bad.stderr
    bad = _cosim(["build", "--no-such-option"], tmp_path)
    assert bad.returncode == 2 and bad.stderr.strip().endswith("(see 'python -m cosim --help')"), bad.stderr


def test_invoked_name():
    assert invoked_name("/usr/local/bin/ts-pdc-cosim") == "ts-pdc-cosim"
    assert invoked_name("ts-pdc-cosim.exe") == "ts-pdc-cosim"
    assert invoked_name("/src/cosim/__main__.py") == "python -m cosim"
    assert invoked_name("-c") == "python -m cosim"
    assert invoked_name("") == "python -m cosim"
