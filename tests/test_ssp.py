"""One self-contained SystemStructure.ssp, three masters: fmpy.ssp, OSP libcosim and ``cosim run``.

``write_ssp`` packs the default pair with the paper's scenario (θ_arm(0) = 2°) into an SSP 1.0
archive; the same file is run, at h = 5e-4 s over 2 s, by

- ``cosim run --ordering jacobi --system X.ssp`` (our reader, our master, in a child process),
- OSP libcosim, from the ``.ssp`` itself (its own SSP loader and parameter bindings),
- ``fmpy.ssp.simulate_ssp`` (fmpy's reader and its Jacobi loop), with the archive's
  ``resources/parameters.ssv`` as its ``parameter_set``: simulate_ssp applies no binding of
  the SSD itself, neither inline nor by ``source`` (docs/cosim.md).

libcosim and cosim jacobi agree to 1e-9 rad. fmpy.ssp does not reach 1e-6: its loop starts
every connector at 0.0 and makes no exchange at initialization, so the plant gets no torque on
[0, 2h) where the other two apply u(x0) (4.7e-5 rad apart). That cause is shown, not assumed: a
small Jacobi loop written here on fmpy's FMU2Slave reproduces fmpy.ssp to 1e-12 when started
from zeros, and cosim jacobi to 1e-12 when started with the initialization exchange.
"""

from __future__ import annotations

import math
import os
import subprocess
import sys
import time
import zipfile
from pathlib import Path

import numpy as np
import pytest
from lxml import etree

from control_design.scenario import PAPER_START
from cosim.master.loop import run
from cosim.master.system import (
    SSD_NAME,
    SYSTEM_SSV,
    System,
    SystemError_,
    connect_by_name,
    read_system,
    write_ssd,
    write_ssp,
)

ROOT = Path(__file__).resolve().parents[1]
H = 5e-4
T_END = 2.0
N = int(round(T_END / H))
TOL = 1e-6  # the bound between the three masters
EXACT = 1e-12  # a loop reproducing a master's scheme
SCHEMA = Path(__import__("fmpy").__file__).parent / "ssp" / "schema"
NS = {"ssd": "http://ssp-standard.org/SSP1/SystemStructureDescription",
      "ssc": "http://ssp-standard.org/SSP1/SystemStructureCommon",
      "ssv": "http://ssp-standard.org/SSP1/SystemStructureParameterValues"}
TIMES: dict[str, float] = {}


def _maxdiff(a, b) -> float:
    n = min(len(a), len(b))
    return float(np.max(np.abs(np.asarray(a[:n]) - np.asarray(b[:n]))))


@pytest.fixture(scope="module")
def ssp(tmp_path_factory, fmu_dir):
    """The default pair and the paper's scenario as SystemStructure.ssp, in a folder without FMUs."""
    components = {"controller": fmu_dir / "TSPDCController.fmu", "plant": fmu_dir / "ArmPlant.fmu"}
    system = System(components, connect_by_name(components), {c: dict(v) for c, v in PAPER_START.items()})
    return write_ssp(system, tmp_path_factory.mktemp("ssp") / "SystemStructure.ssp", stop_time=T_END)


@pytest.fixture(scope="module")
def ours(ssp, tmp_path_factory):
    """``cosim run --ordering jacobi --step 5e-4 --system X.ssp``: θ_arm at t_k, k = 0..N."""
    work = tmp_path_factory.mktemp("cli")
    t = time.perf_counter()
    r = _cli("run", "--system", ssp, "--ordering", "jacobi", "--step", H, "--t-end", T_END, "--out", work / "out",
             "--quiet", cwd=work)
    TIMES["cosim run (whole command)"] = time.perf_counter() - t
    assert r.returncode == 0, r.stderr
    data = np.genfromtxt(work / "out" / "trajectory.csv", delimiter=",", names=True, deletechars="")
    return data


@pytest.fixture(scope="module")
def in_process(ssp, tmp_path_factory):
    """cosim's jacobi master in this process on the same archive (all columns, exact floats)."""
    system = read_system(ssp, extract_to=tmp_path_factory.mktemp("x") / "ssp")
    return run(system, T_END, H, "jacobi")


def _cli(*args, cwd):
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")])}
    return subprocess.run([sys.executable, "-m", "cosim", *map(str, args)], cwd=cwd, capture_output=True, text=True,
                          timeout=300, env=env)


@pytest.fixture(scope="module")
def fmpy_run(ssp):
    """fmpy.ssp.simulate_ssp on the archive; row i holds the values at t_(i+1) (fmpy labels it t_i)."""
    from fmpy.ssp.simulation import simulate_ssp
    from fmpy.ssp.ssd import read_ssv

    parameter_set = read_ssv(str(ssp), resource=SYSTEM_SSV)
    t = time.perf_counter()
    result = simulate_ssp(str(ssp), stop_time=T_END, step_size=H, parameter_set=parameter_set)
    TIMES["fmpy.ssp.simulate_ssp"] = time.perf_counter() - t
    yield result
    _release()


def _release():
    from cosim.master.fmu import release_loaded_pythonfmu_states

    release_loaded_pythonfmu_states()  # other masters' copies of the pythonfmu binaries


def _jacobi(system: System, exchange_at_init: bool) -> np.ndarray:
    """θ_arm at t_k, k = 0..N, of a plain Jacobi loop on fmpy's FMU2Slave: all inputs from the
    previous exchange, then every component steps. ``exchange_at_init``: inputs set from the
    sources' outputs in initialization mode and once more after it (as cosim and libcosim do);
    otherwise every input is 0.0 on the first step (as fmpy.ssp does)."""
    from fmpy import extract, read_model_description
    from fmpy.fmi2 import FMU2Slave

    fmus, refs = {}, {}
    for name, path in system.components.items():
        md = read_model_description(str(path))
        refs[name] = {v.name: v.valueReference for v in md.modelVariables}
        fmus[name] = FMU2Slave(guid=md.guid, unzipDirectory=extract(str(path)), instanceName=name,
                               modelIdentifier=md.coSimulation.modelIdentifier)
        fmus[name].instantiate()
        fmus[name].setupExperiment(startTime=0.0)
        for var, value in system.parameters.get(name, {}).items():
            fmus[name].setReal([refs[name][var]], [value])

    def get(c):
        return fmus[c.start_element].getReal([refs[c.start_element][c.start_connector]])[0]

    def put(c, value):
        fmus[c.end_element].setReal([refs[c.end_element][c.end_connector]], [value])

    for f in fmus.values():
        f.enterInitializationMode()
    if exchange_at_init:
        for name in system.components:
            for c in system.connections:
                if c.end_element == name:
                    put(c, get(c))
    for f in fmus.values():
        f.exitInitializationMode()
    values = {c: (get(c) if exchange_at_init else 0.0) for c in system.connections}
    arm = refs["plant"]["theta_arm"]
    theta = [fmus["plant"].getReal([arm])[0]]
    for k in range(N):
        for c, v in values.items():
            put(c, v)
        for f in fmus.values():
            f.doStep(currentCommunicationPoint=k * H, communicationStepSize=H)
        values = {c: get(c) for c in system.connections}
        theta.append(fmus["plant"].getReal([arm])[0])
    for f in fmus.values():
        f.terminate()
        f.freeInstance()
    return np.array(theta)


@pytest.fixture(scope="module")
def reproductions(ssp, tmp_path_factory):
    system = read_system(ssp, extract_to=tmp_path_factory.mktemp("r") / "ssp")
    out = {flag: _jacobi(system, flag) for flag in (False, True)}
    _release()
    return out


def test_cosim_run_and_libcosim_agree_on_the_ssp(ssp, ours, in_process, capsys):
    pytest.importorskip("libcosimpy")
    from cosim.master.libcosim import run_libcosim

    t = time.perf_counter()
    lc = run_libcosim(ssp, T_END, H)  # libcosim reads the .ssp itself: no start values from us
    TIMES["libcosim (run_libcosim)"] = time.perf_counter() - t
    assert lc.error is None, lc.error
    theta_lc, theta_cli = lc.column("plant.theta_arm"), ours["plant.theta_arm"]
    assert len(theta_lc) == len(theta_cli) == N + 1
    # the scenario came from the archive's bindings: 2 degrees, then the loop settles
    assert theta_cli[0] == pytest.approx(math.radians(2.0), abs=1e-12) and theta_lc[0] == theta_cli[0]
    assert abs(theta_cli[-1]) < 0.05 * theta_cli[0]
    d_lc = _maxdiff(theta_lc, theta_cli)
    d_exact = _maxdiff(theta_lc, in_process.column("plant.theta_arm"))
    with capsys.disabled():
        print(f"\n.ssp, h = {H:g} s, {T_END:g} s: max |dtheta_arm| libcosim vs cosim run jacobi (CSV) {d_lc:.3e} rad, "
              f"vs cosim jacobi in process {d_exact:.3e} rad")
    assert d_lc <= TOL
    assert d_exact <= 1e-9


def test_fmpy_ssp_runs_the_archive_and_differs_only_by_its_start(ssp, ours, in_process, fmpy_run, reproductions,
                                                                 capsys):
    theta_fmpy = fmpy_run["plant.theta_arm"]  # after step i+1
    theta_ours = in_process.column("plant.theta_arm")
    assert len(theta_fmpy) >= N  # fmpy adds h to a float clock: N or N + 1 steps
    # the parameter set was applied: the arm starts from 2 degrees, not from rest (all zeros)
    assert theta_fmpy[0] == pytest.approx(math.radians(2.0), rel=1e-3)
    assert np.max(np.abs(theta_fmpy)) > 0.03
    zeros, exchanged = reproductions[False], reproductions[True]
    d_fmpy_repro = _maxdiff(theta_fmpy[:N], zeros[1:])
    d_repro_ours = _maxdiff(exchanged, theta_ours)
    d_fmpy_ours = _maxdiff(theta_fmpy[:N], theta_ours[1:])
    d_fmpy_cli = _maxdiff(theta_fmpy[:N], ours["plant.theta_arm"][1:])
    with capsys.disabled():
        print(f"\nmax |dtheta_arm|, h = {H:g} s, {T_END:g} s: fmpy.ssp vs cosim run jacobi {d_fmpy_cli:.3e} rad "
              f"(in process {d_fmpy_ours:.3e}); fmpy.ssp vs Jacobi loop from zeros {d_fmpy_repro:.3e}; "
              f"cosim jacobi vs Jacobi loop with the init exchange {d_repro_ours:.3e}")
    assert d_fmpy_repro <= EXACT  # fmpy.ssp ran the system and parameters we wrote
    assert d_repro_ours <= EXACT  # and our jacobi is that loop with the initialization exchange
    # so the gap is fmpy's start (no torque on [0, 2h)); it is larger than the bound
    assert d_fmpy_ours > TOL


def test_times(ssp, ours, fmpy_run, capsys):
    """Not asserted: wall times of the three masters on the archive (after the tests above)."""
    with capsys.disabled():
        print(f"\nwall time, {T_END:g} s at h = {H:g} s ({N} steps):")
        for name, seconds in TIMES.items():
            print(f"  {name:30s} {seconds:6.2f} s")


def _schema(name: str):
    return etree.XMLSchema(etree.parse(str(SCHEMA / name)))


def test_archive_layout_schema_units_and_default_experiment(ssp):
    with zipfile.ZipFile(ssp) as z:
        names = set(z.namelist())
        ssd = etree.fromstring(z.read(SSD_NAME))
        ssv = etree.fromstring(z.read(SYSTEM_SSV))
    assert names == {SSD_NAME, SYSTEM_SSV, "resources/ArmPlant.fmu", "resources/TSPDCController.fmu"}
    for tree, xsd in ((ssd, "SystemStructureDescription.xsd"), (ssv, "SystemStructureParameterValues.xsd")):
        schema = _schema(xsd)
        assert schema.validate(tree), schema.error_log
    sources = {c.get("name"): c.get("source") for c in ssd.findall("ssd:System/ssd:Elements/ssd:Component", NS)}
    assert sources == {"controller": "resources/TSPDCController.fmu", "plant": "resources/ArmPlant.fmu"}
    # every unit a connector uses is defined in ssd:Units, with the FMU's base unit
    used = {r.get("unit") for r in ssd.iterfind(".//ssc:Real", NS) if r.get("unit")}
    defined = {u.get("name"): u.find("ssc:BaseUnit", NS).attrib for u in ssd.findall("ssd:Units/ssc:Unit", NS)}
    assert used == set(defined) == {"rad", "rad/s", "N.m"}
    assert dict(defined["N.m"]) == {"kg": "1", "m": "2", "s": "-2"}
    assert dict(defined["rad/s"]) == {"rad": "1", "s": "-1"}
    experiment = ssd.find("ssd:DefaultExperiment", NS)
    assert float(experiment.get("startTime")) == 0.0 and float(experiment.get("stopTime")) == T_END
    # the parameters twice, from one dict: inline on the component, qualified in the system's .ssv
    inline = ssd.find("ssd:System/ssd:Elements/ssd:Component[@name='plant']//ssv:Parameter", NS)
    assert inline.get("name") == "theta_arm_0"
    assert float(inline.find("ssv:Real", NS).get("value")) == PAPER_START["plant"]["theta_arm_0"]
    assert ssd.find("ssd:System/ssd:ParameterBindings/ssd:ParameterBinding", NS).get("source") == SYSTEM_SSV
    qualified = ssv.find("ssv:Parameters/ssv:Parameter", NS)
    assert qualified.get("name") == "plant.theta_arm_0"
    assert float(qualified.find("ssv:Real", NS).get("value")) == PAPER_START["plant"]["theta_arm_0"]


def test_the_ssd_has_the_same_units_and_experiment(ssp, tmp_path, fmu_dir):
    components = {"controller": fmu_dir / "TSPDCController.fmu", "plant": fmu_dir / "ArmPlant.fmu"}
    system = System(components, connect_by_name(components), {"plant": {"theta_arm_0": 0.03}})
    path = write_ssd(system, tmp_path / "SystemStructure.ssd", stop_time=1.5)
    tree = etree.parse(str(path)).getroot()
    schema = _schema("SystemStructureDescription.xsd")
    assert schema.validate(tree), schema.error_log
    assert [etree.QName(e).localname for e in tree] == ["System", "Units", "DefaultExperiment"]
    assert float(tree.find("ssd:DefaultExperiment", NS).get("stopTime")) == 1.5
    back = read_system(path)
    assert back.parameters == {"plant": {"theta_arm_0": 0.03}} and back.components == components


def test_reading_the_archive(ssp, tmp_path):
    system = read_system(ssp, extract_to=tmp_path / "x")
    assert system.components == {"controller": tmp_path / "x/resources/TSPDCController.fmu",
                                  "plant": tmp_path / "x/resources/ArmPlant.fmu"}
    assert system.parameters == {c: dict(v) for c, v in PAPER_START.items()}
    assert len(system.connections) == 7
    # the extracted SSD is a .ssd like any other: its sources and its .ssv are found beside it
    again = read_system(tmp_path / "x" / SSD_NAME)
    assert again.components == system.components and again.parameters == system.parameters


def _rewrite(src: Path, dest: Path, drop=(), add=None, replace=None) -> Path:
    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(dest, "w") as zout:
        for info in zin.infolist():
            if info.filename not in drop:
                data = zin.read(info)
                zout.writestr(info, (replace or {}).get(info.filename, data))
        for name, data in (add or {}).items():
            zout.writestr(name, data)
    return dest


def test_bad_archives_are_refused_with_one_line(ssp, tmp_path):
    cases = {
        "no SystemStructure.ssd at the top": _rewrite(ssp, tmp_path / "nossd.ssp", drop=(SSD_NAME,)),
        "component plant: resources/ArmPlant.fmu is not in the archive":
            _rewrite(ssp, tmp_path / "nofmu.ssp", drop=("resources/ArmPlant.fmu",)),
        "unsafe member path": _rewrite(ssp, tmp_path / "slip.ssp", add={"../evil.txt": b"x"}),
    }
    with zipfile.ZipFile(ssp) as z:
        ssd_text = z.read(SSD_NAME).decode()
    outside = ssd_text.replace('source="resources/ArmPlant.fmu"', 'source="../ArmPlant.fmu"')
    cases["component plant: source '../ArmPlant.fmu' is not a file in the archive"] = \
        _rewrite(ssp, tmp_path / "outside.ssp", replace={SSD_NAME: outside.encode()})
    conflict = ssd_text.replace('<ssv:Real value="0.03490658503988659"', '<ssv:Real value="0.5"')
    cases["is bound to 0.5 and to 0.03490658503988659"] = \
        _rewrite(ssp, tmp_path / "conflict.ssp", replace={SSD_NAME: conflict.encode()})
    bomb = ssd_text.replace("<ssd:SystemStructureDescription", '<!DOCTYPE x [<!ENTITY a "aaaa">]>'
                            "<ssd:SystemStructureDescription", 1)
    cases["SystemStructure.ssd declares a DOCTYPE"] = \
        _rewrite(ssp, tmp_path / "doctype.ssp", replace={SSD_NAME: bomb.encode()})
    for expected, path in cases.items():
        with pytest.raises(SystemError_) as e:
            read_system(path, extract_to=tmp_path / f"x-{path.stem}")
        assert expected in str(e.value) and "\n" not in str(e.value), str(e.value)
    # the command line: "error: <one line>", exit 2, before anything is built or run
    r = _cli("run", "--system", tmp_path / "nofmu.ssp", "--out", tmp_path / "out", cwd=tmp_path)
    assert r.returncode == 2 and r.stderr.count("\n") == 1, r.stderr
    assert r.stderr.startswith("error: ") and "component plant: resources/ArmPlant.fmu" in r.stderr
    assert not (tmp_path / "out").exists() or not any((tmp_path / "out").iterdir())


def test_cosim_run_writes_the_ssp_and_it_runs_elsewhere(fmu_dir, tmp_path, in_process, monkeypatch):
    """The default pair's assembly (what `cosim run` does before it runs) writes
    fmus/SystemStructure.ssp; moved away from the FMUs, the archive gives the same run as the
    module's (which ran an archive written by write_ssp), to the last bit."""
    from cosim.cli import run as run_cli
    from cosim.cli.main import build_parser

    # the session's FMUs stand for the ones `cosim run` would have built (not --no-build: that writes nothing)
    monkeypatch.setattr(run_cli, "_build_defaults", lambda *a, **k: None)

    work = tmp_path / "fmus"
    work.mkdir()
    for name in ("ArmPlant.fmu", "TSPDCController.fmu"):
        (work / name).write_bytes((fmu_dir / name).read_bytes())
    args = build_parser().parse_args(["run", "--fmus", str(work), "--t-end", str(T_END)])
    said = []
    run_cli.assemble(args, say=said.append)
    assert said == [f"wrote {work / SSD_NAME} and {work / 'SystemStructure.ssp'}"]
    moved = tmp_path / "elsewhere" / "arm.ssp"
    moved.parent.mkdir()
    (work / "SystemStructure.ssp").rename(moved)
    with zipfile.ZipFile(moved) as z:
        stop = etree.fromstring(z.read(SSD_NAME)).find("ssd:DefaultExperiment", NS).get("stopTime")
    assert float(stop) == T_END
    system = read_system(moved)
    assert system.parameters == {c: dict(v) for c, v in PAPER_START.items()}
    assert all(p.is_file() and moved.parent not in p.parents for p in system.components.values())
    again = run(system, 0.1, H, "jacobi")
    np.testing.assert_array_equal(again.column("plant.theta_arm"),
                                  in_process.column("plant.theta_arm")[:len(again.rows)])
