"""`python -m cosim build`: builds both FMUs from a design file, refuses bad design files."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest
from fmpy import read_model_description

from control_design.design import save_design


def cosim(*args, cwd):
    return subprocess.run([sys.executable, "-m", "cosim", *map(str, args)], cwd=cwd, capture_output=True,
                          text=True, timeout=300)


@pytest.fixture(scope="module")
def design_file(tmp_path_factory, default_design):
    path = tmp_path_factory.mktemp("design") / "design.json"
    save_design(default_design, path)
    return path


def test_build_from_a_design_file(design_file, default_design, tmp_path):
    r = cosim("build", "--design", design_file, "--out", tmp_path / "f", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    md = read_model_description(str(tmp_path / "f" / "TSPDCController.fmu"))
    starts = {v.name: float(v.start) for v in md.modelVariables if v.name.startswith("K[")}
    assert starts["K[9,3]"] == default_design.K[8, 2]
    assert (tmp_path / "f" / "ArmPlant.fmu").stat().st_size > 100_000


def _bad_files(design_file, tmp_path):
    data = json.loads(design_file.read_text())
    broken = dict(data, gains=[[-g for g in row] for row in data["gains"]], verification={"verified": True})
    shape = dict(data, gains=data["gains"][:3])
    files = {"missing": (tmp_path / "nope.json", "not found"),
             "not json": (tmp_path / "bad.json", "not valid JSON"),
             "wrong shape": (tmp_path / "shape.json", "gains must be 16x6"),
             "fails verification": (tmp_path / "unverified.json", "fails verification")}
    files["not json"][0].write_text("{oops")
    files["wrong shape"][0].write_text(json.dumps(shape))
    files["fails verification"][0].write_text(json.dumps(broken))
    return files


def test_bad_design_files_are_refused_in_one_line(design_file, tmp_path):
    for label, (path, fragment) in _bad_files(design_file, tmp_path).items():
        r = cosim("build", "--design", path, "--out", tmp_path / "out", cwd=tmp_path)
        lines = r.stderr.strip().splitlines()
        assert r.returncode == 2 and len(lines) == 1 and lines[0].startswith("error:"), (label, r.stderr)
        assert fragment in lines[0], (label, lines[0])
        assert not (tmp_path / "out" / "TSPDCController.fmu").exists()


def test_concurrent_builds_into_one_folder_wait_and_a_reader_never_sees_half_an_fmu(design_file, tmp_path):
    import time
    import zipfile

    out = tmp_path / "fmus"
    procs = [subprocess.Popen([sys.executable, "-m", "cosim", "build", "--design", str(design_file), "--out", str(out)],
                              cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
             for _ in range(3)]
    seen = 0
    while any(p.poll() is None for p in procs):
        for fmu in out.glob("*.fmu"):  # every name that exists is a whole archive
            with zipfile.ZipFile(fmu) as z:
                assert z.testzip() is None
            seen += 1
        time.sleep(0.02)
    for p in procs:
        _, err = p.communicate()
        assert p.returncode == 0 and "Traceback" not in err, err
    assert seen > 0
    assert sorted(f.name for f in out.iterdir()) == [".lock", "ArmPlant.fmu", "TSPDCController.fmu"]
