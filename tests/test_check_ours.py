"""Our own five FMUs pass ``cosim check --strict``: ArmPlant, TSPDCController (pythonfmu, session
fixtures), ArmPlantC, TSPDCControllerC (the shared C layer) and ArmLoop (the C pair in closed loop).

One command line checks all five (``--jobs 2``) and writes JSON and JUnit XML, so the machine
outputs are also tested on real FMUs; the state row of ArmLoop is SKIP (the container cannot get
or set its state), every other row PASS, or INFO for the pythonfmu binaries that need libpython (binary
and load rows), and WARN on their wrong-state row (pythonfmu does not refuse fmi2DoStep before initialization).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path
from xml.etree import ElementTree

import pytest

from cosim.check.battery import CHECKS, INFO, PASS, SKIP, WARN

ROOT = Path(__file__).resolve().parents[1]
CHECK_NAMES = [name for name, _, _ in CHECKS]


@pytest.fixture(scope="module")
def ours(tmp_path_factory, plant_path, controller_path, default_design) -> list[Path]:
    from control_design.design import design_to_dict
    from cosim.build.closed_loop import build_closed_loop
    from cosim.build.native import build_c_controller, build_c_plant

    out = tmp_path_factory.mktemp("ours")
    c_plant = build_c_plant(out, python_fmu=plant_path)
    c_controller = build_c_controller(design_to_dict(default_design), out, python_fmu=controller_path)
    loop = build_closed_loop(c_plant, c_controller, tmp_path_factory.mktemp("ours_loop"))
    return [plant_path, controller_path, c_plant, c_controller, loop]


def test_our_fmus_pass_strict(ours, tmp_path):
    junit = tmp_path / "check.xml"
    proc = subprocess.run([sys.executable, "-m", "cosim", "check", "--strict", "--jobs", "2", "--format", "json",
                           "--junit", str(junit), *map(str, ours)], capture_output=True, text=True, cwd=ROOT,
                          env={**os.environ, "PYTHONPATH": str(ROOT)}, timeout=300)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    records = json.loads(proc.stdout)
    assert [(d["fmu"], d["check"]) for d in records] == [(str(f), n) for f in ours for n in CHECK_NAMES]
    got = {(Path(d["fmu"]).stem, d["check"]): d["status"] for d in records}
    expected = {(f.stem, n): PASS for f in ours for n in CHECK_NAMES}
    for python_fmu in ("ArmPlant", "TSPDCController"):
        expected[(python_fmu, "binary")] = expected[(python_fmu, "load")] = INFO  # loaded with libpython
        # pythonfmu's fmi2DoStep before initialization returns fmi2Discard, not fmi2Error: legal, a WARN
        expected[(python_fmu, "wrong state")] = WARN
    expected[("ArmLoop", "state")] = SKIP
    assert got == expected, [d for d in records if d["status"] != expected[(Path(d["fmu"]).stem, d["check"])]]
    root = ElementTree.parse(junit).getroot()
    assert (root.get("tests"), root.get("failures"), root.get("skipped")) == (str(len(records)), "0", "1")
