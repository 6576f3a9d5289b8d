"""Campaigns (cosim sweep): spec errors with key and line, results equal to separate master runs,
resume after SIGKILL and Ctrl-C, failing cases, a changed spec refused, Dask's LocalCluster.

The native FMU pair is built once for the module (``fmus``) and shared by every campaign folder.
"""

from __future__ import annotations

import json
import logging
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from control_design.design import design_to_dict
from cosim.campaign.spec import CampaignError, line_of, make_cases, read_spec

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def design_file(tmp_path_factory, default_design) -> Path:
    path = tmp_path_factory.mktemp("design") / "design.json"
    path.write_text(json.dumps(design_to_dict(default_design)))
    return path


@pytest.fixture(scope="module")
def fmus(tmp_path_factory, design_file) -> Path:
    """The native pair (and the default design's controller FMU), built once for the module."""
    from cosim.campaign.executors import prepare

    folder = tmp_path_factory.mktemp("campaign_fmus")
    spec = _spec(tmp_path_factory.mktemp("seed"), design_file)
    prepare(spec, tmp_path_factory.mktemp("seed_out"), say=lambda *a: None, fmus=folder)
    return folder


def _spec(folder: Path, design_file: Path, body: str = "", sweep: str = "cases = 4\nt_end = 1.0\nseed = 3"):
    path = folder / "spec.toml"
    path.write_text(f"[sweep]\n{sweep}\n\n[controller]\ndesign = \"{design_file}\"\n\n{body}")
    return read_spec(path)


def _write(folder: Path, text: str) -> Path:
    path = folder / "spec.toml"
    path.write_text(text)
    return path


@pytest.mark.parametrize("text, key, line, words", [
    ("[sweep]\ncases = 2\n\n[parameters]\nJ_arm = { percent = 10 }\nJ_foo = { percent = 10 }\n",
     "parameters.J_foo", 6, "unknown plant parameter"),
    ("[sweep]\ncases = 2\n\n[parameters]\nd_gb = { percent = 150 }\n", "parameters.d_gb", 5, "non-physical"),
    ("[parameters]\nK_arm = { values = [] }\n", "parameters.K_arm.values", 2, "empty variation"),
    ("[parameters]\n\n[parameters.k_gb1]\nrange = [3.0, 1.0]\n", "parameters.k_gb1.range", 4, "empty variation"),
    ("[sweep]\nstep = []\n", "sweep.step", 2, "empty variation"),
    ("[sweep]\nseed = 1\ncasess = 3\n", "sweep.casess", 3, "unknown key"),
    ("[controller.design]\nalpha = -1.0\n", "controller.design.alpha", 2, "alpha must be >= 0"),
])
def test_spec_errors_name_the_key_and_its_line(tmp_path, text, key, line, words):
    with pytest.raises(CampaignError) as e:
        read_spec(_write(tmp_path, text))
    msg = str(e.value)
    assert f"line {line}: {key}:" in msg and words in msg and "\n" not in msg


def test_line_of_finds_keys_in_headers_and_inline_tables():
    text = '[sweep]\nseed = 1\n[parameters]\n"J_arm" = { percent = 5 }\n[parameters.K_arm]\npercent = 3\n'
    assert line_of(text, ("sweep", "seed")) == 2
    assert line_of(text, ("parameters", "J_arm", "percent")) == 4
    assert line_of(text, ("parameters", "K_arm", "percent")) == 6
    assert line_of(text, ("parameters", "K_arm")) == 5


def test_cases_are_deterministic_and_ids_stable(tmp_path, design_file):
    body = "[parameters]\nall = { percent = 20 }\nJ_arm = { percent = 10, sample = \"grid\", points = 2 }\n"
    a = make_cases(_spec(tmp_path, design_file, body))
    b = make_cases(_spec(tmp_path, design_file, body))
    assert [c.id for c in a] == [c.id for c in b] and len(a) == 8 and len({c.id for c in a}) == 8
    assert {round(c.params["J_arm"], 12) for c in a} == {round(13e-3 * 0.9, 12), round(13e-3 * 1.1, 12)}
    for c in a:  # every other parameter drawn within +-20 % of its nominal
        assert 0.8 * 20.0 <= c.params["k_gb1"] <= 1.2 * 20.0
    c = make_cases(_spec(tmp_path, design_file, body, sweep="cases = 4\nt_end = 1.0\nseed = 4"))
    assert {x.id for x in c}.isdisjoint({x.id for x in a})


def _reference_run(fmus: Path, case) -> dict:
    """The case as a separate cosim.master.loop.run: fresh FMU instances, the Python loop (not the
    compiled one), its rows as lists, figures from cosim.analysis.metrics.summarize."""
    import numpy as np

    from cosim.analysis.metrics import summarize
    from cosim.master.loop import run
    from cosim.master.system import System, connect_by_name

    comps = {"controller": fmus / "paper16" / "TSPDCControllerC.fmu", "plant": fmus / "ArmPlantC.fmu"}
    system = System(comps, connect_by_name(comps))
    r = run(system, case.t_end, case.step, case.ordering, native=False,
            start_values={"plant": {**case.params, **case.initial}, "controller": {"theta_ref": case.theta_ref}})
    assert r.error is None
    s = summarize(r.column("time"), r.column("plant.theta_arm"), r.column("plant.omega_arm"),
                  r.column("controller.tau_in"), case.theta_ref)
    s["in_region_fraction"] = float(np.mean(r.column("controller.in_region")[:-1]))
    return s


def test_sweep_equals_separate_runs_and_resumes_nothing(tmp_path, fmus, design_file):
    from cosim.campaign.executors import sweep
    from cosim.campaign.store import read_rows

    spec = _spec(tmp_path, design_file, "[parameters]\nall = { percent = 20 }\n")
    out = tmp_path / "out"
    first = sweep(spec, out, workers=2, progress=False, say=lambda *a: None, fmus=fmus)
    assert (first.total, first.ran, first.failed) == (4, 4, 0)
    rows = {r["id"]: r for r in read_rows(out)}
    for case in make_cases(spec):
        ref = _reference_run(fmus, case)
        row = rows[case.id]
        assert row["status"] == "ok" and json.loads(row["inputs"])["params"] == case.params
        assert row["settling_time_s"] == ref["settling_time_s"]
        assert row["peak_torque_Nm"] == ref["peak_torque_Nm"]
        assert row["final_error_rad"] == ref["final_arm_error_rad"]
        assert row["in_region_fraction"] == pytest.approx(ref["in_region_fraction"], abs=1e-15)
    again = sweep(spec, out, workers=2, progress=False, say=lambda *a: None, fmus=fmus)
    assert (again.skipped, again.ran) == (4, 0)


def test_failing_case_is_recorded_and_the_sweep_goes_on(tmp_path, fmus, design_file):
    from cosim.campaign.executors import sweep
    from cosim.campaign.store import read_rows

    # Jacobi: the one-step-delay loop of the default design diverges at these steps, the plant's doStep fails
    spec = _spec(tmp_path, design_file, "",
                 sweep='t_end = 1.0\nstep = [1e-3, 2e-3]\nordering = ["gauss-seidel", "jacobi"]')
    out = tmp_path / "out"
    outcome = sweep(spec, out, workers=1, progress=False, say=lambda *a: None, fmus=fmus)
    rows = {(r["step"], r["ordering"]): r for r in read_rows(out)}
    assert outcome.ran == 4 and outcome.failed == 2
    for step in (1e-3, 2e-3):
        bad = rows[(step, "jacobi")]
        assert bad["status"] == "failed" and "doStep" in bad["error"] and "integration failed" in bad["error"]
    # the case after a failure (one worker, case order) ran on FMUs loaded afresh: a separate run's result
    after = next(c for c in make_cases(spec) if (c.step, c.ordering) == (2e-3, "gauss-seidel"))
    assert rows[(2e-3, "gauss-seidel")]["status"] == "ok"
    assert rows[(2e-3, "gauss-seidel")]["settling_time_s"] == _reference_run(fmus, after)["settling_time_s"]


def test_changed_spec_is_refused_and_cli_writes_the_report(tmp_path, fmus, design_file, capsys):
    from cosim.cli.main import main

    _spec(tmp_path, design_file, "[parameters]\nJ_arm = { values = [0.012, 0.014] }\n", sweep="t_end = 1.0")
    out = tmp_path / "out"
    args = ["sweep", str(tmp_path / "spec.toml"), "--out", str(out), "--fmus", str(fmus), "--quiet", "--workers", "1"]
    assert main(args) == 0
    # --quiet keeps exactly the summary line
    (line,) = capsys.readouterr().out.splitlines()
    assert line.startswith("2 cases: 0 already done, 2 run now (0 failed) in ") and line.endswith(" s")
    assert {"cases.csv", "cases.parquet", "report.md", "histograms.png", "worst_trajectory.png"} <= \
        {p.name for p in out.iterdir()}
    import pyarrow.parquet as pq

    assert pq.read_table(out / "cases.parquet").num_rows == 2
    assert "pass rate: 2/2" in (out / "report.md").read_text()
    (tmp_path / "spec.toml").write_text((tmp_path / "spec.toml").read_text().replace("0.014", "0.015"))
    capsys.readouterr()
    assert main(args) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and "another spec" in err and len(err.strip().splitlines()) == 1


def test_resume_after_sigkill_of_a_worker_and_ctrl_c(tmp_path, fmus, design_file):
    """A worker killed mid-sweep: its case is run again, nothing else twice; Ctrl-C then stops the
    sweep with what finished committed, and the resumed sweep runs only the missing cases."""
    from cosim.campaign.store import read_rows

    _spec(tmp_path, design_file, "[parameters]\nall = { percent = 20 }\n",
          sweep="cases = 40\nt_end = 3.0\nstep = 2e-4")
    out, trace = tmp_path / "out", tmp_path / "trace.txt"
    args = [sys.executable, "-m", "cosim", "sweep", str(tmp_path / "spec.toml"), "--out", str(out),
            "--fmus", str(fmus), "--workers", "2", "--no-plots"]
    env = {**os.environ, "PYTHONPATH": str(ROOT), "COSIM_CAMPAIGN_TRACE": str(trace)}

    def lines():
        return [ln.split() for ln in trace.read_text().splitlines()] if trace.exists() else []

    def wait_for(n_done: int, proc) -> None:
        deadline = time.monotonic() + 60
        while sum(w == "done" for _, w, _ in lines()) < n_done:
            assert proc.poll() is None and time.monotonic() < deadline, "the sweep did not get that far"
            time.sleep(0.02)

    proc = subprocess.Popen(args, env=env, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        wait_for(4, proc)
        victim = None
        while victim is None:  # a worker in the middle of a case (not between two)
            running = {}
            for pid, what, cid in lines():
                running[pid] = cid if what == "start" else None
            victim = next((pid for pid, cid in running.items() if cid is not None), None)
        first_pool = {pid for pid, _, _ in lines()}
        os.kill(int(victim), signal.SIGKILL)
        wait_for(16, proc)
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 130 and "run the same command to resume" in err
    before = lines()
    kept = {r["id"] for r in read_rows(out)}
    assert 10 <= len(kept) < 40
    # A case may finish twice only when the first time was in the pool the kill broke (its result
    # died with that pool: the cases in flight, at most 2 workers x 2 tasks x 4 cases, are run again)
    finishes: dict[str, list[str]] = {}
    for pid, what, cid in before:
        if what == "done":
            finishes.setdefault(cid, []).append(pid)
    twice = {cid: pids for cid, pids in finishes.items() if len(pids) > 1}
    assert all(len(pids) == 2 and pids[0] in first_pool for pids in twice.values()), twice
    assert len(twice) <= 16
    by_survivors = [cid for pid, what, cid in before if what == "done" and pid != victim]
    last_what, killed_case = [(what, cid) for pid, what, cid in before if pid == victim][-1]
    if last_what == "start":  # killed in the middle of that case: it was run again
        assert killed_case in by_survivors, "the killed worker's case was not run again"

    r = subprocess.run(args, env=env, cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    resumed = [cid for _, what, cid in lines()[len(before):] if what == "start"]
    assert not set(resumed) & kept, "the resumed sweep ran a case that was committed"
    assert len(resumed) == len(set(resumed)) == 40 - len(kept)
    rows = read_rows(out)
    assert len(rows) == 40 and all(r["status"] == "ok" for r in rows)


def test_local_cluster_equals_local_run(tmp_path, fmus, design_file):
    from distributed import LocalCluster

    from cosim.campaign.executors import DaskExecutor, prepare, sweep
    from cosim.campaign.store import read_rows
    from cosim.campaign.worker import Worker

    spec = _spec(tmp_path, design_file, "[parameters]\nall = { percent = 20 }\n")
    dask_out = tmp_path / "dask"
    config = prepare(spec, dask_out, say=lambda *a: None, fmus=fmus)
    worker = Worker(config)  # the local executor's worker, in this process
    try:
        local = {c.id: worker.run(c) for c in make_cases(spec)}
    finally:
        worker.close()
    with LocalCluster(n_workers=2, processes=True, host="127.0.0.1", threads_per_worker=1,
                      dashboard_address=None, silence_logs=logging.CRITICAL) as cluster:
        executor = DaskExecutor(config, cluster=cluster)
        try:
            assert executor.workers == 2
            outcome = sweep(spec, dask_out, progress=False, executor=executor)
        finally:
            executor.close()
    assert outcome.ran == 4
    keys = ("settling_time_s", "peak_torque_Nm", "final_error_rad", "in_region_fraction", "status")
    a = {i: tuple(r[k] for k in keys) for i, r in local.items()}
    b = {r["id"]: tuple(r[k] for k in keys) for r in read_rows(dask_out)}
    assert a == b and all(math.isfinite(v[0]) for v in a.values())


def test_remote_scheduler_without_tls_is_refused_and_unreachable_named(tmp_path, fmus, design_file):
    from cosim.campaign.executors import check_scheduler
    from cosim.cli.main import main

    with pytest.raises(CampaignError, match="without TLS"):
        check_scheduler("tcp://10.1.2.3:8786", insecure=False)
    check_scheduler("tcp://10.1.2.3:8786", insecure=True)
    check_scheduler("tcp://127.0.0.1:8786", insecure=False)
    check_scheduler("tls://sched.example.org:8786", insecure=False)
    _spec(tmp_path, design_file, "[executor]\nscheduler = \"tcp://127.0.0.1:9\"\ntimeout_s = 1.0\n",
          sweep="t_end = 0.1")
    assert main(["sweep", str(tmp_path / "spec.toml"), "--out", str(tmp_path / "o1"), "--fmus", str(fmus),
                 "--scheduler", "tcp://10.1.2.3:8786", "--quiet"]) == 2
    t = time.monotonic()
    with pytest.raises(CampaignError) as e:
        from cosim.campaign.executors import sweep

        sweep(read_spec(tmp_path / "spec.toml"), tmp_path / "o2", progress=False, say=lambda *a: None, fmus=fmus)
    assert "line 8: executor.scheduler:" in str(e.value) and "cannot reach" in str(e.value)
    assert time.monotonic() - t < 30


def test_docs_example_parses_and_runs(tmp_path, fmus, default_design):
    import re

    from cosim.campaign.executors import sweep

    example = (ROOT / "docs" / "examples" / "sweep.toml").read_text()
    section = (ROOT / "docs" / "cosim.md").read_text().split("## Campaigns", 1)[1]
    shown = re.search(r"```toml\n(.*?)```", section, re.S).group(1)
    assert example.endswith(shown) and example[:-len(shown)].lstrip("#").strip(), "docs/cosim.md shows another spec"
    spec = read_spec(ROOT / "docs" / "examples" / "sweep.toml")
    cases = make_cases(spec)
    assert len(cases) == 16 and spec.design == {"alpha": 3.0, "mu": 10.0}
    out = tmp_path / "out"
    out.mkdir()
    # the example's design options are the defaults: give it the default design instead of solving again
    (out / "design.json").write_text(json.dumps(design_to_dict(default_design)))
    outcome = sweep(spec, out, workers=2, progress=False, say=lambda *a: None, fmus=fmus)
    assert outcome.ran == 16 and outcome.failed == 0


def test_optimize_writes_a_verified_best_design_and_the_held_out_comparison(tmp_path, fmus):
    from control_design.design import load_design
    from cosim.campaign.optimize import Objective, cost, split
    from cosim.campaign.worker import Worker, init_process
    from cosim.cli.main import main

    path = _write(tmp_path, "[sweep]\ncases = 4\nseed = 5\nt_end = 1.0\n\n[parameters]\nall = { percent = 10 }\n\n"
                  "[controller.design]\nstructure = \"reduced4\"\n\n[criteria]\npeak_torque_max_Nm = 10.0\n\n"
                  "[optimize]\nbounds = { alpha = [2.0, 4.0] }\nholdout = 0.5\npopsize = 1\nmaxiter = 0\nseed = 1\n")
    # (popsize 1 of 1 variable: scipy's smallest population, 5 designs; maxiter 0: that generation only)
    out = tmp_path / "out"
    assert main(["optimize", str(path), "--out", str(out), "--fmus", str(fmus), "--workers", "2", "--quiet"]) == 0
    summary = json.loads((out / "optimize.json").read_text())
    best = load_design(out / "best_design.json")  # re-verified
    assert best.ts.structure == "reduced4" and 2.0 <= best.options.alpha <= 4.0
    assert (out / "convergence.png").stat().st_size > 0 and summary["generations"] >= 1
    # the tuning cost, evaluated again here in-process, is the one the workers reported for the best
    spec = read_spec(path)
    tuning, held = split(make_cases(spec), 0.5, 1)
    assert len(tuning) == len(held) == 2
    from cosim.campaign.executors import prepare

    config = prepare(spec, out, say=lambda *a: None, structures=["reduced4"], fmus=fmus)
    init_process(config)
    objective = Objective(dict(spec.design), ("alpha",), ("reduced4",), config.design["params"], tuple(tuning),
                          spec.t_end, 10.0)
    assert objective([best.options.alpha]) == pytest.approx(summary["tuning_cost_s"], abs=1e-12)
    worker = Worker(config)
    try:
        default = cost([worker.run(c) for c in held], spec.t_end, 10.0)
    finally:
        worker.close()
    assert default == pytest.approx(summary["held_out"]["default_cost_s"], abs=1e-12)


def test_optimize_decodes_bounds_structures_and_choices(tmp_path, design_file):
    from cosim.campaign.optimize import Objective, read_settings

    spec = _spec(tmp_path, design_file, '[optimize]\nbounds = { alpha = [1.0, 4.0] }\nstructures = ["paper16", '
                 '"reduced4"]\nchoices = { relaxed = [false, true] }\n')
    s = read_settings(spec)
    objective = Objective({"mu": 10.0}, tuple(s["bounds"]), s["structures"], {}, (), 1.0, 10.0, s["choices"])
    assert objective.options([2.5, 1.7, 0.2]) == {"mu": 10.0, "alpha": 2.5, "structure": "reduced4", "relaxed": False}
    assert objective.options([2.5, 0.3, 2.0])["relaxed"] is True  # the upper bound itself: the last value
    bad = _spec(tmp_path, design_file, "[optimize]\nchoices = { alpha = [1, 2] }\nbounds = { alpha = [1.0, 2.0] }\n")
    with pytest.raises(CampaignError, match=r"line 10: optimize\.choices\.alpha: searched already"):
        read_settings(bad)


def test_certified_covers_the_design_plant_or_its_parameter_box(default_design):
    """The certified column: the nominal design covers only its own plant; a box design every
    plant of its box (ArmParams inside the box, checked independently here) and none outside."""
    from dataclasses import replace

    from control_design.conditions import DesignOptions
    from control_design.scenario import PAPER_X0
    from control_design.synthesis import synthesize
    from control_design.tsmodel import Region
    from control_design.uncertain import build_uncertain_model, parse_uncertain
    from cosim.campaign.spec import Case
    from cosim.campaign.worker import certified

    names = ("theta_motor", "theta_gear", "theta_arm", "omega_motor", "omega_gear", "omega_arm")
    initial = {f"{n}_0": v for n, v in zip(names, PAPER_X0)}

    def case(design, **scale):
        params = {k: v * scale.get(k, 1.0) for k, v in design["params"].items()}
        return Case("x", 0, params, initial, ((0.0, 0.0),), 1e-3, "gauss-seidel", 3.0)

    nominal = design_to_dict(default_design)
    assert certified(nominal, case(nominal)) is True
    assert certified(nominal, case(nominal, d_arm=1.1)) is None
    far = Case("x", 0, nominal["params"], {**initial, "theta_arm_0": 3.0}, ((0.0, 0.0),), 1e-3, "gauss-seidel", 3.0)
    assert certified(nominal, far) is False  # outside the ellipsoid

    params = default_design.ts.params
    box = parse_uncertain("d_arm=20%", params)
    ts = build_uncertain_model(params, "reduced4", Region(0.5, 2.0), box)
    robust = design_to_dict(synthesize(ts, DesignOptions(alpha=1.0, mu=10.0)))
    for s, inside in ((1.15, True), (0.85, True), (1.25, False)):
        assert box.contains(replace(params, d_arm=params.d_arm * s)) is inside
        assert certified(robust, case(robust, d_arm=s)) is (True if inside else None)
    assert certified(robust, case(robust, J_arm=1.05)) is None  # J_arm is not in the box


def test_a_setpoint_schedule_equals_the_master_run_with_that_schedule(tmp_path, fmus, design_file):
    """A case with a set-point schedule: the row equals a separate loop.run with the same schedule
    (Python loop, fresh FMUs), and the schedule really moved the arm (final error to the last set-point)."""
    import numpy as np

    from cosim.analysis.metrics import summarize
    from cosim.campaign.executors import sweep
    from cosim.campaign.store import read_rows
    from cosim.master.loop import Schedule, run
    from cosim.master.system import System, connect_by_name

    spec = _spec(tmp_path, design_file, "[setpoints]\nschedules = [[[0.0, 0.0], [0.2, 0.01]]]\n",
                 sweep="cases = 1\nt_end = 1.5\nseed = 5")
    out = tmp_path / "out"
    assert sweep(spec, out, workers=1, progress=False, say=lambda *a: None, fmus=fmus).ran == 1
    (row,) = read_rows(out)
    (case,) = make_cases(spec)
    assert case.setpoints == ((0.0, 0.0), (0.2, 0.01))
    comps = {"controller": fmus / "paper16" / "TSPDCControllerC.fmu", "plant": fmus / "ArmPlantC.fmu"}
    r = run(System(comps, connect_by_name(comps)), case.t_end, case.step, case.ordering, native=False,
            start_values={"plant": {**case.params, **case.initial}},
            schedule=Schedule((0.0, 0.2), ("controller.theta_ref",), ((0.0,), (0.01,))))
    assert r.error is None
    theta = r.column("plant.theta_arm")
    s = summarize(r.column("time"), theta, r.column("plant.omega_arm"), r.column("controller.tau_in"), 0.01)
    assert row["status"] == "ok"
    assert row["peak_torque_Nm"] == s["peak_torque_Nm"]
    assert row["final_error_rad"] == s["final_arm_error_rad"]
    assert abs(theta[-1] - 0.01) < 1e-3 and np.max(np.abs(theta[: int(0.2 / case.step)])) < 0.05
    assert row["certified"] is None  # a schedule of several set-points: no one ellipsoid covers it


def test_a_design_per_case_equals_cosim_run_designing_for_that_plant(tmp_path, fmus):
    """redesign = true: the case's controller is designed for its own plant. Held to `cosim run` (a
    separate process: the CLI's design for --params, the pythonfmu pair, the plant set to the same
    parameters), which must give the same settling time and peak torque."""
    from cosim.campaign.executors import sweep
    from cosim.campaign.store import read_rows

    path = _write(tmp_path, "[sweep]\ncases = 1\nt_end = 1.0\nseed = 9\n\n[parameters]\nJ_arm = { percent = 20 }\n"
                  "K_arm = { percent = 20 }\n\n[controller]\nredesign = true\n[controller.design]\n"
                  "structure = \"reduced4\"\nalpha = 1.0\nmu = 10.0\n")
    spec = read_spec(path)
    out = tmp_path / "out"
    assert sweep(spec, out, workers=1, progress=False, say=lambda *a: None, fmus=fmus).ran == 1
    (row,) = read_rows(out)
    (case,) = make_cases(spec)
    assert row["status"] == "ok", row["error"]
    params = tmp_path / "params.json"
    params.write_text(json.dumps(case.params))
    sets = [a for k, v in case.params.items() for a in ("--set", f"plant.{k}={v!r}")]
    proc = subprocess.run([sys.executable, "-m", "cosim", "run", "--params", str(params), *sets,
                           "--structure", "reduced4", "--alpha", "1", "--mu", "10", "--t-end", "1",
                           "--fmus", str(tmp_path / "cli_fmus"), "--out", str(tmp_path / "cli_out")],
                          capture_output=True, text=True, cwd=tmp_path,
                          env={**os.environ, "PYTHONPATH": str(ROOT)})
    assert proc.returncode == 0, proc.stderr
    summary = json.loads((tmp_path / "cli_out" / "summary.json").read_text())
    assert row["settling_time_s"] == summary["settling_time_s"]
    assert row["peak_torque_Nm"] == pytest.approx(summary["peak_torque_Nm"], rel=1e-9)
