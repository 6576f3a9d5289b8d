"""Every FMU we build ships documentation/index.html and a reference result that fmpy reproduces;
``write_cross_check`` lays them out as the FMI cross-check repository expects (cosim/build/fmudoc.py).

The FMUs are copied from the session fixtures (documenting rewrites them) and documented once for
the module; ArmPlantC and LinearController are built here. Run with ``-s`` to see the figures.
"""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
import time
import zipfile
from html.parser import HTMLParser
from pathlib import Path

import fmpy
import numpy as np
import pytest
from fmpy import read_model_description, simulate_fmu
from fmpy.cross_check import validate_result
from fmpy.util import read_csv, read_ref_opt_file
from fmpy.validation import validate_fmu

from control_design.design import design_to_dict, save_design
from cosim.build import fmudoc
from cosim.build.metadata import project_version
from cosim.master import archive

ROOT = Path(__file__).resolve().parents[1]
NAMES = ("ArmPlant", "TSPDCController", "ArmPlantC", "LinearController")


@pytest.fixture(scope="module")
def built(tmp_path_factory, plant_path, controller_path, default_design):
    """``(folder, {name: members before documenting}, [Documented])``: the four FMUs, documented once."""
    from cosim.build.native import build_c_plant
    from cosim.build.pythonfmus import build_linear_controller

    out = tmp_path_factory.mktemp("documented")
    shutil.copy(plant_path, out)
    shutil.copy(controller_path, out)
    build_c_plant(out, python_fmu=out / "ArmPlant.fmu")
    build_linear_controller(design_to_dict(default_design)["gains"][0], out)
    before = {}
    for name in NAMES:
        with zipfile.ZipFile(out / f"{name}.fmu") as z:
            before[name] = {i.filename: (i.CRC, i.compress_type, i.date_time, z.read(i)) for i in z.infolist()}
    t0 = time.perf_counter()
    docs = fmudoc.document_fmus([out / f"{n}.fmu" for n in NAMES], out / "ArmPlant.fmu", out / "TSPDCController.fmu")
    print(f"\ndocumented {len(docs)} FMUs in {time.perf_counter() - t0:.2f} s")
    for d in docs:
        print(f"  {d.path.name}: {d.size_before} -> {d.size_after} bytes (+{d.size_after - d.size_before})")
    return out, before, docs


class Tables(HTMLParser):
    """The rows of every <table> of a page (cell texts) and the img sources and link targets."""

    def __init__(self):
        super().__init__()
        self.tables, self.images, self.links, self._cell = [], [], [], None

    def handle_starttag(self, tag, attrs):
        a = dict(attrs)
        if tag == "table":
            self.tables.append([])
        elif tag == "tr":
            self.tables[-1].append([])
        elif tag in ("td", "th"):
            self._cell = ""
        elif tag == "img":
            self.images.append(a["src"])
        elif tag == "a":
            self.links.append(a["href"])

    def handle_endtag(self, tag):
        if tag in ("td", "th"):
            self.tables[-1][-1].append(self._cell.strip())
            self._cell = None

    def handle_data(self, data):
        if self._cell is not None:
            self._cell += data


def _page(fmu: Path) -> tuple[Tables, set[str]]:
    with zipfile.ZipFile(fmu) as z:
        page = Tables()
        page.feed(z.read("documentation/index.html").decode())
        return page, set(z.namelist())


def _documented_row(rows: list[dict], name: str) -> dict | None:
    """The row of the variables table documenting ``name``: its own, or its array's ``base[1..n,…]``."""
    for row in rows:
        if row["name"] == name:
            return row
        m, a = re.match(r"^(\w+)\[([\d,]+)\]$", name), re.match(r"^(\w+)\[([\d.,]+)\]$", row["name"])
        if m and a and m.group(1) == a.group(1):
            index = [int(x) for x in m.group(2).split(",")]
            top = [int(r.split("..")[1]) for r in a.group(2).split(",")]
            if len(index) == len(top) and all(1 <= i <= n for i, n in zip(index, top)):
                return row
    return None


@pytest.mark.parametrize("name", NAMES)
def test_documentation_lists_every_variable_with_its_unit_and_shows_the_plot(built, name):
    fmu = built[0] / f"{name}.fmu"
    md = read_model_description(str(fmu))
    page, members = _page(fmu)
    table = next(t for t in page.tables if t and t[0][:6] == ["name", "causality", "variability", "type", "unit",
                                                              "description"])
    rows = [dict(zip(table[0], r)) for r in table[1:]]
    for v in md.modelVariables:
        row = _documented_row(rows, v.name)
        assert row is not None, f"{name}: {v.name} is not documented"
        assert row["causality"] == v.causality and row["type"] == v.type
        assert (v.unit or "") in row["unit"].split(", ") if v.unit else row["unit"] == "", (v.name, row)
    png = f"{name}_ref.png"
    assert page.images == [png] and f"documentation/{png}" in members
    with zipfile.ZipFile(fmu) as z:
        assert z.read(f"documentation/{png}").startswith(b"\x89PNG\r\n\x1a\n")
    assert all(f"documentation/{link}" in members for link in page.links)
    assert {f"{name}_ref.csv", f"{name}_ref.opt", f"{name}_in.csv"} <= set(page.links)


def test_documentation_says_how_to_connect_plant_and_controller(built):
    page, _ = _page(built[0] / "ArmPlant.fmu")
    conns = {tuple(r) for r in next(t for t in page.tables if t[0] == ["from", "output", "to", "input"])[1:]}
    assert ("TSPDCController", "tau_in", "ArmPlant", "tau_in") in conns
    assert ("ArmPlant", "theta_arm", "TSPDCController", "theta_arm") in conns
    assert ("ArmPlant", "theta_arm", "LinearController", "theta_arm") in conns
    assert not any("ArmPlantC" in c for c in conns)  # same interface, nothing to connect


@pytest.mark.parametrize("name", NAMES)
def test_documenting_keeps_the_fmu_valid_and_every_member_as_it_was(built, name):
    out, before, _ = built
    fmu = out / f"{name}.fmu"
    with zipfile.ZipFile(fmu) as z:
        after = {i.filename: (i.CRC, i.compress_type, i.date_time, z.read(i)) for i in z.infolist()}
    assert {n: v for n, v in after.items() if not n.startswith("documentation/")} == before[name]
    assert validate_fmu(str(fmu)) == []
    assert archive.inspect(fmu).problems == []


@pytest.fixture(scope="module")
def cross_check(built, tmp_path_factory):
    root = tmp_path_factory.mktemp("xc")
    return root, fmudoc.write_cross_check([built[0] / f"{n}.fmu" for n in NAMES], root)


def _simulate(folder: Path):
    """What an importer of the cross-check does (fmpy.cross_check's simulate): the FMU from its _in.csv."""
    name = folder.name
    opt = read_ref_opt_file(folder / f"{name}_ref.opt")
    ref = read_csv(folder / f"{name}_ref.csv")
    inputs = read_csv(folder / f"{name}_in.csv") if (folder / f"{name}_in.csv").exists() else None
    res = simulate_fmu(str(folder / f"{name}.fmu"), validate=False, start_time=opt["StartTime"],
                       stop_time=opt["StopTime"], step_size=opt["StepSize"], output_interval=opt["StepSize"],
                       input=inputs, output=list(ref.dtype.names[1:]))
    return opt, ref, res


@pytest.mark.parametrize("name", NAMES)
def test_fmpy_reproduces_each_fmus_own_reference_result(cross_check, name):
    root, folders = cross_check
    folder = next(f for f in folders if f.name == name)
    opt, ref, res = _simulate(folder)
    assert validate_result(res, ref, opt["StartTime"], opt["StopTime"]) is None
    # tighter than fmpy's 10 % band: at every reference row, the same value to 1e-9 of the signal's range
    k = np.searchsorted(res["time"], ref["time"] - 1e-9)
    assert np.allclose(res["time"][k], ref["time"], rtol=0, atol=1e-12)
    worst = 0.0
    for col in ref.dtype.names[1:]:
        span = max(np.ptp(ref[col]), np.max(np.abs(ref[col])), 1e-300)
        worst = max(worst, float(np.max(np.abs(res[col][k] - ref[col])) / span))
    print(f"\n{name}: fmpy vs _ref.csv, {len(ref)} rows x {len(ref.dtype.names) - 1} outputs: "
          f"max |difference| / range = {worst:.3g}")
    assert worst <= 1e-9


def test_a_wrong_result_fails_the_reference_check(cross_check):
    """The check above can fail: the plant driven by a torque 5 % off leaves fmpy's band."""
    folder = next(f for f in cross_check[1] if f.name == "ArmPlant")
    opt = read_ref_opt_file(folder / "ArmPlant_ref.opt")
    ref = read_csv(folder / "ArmPlant_ref.csv")
    inputs = read_csv(folder / "ArmPlant_in.csv")
    inputs["tau_in"] *= 1.05
    res = simulate_fmu(str(folder / "ArmPlant.fmu"), stop_time=opt["StopTime"], step_size=opt["StepSize"],
                       input=inputs, output=list(ref.dtype.names[1:]))
    assert validate_result(res, ref, opt["StartTime"], opt["StopTime"]) is not None


def test_the_references_agree_with_the_loop_and_each_other(built):
    """Independent ties: the controller's reference torque is the loop's own torque one step later,
    the C plant's reference is the Python plant's, and both plants saw one torque."""
    refs = {d.path.stem: d.reference for d in built[2]}
    signals = fmudoc.paper_signals(built[0] / "ArmPlant.fmu", built[0] / "TSPDCController.fmu")
    np.testing.assert_array_equal(refs["TSPDCController"].outputs["tau_in"][1:], signals.inputs["tau_in"][:-1])
    np.testing.assert_array_equal(refs["ArmPlant"].inputs["tau_in"], refs["ArmPlantC"].inputs["tau_in"])
    for s in ("theta_motor", "theta_arm", "omega_arm"):
        diff = np.max(np.abs(refs["ArmPlant"].outputs[s] - refs["ArmPlantC"].outputs[s]))
        assert diff < 1e-8, (s, diff)


def test_cross_check_folder_passes_fmpys_validation(cross_check):
    root, folders = cross_check
    version = project_version()
    for folder in folders:
        assert folder.relative_to(root).parts == ("fmus", "2.0", "cs", fmpy.platform, "ts-pdc-cosim", version,
                                                  folder.name)
        files = {p.name for p in folder.iterdir()}
        assert {f"{folder.name}.fmu", f"{folder.name}_ref.csv", f"{folder.name}_ref.opt", "ReadMe.md",
                f"{folder.name}_in.csv"} == files
        with zipfile.ZipFile(folder / f"{folder.name}.fmu") as z:
            assert z.read(f"documentation/{folder.name}_ref.csv") == (folder / f"{folder.name}_ref.csv").read_bytes()
    n, problems = fmudoc.validate_cross_check(root)
    print(f"\nfmpy validate_repo({root}): {n} FMUs, problems {problems}")
    assert (n, problems) == (len(NAMES), [])


def test_fmpys_validation_catches_a_broken_folder(cross_check, tmp_path):
    root = tmp_path / "broken"
    shutil.copytree(cross_check[0], root)
    folder = next(root.rglob("ArmPlant"))
    (folder / "ArmPlant_ref.opt").write_text("StartTime,0\nStopTime,3\n")
    text = (folder / "ArmPlant_ref.csv").read_text().replace('"theta_arm"', '"theta_elbow"', 1)
    (folder / "ArmPlant_ref.csv").write_text(text)
    n, problems = fmudoc.validate_cross_check(root)
    assert n == len(NAMES) and len(problems) == 2
    assert any("Missing element 'StepSize'" in p for p in problems) and any("theta_elbow" in p for p in problems)


def test_an_undocumented_fmu_is_refused_in_one_line(plant_path, tmp_path):
    from cosim.build import BuildError

    with pytest.raises(BuildError, match="ships no reference result"):
        fmudoc.write_cross_check([plant_path], tmp_path)


def test_cosim_build_documents_the_fmus_and_writes_the_cross_check_folder(default_design, tmp_path):
    save_design(default_design, tmp_path / "design.json")
    r = subprocess.run([sys.executable, "-m", "cosim", "build", "--design", "design.json", "--out", "f",
                        "--cross-check", "xc"], cwd=tmp_path, capture_output=True, text=True, timeout=300,
                       env={**os.environ, "PYTHONPATH": str(ROOT)})  # this checkout's cosim, whatever is installed
    assert r.returncode == 0, r.stderr
    assert "fmpy's cross-check validation: 2 FMUs, no problem" in r.stdout
    for name in ("ArmPlant", "TSPDCController"):
        with zipfile.ZipFile(tmp_path / "f" / f"{name}.fmu") as z:
            assert "documentation/index.html" in z.namelist()
        copy = next((tmp_path / "xc").rglob(f"{name}.fmu"))
        assert copy.read_bytes() == (tmp_path / "f" / f"{name}.fmu").read_bytes()
