"""Property: every subcommand given at least one bad option value or file ends with one ``error:``
line, no traceback, exit status 2, and the previous results byte-identical.

Hypothesis draws the command, one to three bad options (from extreme values and malformed
files) and leaves the rest at their defaults; ``main`` runs in this process, so each example
costs only the checks made before any design, build or run.
"""

from __future__ import annotations

import contextlib
import hashlib
import io
import json
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from cosim.cli.main import main

NUMBERS_BAD = ["nan", "inf", "-inf", "1e308", "-1e308", "1e-300", "-1", "abc", ""]

#: option -> bad values (file names are resolved in the fixture's folder, see ``_files``).
BAD = {
    "--step": ["0", "-1", "10", *NUMBERS_BAD],
    "--t-end": ["0", "-1", "1e-300", "nan", "inf", "1e308", "abc"],
    "--alpha": ["-1", "nan", "inf", "1e308", "x"],
    "--mu": ["-1", "nan", "1e308", "1e-300"],
    "--omega-max": ["0", "-1", "nan", "1e308"],
    "--delta-max": ["0", "-5", "inf", "1e308"],
    "--pole-radius": ["0", "-1", "nan", "1e308"],
    "--x0": ["1,2", "a,b,c,d,e,f", "0,0,1e300,0,0,0", "nan,0,0,0,0,0", "", "1,2,3,4,5,6,7"],
    "--params": ["@missing.json", "@binary.bin", "@list.json", "@negative.json", "@huge.json", "@unknown.json",
                 "@tiny.json"],
    "--solver": ["NOPE"],
    "--structure": ["paper17", ""],
    "--set": ["plant", "plant.J_arm", "plant.J_arm=abc", "plant.J_arm=nan", "=1", ".x=1", "plant.x=inf"],
    "--reference": ["@missing.csv", "@binary.bin", "@notime.csv", "@negtime.csv", "@decreasing.csv",
                    "@nanvalue.csv", "@empty.csv"],
    "--ordering": ["zigzag"],
    "--step-timeout": ["-1", "nan", "inf", "1e308"],
    "--tau-max": ["-1", "nan", "1e308"],
    "--max-wall": ["0", "-1", "nan"],
    "--lqr-alpha": ["-1", "nan", "1e308"],
    "--lqr-r": ["0", "-1", "nan", "1e308"],
    "--lqr-q": ["1,2", "1,1,1,1,1,-1", "nan,1,1,1,1,1", "1e308,1,1,1,1,1"],
    "--steps": ["abc", "1e308", "nan"],
}
DESIGN = ["--alpha", "--mu", "--omega-max", "--delta-max", "--pole-radius", "--x0", "--params", "--solver",
          "--structure"]
COMMANDS = {
    "design": DESIGN,
    "build": DESIGN,
    "simulate": [*DESIGN, "--t-end"],
    "run": [*DESIGN, "--step", "--t-end", "--set", "--reference", "--ordering", "--step-timeout"],
    "compare": [*DESIGN, "--step", "--t-end", "--tau-max", "--max-wall", "--lqr-alpha", "--lqr-r", "--lqr-q",
                "--steps"],
}
#: Where each command writes; the bad request must leave these as they were.
OUT = {"design": ["--out", "results/design.json"], "build": ["--out", "fmus"], "simulate": ["--out", "results"],
       "run": ["--out", "results", "--fmus", "fmus"], "compare": ["--out", "results"]}


def _files(root: Path) -> None:
    (root / "binary.bin").write_bytes(bytes(range(256)))
    (root / "list.json").write_text("[1, 2]")
    (root / "negative.json").write_text(json.dumps({"J_arm": -1.0}))
    (root / "huge.json").write_text(json.dumps({"k_gb1": 1e300}))
    (root / "tiny.json").write_text(json.dumps({"J_motor": 1e-300}))
    (root / "unknown.json").write_text(json.dumps({"J_elbow": 1.0}))
    (root / "notime.csv").write_text("t,theta_ref\n0,1\n")
    (root / "negtime.csv").write_text("time,theta_ref\n-1,0.1\n1,0.2\n")
    (root / "decreasing.csv").write_text("time,theta_ref\n0,0.1\n2,0.2\n1,0.3\n")
    (root / "nanvalue.csv").write_text("time,theta_ref\n0,nan\n")
    (root / "empty.csv").write_text("")
    # earlier results, as a user would have them
    (root / "results").mkdir()
    (root / "results" / "trajectory.csv").write_text('"time","plant.theta_arm"\n0.0,0.0349\n')
    (root / "results" / "summary.json").write_text('{"settling_time_s": 0.695}\n')
    (root / "results" / "design.json").write_text('{"format": "ts-pdc-design/1"}\n')
    (root / "fmus").mkdir()
    (root / "fmus" / "ArmPlant.fmu").write_bytes(b"PK\x05\x06" + bytes(18))
    (root / "fmus" / "TSPDCController.fmu").write_bytes(b"PK\x05\x06" + bytes(18))


def _tree(root: Path) -> dict[str, str]:
    return {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*")) if p.is_file()}


@pytest.fixture(scope="module")
def workdir(tmp_path_factory):
    root = tmp_path_factory.mktemp("cli_property")
    _files(root)
    return root


@st.composite
def requests(draw):
    command = draw(st.sampled_from(sorted(COMMANDS)))
    options = draw(st.lists(st.sampled_from(COMMANDS[command]), min_size=1, max_size=3, unique=True))
    return command, [(o, draw(st.sampled_from(BAD[o]))) for o in options]


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(request=requests())
def test_a_bad_request_is_one_error_line_and_destroys_nothing(workdir, request, monkeypatch):
    command, options = request
    monkeypatch.chdir(workdir)
    argv = [command, *OUT[command]]
    for option, value in options:
        argv += [option, value.replace("@", str(workdir) + "/", 1) if value.startswith("@") else value]
    if command == "run":
        argv += ["--t-end", "0.01"] if "--t-end" not in dict(options) else []
    before = _tree(workdir)
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            code = main(argv)
        except SystemExit as e:  # argparse's exit for a malformed option
            code = e.code
    errors = [line for line in err.getvalue().splitlines() if line.startswith("error:")]
    assert code == 2, (argv, code, err.getvalue()[-2000:])
    assert len(errors) == 1, (argv, err.getvalue())
    assert "Traceback" not in err.getvalue() + out.getvalue()
    assert _tree(workdir) == before, argv


def test_the_property_sees_every_option_of_every_command():
    for command, options in COMMANDS.items():
        assert set(options) <= set(BAD), command
        assert all(BAD[o] for o in options)
