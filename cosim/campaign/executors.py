"""Where the cases run: local worker processes (the default) or a Dask distributed cluster.

Both executors take cases and yield their rows as they finish (:meth:`LocalExecutor.run`,
:meth:`DaskExecutor.run`); :func:`sweep` commits what has finished every
:data:`~cosim.campaign.store.COMMIT_EVERY_S` and draws the progress bar. Every worker loads the
FMUs once (:mod:`cosim.campaign.worker`). A local worker that dies (a crashed FMU, SIGKILL) breaks
its pool: the cases that were in flight are run again one at a time in a new pool, and the one
that kills a worker on its own is recorded as failed; the sweep goes on. On Dask, a case whose
worker dies is retried by the scheduler and recorded as failed when it keeps killing workers.
"""

from __future__ import annotations

import dataclasses
import ipaddress
import json
import math
import multiprocessing
import os
import signal
import sys
import threading
import time
from collections import deque
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass
from pathlib import Path
from urllib.parse import urlsplit

from cosim.campaign import store as store_mod
from cosim.campaign.spec import CampaignError, Case, Spec, make_cases
from cosim.campaign.worker import WorkerConfig, call_with, init_process, run_chunk, run_chunk_in_process

#: Tasks in flight per worker (enough to keep each busy while its results travel back).
IN_FLIGHT_PER_WORKER = 2
#: The most cases in one local task: a killed worker loses at most the results of its chunks in flight.
LOCAL_CHUNK = 4
#: The most cases in one Dask task.
MAX_CHUNK = 16


def _ignore_sigint(config: WorkerConfig) -> None:
    """A local worker's initializer: Ctrl-C is the parent's to handle (it stops the pool)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    init_process(config)


class LocalExecutor:
    """``workers`` local worker processes (default: the CPUs this process may use)."""

    def __init__(self, config: WorkerConfig, workers: int | None = None, designs: bool = False):
        self.config = config
        self.workers = workers or len(os.sched_getaffinity(0))
        self.designs = designs or config.redesign  # the workers solve designs: cvxpy preloaded
        self._pool: ProcessPoolExecutor | None = None

    def _new_pool(self) -> ProcessPoolExecutor:
        if self._pool is not None:
            self._pool.shutdown(wait=False, cancel_futures=True)
        self._pool = ProcessPoolExecutor(self.workers, mp_context=_context(self.designs),
                                         initializer=_ignore_sigint, initargs=(self.config,))
        return self._pool

    def run(self, cases: list[Case], design: dict | None = None, trajectory: bool = False):
        """Yield the row of each case as it finishes (any order). A task is a chunk of up to
        :data:`LOCAL_CHUNK` cases (a task costs the pool ~1 ms of pickling and wake-ups: a chunk
        spreads it), fewer when there are few cases per worker."""
        size = max(1, min(LOCAL_CHUNK, len(cases) // (self.workers * 8)))
        queue = deque(tuple(cases[k:k + size]) for k in range(0, len(cases), size))
        suspects: deque = deque()
        pool = self._pool or self._new_pool()
        while queue or suspects:
            alone = bool(suspects)  # after a broken pool: its cases one at a time
            source = suspects if alone else queue
            limit = 1 if alone else self.workers * IN_FLIGHT_PER_WORKER
            futures: dict = {}
            broken = False
            while (source or futures) and not broken:
                while source and len(futures) < limit:
                    chunk = source.popleft()
                    futures[pool.submit(run_chunk_in_process, chunk, design, trajectory)] = chunk
                done, _ = wait(futures, return_when=FIRST_COMPLETED)
                for f in done:
                    chunk = futures.pop(f)
                    try:
                        yield from f.result()
                    except BrokenProcessPool:
                        broken = True
                        if alone:
                            yield _died(chunk[0])
                        else:
                            suspects.extend((c,) for c in chunk)
                if broken:
                    for f, chunk in futures.items():
                        if f.done() and f.exception() is None:
                            yield from f.result()
                        elif alone:
                            source.appendleft(chunk)
                        else:
                            suspects.extend((c,) for c in chunk)
                    pool = self._new_pool()
                if alone and not broken:
                    break  # one suspect done: back to the queue's pace if it has no more

    def map(self, fn, items):
        """A map-like callable over the pool (scipy's ``workers=``): ``fn`` must be picklable."""
        pool = self._pool or self._new_pool()
        return list(pool.map(fn, items))

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=True, cancel_futures=True)
            self._pool = None


def _context(designs: bool = False):
    """fork when this process runs one thread only: the workers start at once with the modules it has
    imported (a fresh interpreter importing them costs ~0.3 s, a third of a 200-case sweep on two
    workers). Otherwise forkserver: workers forked from a clean server process (no threads of the
    parent, e.g. a Dask client's, are inherited) that has imported the worker's modules once, so a pool
    made again after a worker died starts at once; with ``designs`` the synthesis (cvxpy: seconds to
    import) too, once for all workers. The preload applies when this process starts its server, at its
    first pool."""
    if threading.active_count() == 1 and "fork" in multiprocessing.get_all_start_methods():
        return multiprocessing.get_context("fork")
    ctx = multiprocessing.get_context("forkserver")
    ctx.set_forkserver_preload(["cosim.campaign.worker", "cosim.master.loop", "numpy"]
                               + (["control_design.synthesis"] if designs else []))
    return ctx


def _died(case: Case) -> dict:
    return {"id": case.id, "status": "failed", "certified": None, "wall_time_s": None,
            "error": "the worker process died running this case (a crashed FMU or a killed process); "
                     "it died again when run alone"}


LOOPBACK_NAMES = ("localhost", "localhost.localdomain")


def check_scheduler(address: str, insecure: bool) -> None:
    """Refuse a remote scheduler reached without TLS unless ``insecure`` (CampaignError: one line)."""
    parts = urlsplit(address if "://" in address else f"tcp://{address}")
    if parts.scheme not in ("tcp", "tls") or not parts.hostname or parts.port is None:
        raise CampaignError(f"--scheduler {address}: need tcp://HOST:PORT or tls://HOST:PORT")
    host = parts.hostname
    try:
        loopback = ipaddress.ip_address(host).is_loopback
    except ValueError:
        loopback = host in LOOPBACK_NAMES
    if parts.scheme == "tcp" and not loopback and not insecure:
        raise CampaignError(f"--scheduler {address}: a remote scheduler without TLS (tcp://) sends the cases and the "
                            "FMUs unencrypted and unauthenticated; use tls:// with a Dask security configuration, "
                            "or say --insecure")


class DaskExecutor:
    """Cases as tasks of a Dask distributed cluster: an existing scheduler (``address``) or a
    :class:`distributed.LocalCluster` (``cluster``)."""

    def __init__(self, config: WorkerConfig, address: str | None = None, cluster=None, timeout_s: float = 10.0):
        from distributed import Client

        blobs = {Path(p).name: Path(p).read_bytes() for p in [config.plant, *config.controllers.values()]}
        self.config = dataclasses.replace(config, blobs=blobs)
        try:
            self.client = Client(cluster if cluster is not None else address, timeout=f"{timeout_s}s")
        except (OSError, TimeoutError) as e:
            raise CampaignError(f"--scheduler {address}: cannot reach the scheduler: {e}".splitlines()[0]) from None
        self.workers = max(1, len(self.client.scheduler_info().get("workers", {})))
        self._config_future = self.client.scatter(self.config, broadcast=True, hash=False)

    def run(self, cases: list[Case], design: dict | None = None, trajectory: bool = False):
        """Yield the rows as tasks finish. A task runs a chunk of cases (a task costs the scheduler a
        few ms: a chunk of ~8 per worker round keeps that small beside the simulations)."""
        from distributed import as_completed

        size = max(1, min(MAX_CHUNK, len(cases) // (self.workers * 8)))
        queue = deque(cases[k:k + size] for k in range(0, len(cases), size))
        futures = {}
        limit = max(16, self.workers * 4)
        ac = as_completed()
        while queue or futures:
            while queue and len(futures) < limit:
                chunk = queue.popleft()
                f = self.client.submit(run_chunk, self._config_future, chunk, design, trajectory, pure=False)
                futures[f.key] = chunk
                ac.add(f)
            f = next(ac)
            chunk = futures.pop(f.key)
            try:
                rows = f.result()
            except Exception as e:  # noqa: BLE001 - KilledWorker and the like: the cases failed, the sweep goes on
                if "Scheduler" in type(e).__name__ or isinstance(e, (OSError, TimeoutError)):
                    raise CampaignError(f"lost the scheduler: {e}".splitlines()[0]) from None
                rows = [{"id": case.id, "status": "failed", "certified": None, "wall_time_s": None,
                         "error": f"{type(e).__name__}: {e}".splitlines()[0]} for case in chunk]
            yield from rows

    def map(self, fn, items):
        """A map-like callable on the cluster (scipy's ``workers=``)."""
        futures = [self.client.submit(call_with, self._config_future, fn, item, pure=False) for item in items]
        return self.client.gather(futures)

    def close(self) -> None:
        self.client.close()


class Progress:
    """A progress line on stderr: cases done, cases/s and ETA; ``\\r`` updates on a TTY, else a line every 5 s."""

    def __init__(self, total: int, stream=None, enabled: bool = True):
        self.total, self.done, self.enabled = total, 0, enabled
        self.stream = stream or sys.stderr
        self.tty = self.stream.isatty()
        self.t0 = self.last = time.perf_counter()

    def update(self, n: int = 1) -> None:
        self.done += n
        now = time.perf_counter()
        if not self.enabled or now - self.last < (0.1 if self.tty else 5.0) and self.done < self.total:
            return
        self.last = now
        rate = self.done / (now - self.t0) if now > self.t0 else 0.0
        eta = (self.total - self.done) / rate if rate > 0 else math.inf
        bar = "#" * int(30 * self.done / max(self.total, 1))
        text = (f"  cases [{bar:30s}] {self.done}/{self.total}  {rate:6.1f} cases/s  "
                f"ETA {eta:5.0f} s" if math.isfinite(eta) else f"  cases {self.done}/{self.total}")
        self.stream.write(("\r" + text) if self.tty else text + "\n")
        self.stream.flush()

    def end(self) -> None:
        if self.enabled and self.tty and self.done:
            self.stream.write("\n")
            self.stream.flush()


def _structures(spec: Spec) -> list[str]:
    from control_design.scenario import DEFAULT_STRUCTURE

    return [spec.design.get("structure", DEFAULT_STRUCTURE)]


def prepare(spec: Spec, out: Path, say=print, structures: list[str] | None = None,
            fmus: Path | None = None) -> WorkerConfig:
    """The worker config of a spec: the fixed design (``DIR/design.json``, made once) and the FMUs
    (``fmus``, default ``DIR/fmus/``, built once: the plant and one controller per structure, native
    or pythonfmu; a folder may be shared by campaigns: each controller FMU serves any design of its
    structure, the design it was built from is kept beside it)."""
    from atomicio.files import atomic_write_text, locked
    from control_design.design import load_design
    from cosim.build import BuildError
    from cosim.campaign.worker import make_design

    out.mkdir(parents=True, exist_ok=True)
    design_path = out / "design.json"
    if spec.design_file is not None:
        load_design(spec.design_file)  # re-verified (DesignError: one line)
        design = json.loads(spec.design_file.read_text())
    elif design_path.is_file():
        design = json.loads(design_path.read_text())
    else:
        from dataclasses import asdict

        from plant_fmu.model import ArmParams

        say(f"designing the controller ({spec.design or 'default options'}) ...")
        try:
            design = make_design(asdict(ArmParams()), spec.design)
        except Exception as e:  # noqa: BLE001 - DesignError, infeasible: one line
            raise CampaignError(f"{spec.path}: [controller.design]: cannot design: {e}") from None
    atomic_write_text(design_path, json.dumps(design, indent=2) + "\n")
    fmus = Path(fmus) if fmus is not None else out / "fmus"
    native = spec.fmus == "native"
    plant = fmus / ("ArmPlantC.fmu" if native else "ArmPlant.fmu")
    fmus.mkdir(parents=True, exist_ok=True)
    try:
        with locked(fmus, f"the FMU folder {fmus}", wait_s=300.0):
            controllers, built_in = _build(spec, design, fmus, native, structures or _structures(spec), say)
    except BuildError as e:
        raise CampaignError(f"cannot build the FMUs into {fmus}/: {e}") from None
    return WorkerConfig(str(plant), controllers, design=design, design_options=spec.design, redesign=spec.redesign,
                        built_in=built_in)


def _build(spec: Spec, design: dict, fmus: Path, native: bool, structures: list[str], say):
    """The FMUs missing in ``fmus``; ``(controller path by structure, whether the design's
    controller FMU was built from ``design``)``."""
    from atomicio.files import atomic_write_text
    from cosim.build.native import build_c_controller, build_c_plant
    from cosim.build.pythonfmus import build_controller, build_plant, bundled_design
    from cosim.campaign.worker import make_design

    plant = fmus / ("ArmPlantC.fmu" if native else "ArmPlant.fmu")
    if not (fmus / "ArmPlant.fmu").is_file():
        build_plant(fmus)
    if native and not plant.is_file():
        say(f"building {plant.name} ...")
        build_c_plant(fmus, python_fmu=fmus / "ArmPlant.fmu")
    controllers, built_in = {}, False
    for structure in structures:
        folder = fmus / structure
        py = folder / "TSPDCController.fmu"
        if not py.is_file():
            seed_design = design if design["structure"] == structure else \
                make_design(design["params"], {**spec.design, "structure": structure})
            build_controller(seed_design, folder)
            atomic_write_text(folder / "design.json", json.dumps(seed_design, indent=2) + "\n")
        # the design the controller FMUs were built from: kept beside them, else the one bundled in the FMU
        built_from = json.loads((folder / "design.json").read_text()) if (folder / "design.json").is_file() \
            else bundled_design(py)
        target = folder / ("TSPDCControllerC.fmu" if native else "TSPDCController.fmu")
        if native and not target.is_file():
            say(f"building {structure}/{target.name} ...")
            build_c_controller(built_from, folder, python_fmu=py)
        controllers[structure] = str(target)
        if structure == design["structure"]:
            built_in = built_from == design
    return controllers, built_in


@dataclass
class SweepOutcome:
    """What a sweep did: cases in the spec, already finished before it, run by it, failed, interrupted;
    its wall time, and the part of it until the first case came back (workers started, FMUs loaded)."""

    total: int
    skipped: int
    ran: int
    failed: int
    interrupted: bool
    wall_s: float
    first_row_s: float = math.nan


def executor_for(config: WorkerConfig, spec: Spec, workers: int | None, scheduler: str | None, insecure: bool,
                 designs: bool = False):
    """The executor of the options (``--scheduler`` / [executor] scheduler, ``--workers``, ``--insecure``)."""
    ex = spec.executor
    if scheduler is None and "scheduler" in ex:
        scheduler = ex["scheduler"]
        insecure = insecure or bool(ex.get("insecure", False))
        try:
            check_scheduler(scheduler, insecure)
            return DaskExecutor(config, scheduler, timeout_s=float(ex.get("timeout_s", 10.0)))
        except CampaignError as e:
            raise spec.error(("executor", "scheduler"), str(e).split(": ", 1)[1]) from None
    if scheduler is not None:
        check_scheduler(scheduler, insecure)
        return DaskExecutor(config, scheduler)
    return LocalExecutor(config, workers or ex.get("workers"), designs=designs)


def sweep(spec: Spec, out: str | Path, *, workers: int | None = None, scheduler: str | None = None,
          insecure: bool = False, say=print, progress: bool = True, executor=None,
          fmus: Path | None = None) -> SweepOutcome:
    """Run the spec's cases that ``out`` has no row of, committing them as they finish.

    Ctrl-C stops it: what finished is committed, the outcome says ``interrupted``. A spec changed
    under ``out`` is refused (CampaignError) before anything runs.
    """
    out = Path(out)
    t0 = time.perf_counter()
    cases = make_cases(spec)
    by_id = {c.id: c for c in cases}
    db = store_mod.Store(out, spec)
    try:
        finished = db.finished()
        todo = [c for c in by_id.values() if c.id not in finished]
        outcome = SweepOutcome(len(by_id), len(by_id) - len(todo), 0, 0, False, 0.0)
        if not todo:
            outcome.wall_s = time.perf_counter() - t0
            return outcome
        own = executor is None
        if own:
            config = prepare(spec, out, say, fmus=fmus)
            executor = executor_for(config, spec, workers, scheduler, insecure)
        bar = Progress(len(todo), enabled=progress)
        buffer: list[dict] = []
        last = started = time.perf_counter()
        try:
            for row in executor.run(todo):
                if not outcome.ran:
                    outcome.first_row_s = time.perf_counter() - started
                buffer.append(row)
                outcome.ran += 1
                outcome.failed += row["status"] != "ok"
                bar.update()
                if time.perf_counter() - last >= store_mod.COMMIT_EVERY_S:
                    db.add(by_id, buffer)
                    buffer, last = [], time.perf_counter()
        except KeyboardInterrupt:
            outcome.interrupted = True
        finally:
            if buffer:
                db.add(by_id, buffer)
            bar.end()
            if own:
                executor.close()
        outcome.wall_s = time.perf_counter() - t0
        return outcome
    finally:
        db.close()
