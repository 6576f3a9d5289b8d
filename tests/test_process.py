"""Process hygiene of ``cosim run`` and ``cosim compare``: signals to the parent (SIGINT, SIGTERM,
SIGHUP, SIGKILL), a killed or crashing child, a hung FMU, two runs into one folder, a full disk.

Each test has its own --out, holding a copy of one earlier result, and its own TMPDIR. After
each: that result byte for byte, no traceback on stderr, the documented exit status (1: the run
failed, 2: refused, 128 + signal: interrupted), no process of the test alive, nothing in TMPDIR,
and nothing of the run in --out but the result, failed-run/ and the lock file.
"""

from __future__ import annotations

import json
import os
import resource
import shutil
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import pytest

pytestmark = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="uses /proc and PR_SET_PDEATHSIG")

PROC_PLANT = '''
import os
import signal
import time

from pythonfmu import Fmi2Causality, Fmi2Slave, Fmi2Variability, Real

NAMES = ("theta_motor", "theta_gear", "theta_arm", "omega_motor", "omega_gear", "omega_arm")
KNOBS = ("delay", "hang_at", "hang_mode", "abort_at", "theta_arm_0")


class ProcPlant(Fmi2Slave):
    """ArmPlant's interface (what the loop uses) and knobs to misbehave: sleep ``delay`` s a step;
    hang in doStep from t >= hang_at (hang_mode 1: with SIGTERM blocked, as native code would be
    deaf to it); os.abort() from t >= abort_at (negative: never). Defaults from $PROC_PLANT, e.g.
    "delay=0.01,abort_at=0.05" (for compare, which cannot set them)."""

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.tau_in = 0.0
        self.x = [0.0, 0.0, 0.03, 0.0, 0.0, 0.0]
        self.delay, self.hang_at, self.hang_mode, self.abort_at, self.theta_arm_0 = 0.0, -1.0, 0.0, -1.0, 0.03
        for item in filter(None, os.environ.get("PROC_PLANT", "").split(",")):
            name, _, value = item.partition("=")
            setattr(self, name.strip(), float(value))
        self.register_variable(Real("tau_in", causality=Fmi2Causality.input, variability=Fmi2Variability.continuous))
        for i, n in enumerate(NAMES):
            self.register_variable(Real(n, causality=Fmi2Causality.output, variability=Fmi2Variability.continuous,
                                        getter=lambda i=i: self.x[i]))
        for n in KNOBS:
            self.register_variable(Real(n, causality=Fmi2Causality.parameter, variability=Fmi2Variability.tunable))

    def exit_initialization_mode(self):
        self.x[2] = self.theta_arm_0

    def do_step(self, t, h):
        if 0 <= self.abort_at <= t + 1e-12:
            os.abort()
        if 0 <= self.hang_at <= t + 1e-12:
            if self.hang_mode:
                signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGTERM})
            while True:
                time.sleep(3600)
        if self.delay > 0:
            time.sleep(self.delay)
        self.x[2] -= h * 0.01
        return True
'''


@pytest.fixture(scope="module")
def proc_plant(tmp_path_factory) -> Path:
    from pythonfmu.builder import FmuBuilder

    src = tmp_path_factory.mktemp("proc_plant") / "proc_plant.py"
    src.write_text(PROC_PLANT)
    sys.path.insert(0, str(src.parent))
    try:
        return Path(FmuBuilder.build_FMU(src, dest=src.parent))
    finally:
        sys.path.remove(str(src.parent))
        sys.modules.pop("proc_plant", None)


def _cosim(args, env, timeout=120) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "cosim", *map(str, args)], env=env, capture_output=True,
                          text=True, timeout=timeout, preexec_fn=_no_core)


def _no_core() -> None:
    resource.setrlimit(resource.RLIMIT_CORE, (0, 0))  # os.abort() in an FMU leaves no core file


@pytest.fixture(scope="module")
def previous(tmp_path_factory, fmu_dir) -> Path:
    """The result of a short run: a copy of it is in every test's --out, and must stay as it is."""
    folder = tmp_path_factory.mktemp("previous") / "out"
    tmp = folder.parent / "tmp"
    tmp.mkdir()
    r = _cosim(["run", "--no-build", "--fmus", fmu_dir, "--out", folder, "--t-end", "0.2", "--quiet"],
               env=dict(os.environ, TMPDIR=str(tmp)))
    assert r.returncode == 0, r.stderr
    (folder / ".lock").unlink()
    return folder


@dataclass
class Case:
    out: Path
    tmp: Path
    env: dict
    fmus: Path
    plant: Path
    previous: Path
    procs: list = field(default_factory=list)

    def start(self, *args, command="run", out=None) -> subprocess.Popen:
        """``cosim run`` with the misbehaving plant (``--set plant.…`` in ``args``), in its own session."""
        if command == "run":
            args = ("run", "--no-build", "--quiet", "--fmus", self.fmus, "--plant", self.plant,
                    "--out", out or self.out, *args)
        p = subprocess.Popen([sys.executable, "-m", "cosim", *map(str, args)], env=self.env,
                             start_new_session=True, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                             preexec_fn=_no_core)
        self.procs.append(p)
        return p

    def run(self, *args, out=None, timeout=120) -> subprocess.CompletedProcess:
        p = self.start(*args, out=out)
        stdout, stderr = p.communicate(timeout=timeout)
        return subprocess.CompletedProcess(p.args, p.returncode, stdout, stderr)

    def assert_previous_kept(self, out: Path | None = None) -> None:
        out = out or self.out
        for f in self.previous.iterdir():
            assert (out / f.name).read_bytes() == f.read_bytes(), f"{f.name} changed"

    def assert_nothing_left(self, out: Path | None = None) -> None:
        out = out or self.out
        deadline = time.monotonic() + 5
        while _alive_with(self.tmp) and time.monotonic() < deadline:
            time.sleep(0.05)
        assert _alive_with(self.tmp) == []
        assert sorted(os.listdir(self.tmp)) == []
        allowed = {".lock", "failed-run"} | {f.name for f in self.previous.iterdir()}
        assert {p.name for p in out.iterdir()} <= allowed


@pytest.fixture
def case(tmp_path, fmu_dir, proc_plant, previous):
    out = tmp_path / "out"
    shutil.copytree(previous, out)
    tmp = tmp_path / "tmp"
    tmp.mkdir()
    env = dict(os.environ, TMPDIR=str(tmp))
    env.pop("PROC_PLANT", None)
    c = Case(out, tmp, env, fmu_dir, proc_plant, previous)
    yield c
    for p in c.procs:  # a failed test must not leave its processes running
        if p.poll() is None:
            p.kill()
            p.wait()
    for pid in _alive_with(tmp):
        os.kill(pid, signal.SIGKILL)


def _stat(pid: int) -> list[str] | None:
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return None


def _gone(pid: int) -> bool:
    stat = _stat(pid)
    return stat is None or stat[0] in ("Z", "X")  # a zombie has ended (PID 1 may reap it late)


def _alive_with(tmp: Path) -> list[int]:
    """Live processes whose environment has TMPDIR=tmp: every process a test started."""
    marker = f"TMPDIR={tmp}".encode()
    pids = []
    for d in Path("/proc").glob("[0-9]*"):
        try:
            if marker in d.joinpath("environ").read_bytes().split(b"\0") and not _gone(int(d.name)):
                pids.append(int(d.name))
        except OSError:
            continue
    return pids


def _child_of(parent: subprocess.Popen, out: Path, timeout: float = 30.0) -> int:
    """The co-simulation child of ``parent``, once it has written rows into --out's staging folder."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        assert parent.poll() is None, parent.communicate()
        kids = [int(d.name) for d in Path("/proc").glob("[0-9]*")
                if (s := _stat(int(d.name))) and int(s[1]) == parent.pid and b"spawn_main" in _cmdline(d)]
        if kids and any(p.stat().st_size > 0 for p in out.glob(".run-*/rows.bin")):
            return kids[0]
        time.sleep(0.05)
    raise AssertionError("no co-simulation child with rows")


def _cmdline(d: Path) -> bytes:
    try:
        return d.joinpath("cmdline").read_bytes()
    except OSError:
        return b""


def _wait_gone(pid: int, seconds: float) -> float:
    t = time.monotonic()
    while not _gone(pid):
        assert time.monotonic() - t < seconds, f"process {pid} still alive after {seconds:g} s"
        time.sleep(0.02)
    return time.monotonic() - t


def _lines(stderr: str) -> list[str]:
    return [line for line in stderr.splitlines() if line.strip()]


def _failed_run(out: Path) -> tuple[int, str]:
    """Rows in failed-run/trajectory.partial.csv and the text of failed-run/error.txt."""
    folder = out / "failed-run"
    rows = len((folder / "trajectory.partial.csv").read_text().splitlines()) - 1
    return rows, (folder / "error.txt").read_text()


# -- signals to `cosim run` ---------------------------------------------------------------------

@pytest.mark.parametrize("sig, target, code", [
    (signal.SIGINT, "parent", 130),   # kill -INT <pid>
    (signal.SIGINT, "group", 130),    # Ctrl-C in a terminal: the whole foreground group
    (signal.SIGTERM, "parent", 143),
    (signal.SIGTERM, "group", 143),   # kill -TERM -<pgid>: the child flushes and leaves too
    (signal.SIGHUP, "group", 129),    # the terminal closed
], ids=["INT-parent", "INT-group", "TERM-parent", "TERM-group", "HUP-group"])
def test_a_signal_stops_the_child_and_keeps_both_results(case, sig, target, code):
    p = case.start("--t-end", "60", "--set", "plant.delay=0.001")
    child = _child_of(p, case.out)
    if target == "group":
        os.killpg(p.pid, sig)
    else:
        os.kill(p.pid, sig)
    _, stderr = p.communicate(timeout=15)
    _wait_gone(child, 5)
    assert p.returncode == code, stderr
    assert "Traceback" not in stderr
    lines = _lines(stderr)
    # the default design's loop is not certified: one warning line before the run (issue 13)
    assert lines[0].startswith("warning: the sampled loop is NOT certified"), stderr
    lines = lines[1:]
    assert len(lines) == 1 and lines[0].startswith(f"interrupted by {sig.name} at t = "), stderr
    assert "failed-run" in lines[0]
    case.assert_previous_kept()
    rows, error = _failed_run(case.out)
    assert rows > 0 and error.startswith(f"interrupted by {sig.name}")
    case.assert_nothing_left()


def test_sigkill_to_the_parent_takes_the_child_along_and_the_next_run_sweeps(case):
    p = case.start("--t-end", "60", "--set", "plant.delay=0.001")
    child = _child_of(p, case.out)
    os.kill(p.pid, signal.SIGKILL)
    p.wait(timeout=5)
    took = _wait_gone(child, 3)
    print(f"child gone {took:.3f} s after SIGKILL to the parent")
    case.assert_previous_kept()
    assert [d.name.startswith("cosim-run-") for d in case.tmp.iterdir()] == [True]  # nobody could remove it
    assert len(list(case.out.glob(".run-*"))) == 1
    # the next run into the same folder (with the same TMPDIR) removes what the killed one left
    r = case.run("--t-end", "0.05")
    assert r.returncode == 0, r.stderr
    assert not list(case.out.glob(".run-*"))
    case.assert_nothing_left()


def test_sigkill_to_the_child_is_a_crash_and_keeps_the_previous_results(case):
    p = case.start("--t-end", "60", "--set", "plant.delay=0.001")
    child = _child_of(p, case.out)
    os.kill(child, signal.SIGKILL)
    _, stderr = p.communicate(timeout=15)
    assert p.returncode == 1, stderr
    assert "Traceback" not in stderr and "killed (SIGKILL" in stderr
    assert "the previous results in" in stderr and "failed-run" in stderr
    case.assert_previous_kept()
    rows, error = _failed_run(case.out)
    assert rows > 0 and "killed (SIGKILL" in error
    case.assert_nothing_left()


# -- FMUs that hang or crash ----------------------------------------------------------------------

@pytest.mark.parametrize("mode", [0, 1], ids=["hangs", "hangs-deaf-to-SIGTERM"])
def test_a_hung_fmu_is_stopped_by_the_step_timeout(case, mode):
    t = time.monotonic()
    r = case.run("--t-end", "5", "--set", "plant.hang_at=0.05", "--set", f"plant.hang_mode={mode}",
                 "--step-timeout", "2")
    took = time.monotonic() - t
    assert r.returncode == 1, r.stderr
    assert "Traceback" not in r.stderr
    assert "no new row for 2 s (step timeout 2 s)" in r.stderr
    assert took < 15, took
    case.assert_previous_kept()
    rows, error = _failed_run(case.out)
    assert "no new row for 2 s" in error
    if mode == 0:  # the child could leave on SIGTERM with its rows flushed: every row is there
        assert rows == 50
    case.assert_nothing_left()


def test_an_fmu_that_aborts_is_a_crash_and_keeps_the_previous_results(case):
    r = case.run("--t-end", "5", "--set", "plant.abort_at=0.05")
    assert r.returncode == 1, r.stderr
    assert "Traceback" not in r.stderr and "crashed (signal SIGABRT)" in r.stderr
    case.assert_previous_kept()
    _, error = _failed_run(case.out)
    assert "SIGABRT" in error
    case.assert_nothing_left()


def test_a_newer_failed_run_replaces_an_older_one_and_a_complete_run_removes_it(case):
    assert case.run("--t-end", "5", "--set", "plant.abort_at=0.05").returncode == 1
    assert "SIGABRT" in _failed_run(case.out)[1]
    r = case.run("--t-end", "5", "--set", "plant.hang_at=0.02", "--step-timeout", "1")
    assert r.returncode == 1
    rows, error = _failed_run(case.out)
    assert "no new row" in error and "SIGABRT" not in error and rows == 20
    assert sorted(p.name for p in (case.out / "failed-run").iterdir()) == \
        ["error.txt", "summary.partial.json", "trajectory.partial.csv"]
    case.assert_previous_kept()
    r = case.run("--t-end", "0.1")
    assert r.returncode == 0, r.stderr
    assert not (case.out / "failed-run").exists()
    summary = json.loads((case.out / "summary.json").read_text())
    assert summary["steps"] == 100 and summary["error"] is None
    assert len((case.out / "trajectory.csv").read_text().splitlines()) == 1 + 101
    case.assert_nothing_left()


# -- two runs, one folder ---------------------------------------------------------------------------

def test_a_second_run_into_the_same_folder_is_refused(case):
    first = case.start("--t-end", "4", "--set", "plant.delay=0.001")  # long enough for the second to start
    _child_of(first, case.out)
    second = case.run("--t-end", "0.1")
    assert second.returncode == 2
    lines = _lines(second.stderr)  # the default design's loop is not certified: a warning first (issue 13)
    assert lines[0].startswith("warning: the sampled loop is NOT certified"), second.stderr
    assert lines[1:] == [f"error: --out {case.out}/ is in use by another process ({case.out}/.lock); "
                                     f"wait for it to finish or use another folder"]
    case.assert_previous_kept()  # the second run changed nothing, the first is not done
    _, stderr = first.communicate(timeout=60)
    assert first.returncode == 0, stderr
    summary = json.loads((case.out / "summary.json").read_text())
    assert summary["steps"] == 4000  # the first run's, whole
    assert len((case.out / "trajectory.csv").read_text().splitlines()) == 1 + 4001
    case.assert_nothing_left()


# -- a full disk ------------------------------------------------------------------------------------

@pytest.fixture
def small_disk(tmp_path):
    disk = tmp_path / "disk"
    disk.mkdir()
    done = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=2m", "tmpfs", str(disk)], capture_output=True,
                          text=True)
    if done.returncode != 0:
        pytest.skip(f"cannot mount a 2 MB tmpfs for a full disk: {done.stderr.strip() or done.returncode}")
    yield disk
    subprocess.run(["umount", "-l", str(disk)], check=False)


@pytest.mark.parametrize("t_end, what", [("3", "the CSV does not fit"), ("12", "the rows do not fit")])
def test_a_full_disk_keeps_the_previous_results(case, small_disk, t_end, what):
    out = small_disk / "out"
    shutil.copytree(case.previous, out)
    r = case.run("--t-end", t_end, out=out)
    assert r.returncode == 1, r.stderr
    assert "Traceback" not in r.stderr and "No space left on device" in r.stderr, r.stderr
    case.assert_previous_kept(out)
    error = (out / "failed-run" / "error.txt").read_text() if (out / "failed-run").exists() else ""
    assert error == "" or "No space left on device" in error
    case.assert_nothing_left(out)


# -- compare ------------------------------------------------------------------------------------------

@pytest.fixture
def compare_fmus(tmp_path, proc_plant, fmu_dir) -> Path:
    """--fmus for compare: the misbehaving plant as ArmPlant.fmu, the usual controller."""
    folder = tmp_path / "fmus"
    folder.mkdir()
    shutil.copy(proc_plant, folder / "ArmPlant.fmu")
    shutil.copy(fmu_dir / "TSPDCController.fmu", folder)
    return folder


def test_compare_interrupted_stops_its_child_and_leaves_no_folder(case, compare_fmus):
    case.env["PROC_PLANT"] = "delay=0.002"
    out = case.out.parent / "compare"
    p = case.start("compare", "--fmus", compare_fmus, "--steps", "", "--lqr-r", "1", "--t-end", "30",
                   "--out", out, "--quiet", command="compare")
    deadline = time.monotonic() + 60
    kids: list[int] = []
    while time.monotonic() < deadline:
        assert p.poll() is None, p.communicate()
        kids = [int(d.name) for d in Path("/proc").glob("[0-9]*")
                if (s := _stat(int(d.name))) and int(s[1]) == p.pid and b"spawn_main" in _cmdline(d)]
        if kids and any(f.stat().st_size > 0 for f in case.tmp.glob("cosim-run-*/rows.bin")):
            break
        time.sleep(0.05)
    assert kids, "compare started no co-simulation child"
    os.kill(p.pid, signal.SIGINT)
    _, stderr = p.communicate(timeout=15)
    _wait_gone(kids[0], 5)
    assert p.returncode == 130 and "Traceback" not in stderr, stderr
    case.assert_nothing_left()


def test_compare_with_a_crashing_fmu_leaves_no_folder(case, compare_fmus):
    case.env["PROC_PLANT"] = "abort_at=0.02"
    out = case.out.parent / "compare"
    p = case.start("compare", "--fmus", compare_fmus, "--steps", "", "--lqr-r", "1", "--t-end", "0.1",
                   "--out", out, "--quiet", command="compare")
    stdout, stderr = p.communicate(timeout=120)
    assert p.returncode == 0 and "Traceback" not in stderr, stderr
    report = json.loads((out / "compare.json").read_text())
    outcomes = [c["outcome"] for s in report["scenarios"] for c in s["controllers"].values()]
    assert outcomes and all("SIGABRT" in o for o in outcomes), outcomes
    case.assert_nothing_left()


def test_a_bad_step_timeout_is_refused_in_one_line(case):
    r = case.run("--t-end", "0.1", "--step-timeout", "-1")
    assert r.returncode == 2
    assert _lines(r.stderr) == ["error: --step-timeout must be in [0, 1e+06] s (0 = wait for ever), got -1.0"]
    case.assert_previous_kept()
    case.assert_nothing_left()
