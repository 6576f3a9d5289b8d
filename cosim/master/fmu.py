"""A thin, name-based handle on one FMI 2.0 co-simulation FMU (fmpy's FMU2Slave).

It captures the FMU's log messages so that a failing call can be reported with
what the FMU said, and looks variables up by name once, not per step.
"""

from __future__ import annotations

import ctypes
import os
import shutil
import tempfile
from dataclasses import dataclass
from pathlib import Path

from fmpy import extract, read_model_description
from fmpy import platform as _platform
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import (
    FMU2Slave,
    fmi2CallbackAllocateMemoryTYPE,
    fmi2CallbackFreeMemoryTYPE,
    fmi2CallbackFunctions,
    fmi2CallbackLoggerTYPE,
    fmi2Real,
    fmi2ValueReference,
)
from fmpy.fmi2 import calloc as _calloc
from fmpy.fmi2 import free as _free

STATUS = ["OK", "WARNING", "DISCARD", "ERROR", "FATAL", "PENDING"]
_WARNING = 1  # fmi2Warning: a status above it is a failed call (as fmpy raises FMICallException)


def _needed(name: str) -> bool:
    """Whether an archive member is extracted: everything but the binaries of other platforms."""
    return not name.startswith("binaries/") or name.startswith(f"binaries/{_platform}/")


class FMUError(Exception):
    """A call into an FMU returned a non-OK status; the message carries its log."""


@dataclass(frozen=True)
class LogMessage:
    status: str
    category: str
    text: str


class Component:
    """One instance of a co-simulation FMU, addressed by variable names.

    Parameters
    ----------
    path : str or Path
        The .fmu file (extracted to a temporary folder, removed by :meth:`free`).
    instance_name : str
        Name of the instance (shown in its log messages).
    """

    def __init__(self, path: str | Path, instance_name: str, unzip_dir: str | None = None):
        self.path = Path(path)
        self.name = instance_name
        self.md = read_model_description(str(self.path))
        if self.md.coSimulation is None:
            raise FMUError(f"{self.path.name} is not a co-simulation FMU")
        self._own_dir = unzip_dir is None
        self.unzip_dir = unzip_dir or extract(str(self.path), tempfile.mkdtemp(prefix="cosim_"), include=_needed)
        self.variables = {v.name: v for v in self.md.modelVariables}
        self.log: list[LogMessage] = []
        self._callbacks = self._make_callbacks()
        self.slave = FMU2Slave(guid=self.md.guid, unzipDirectory=self.unzip_dir,
                               modelIdentifier=self.md.coSimulation.modelIdentifier, instanceName=instance_name)
        self._instantiated = False

    def _make_callbacks(self) -> fmi2CallbackFunctions:
        def logger(component, instance, status, category, message):
            self.log.append(LogMessage(STATUS[status] if 0 <= status < len(STATUS) else str(status),
                                       (category or b"").decode(errors="replace"),
                                       (message or b"").decode(errors="replace")))

        # No fmpy.logging.addLoggerProxy: it keeps one Python logger per process, which would
        # send every instance's messages to the last one created. Messages arrive unformatted
        # (printf arguments are not expanded), which is fine for the FMUs we know.
        cb = fmi2CallbackFunctions()
        cb.logger = fmi2CallbackLoggerTYPE(logger)
        cb.allocateMemory = fmi2CallbackAllocateMemoryTYPE(_calloc)
        cb.freeMemory = fmi2CallbackFreeMemoryTYPE(_free)
        return cb

    # -- calls, each raising FMUError with the FMU's own words on a non-OK status ----------------
    def call(self, what: str, fn, *args, **kwargs):
        """Call ``fn``; a non-OK status, or an ERROR/FATAL logged meanwhile, raises FMUError."""
        n = len(self.log)
        try:
            result = fn(*args, **kwargs)
        except FMICallException as e:
            raise FMUError(f"{self.name}: {what} failed ({e}): {self._said(n)}") from None
        if len(self.log) != n and any(m.status in ("ERROR", "FATAL") for m in self.log[n:]):
            # Some FMUs (pythonfmu ones among them) can only report an error by logging it.
            raise FMUError(f"{self.name}: {what} logged an error: {self._said(n)}")
        return result

    def _said(self, n: int) -> str:
        return "; ".join(m.text for m in self.log[n:] if m.status != "OK") or "no message logged"

    def _failed(self, what: str, function: str, status: int, n: int) -> None:
        """Raise FMUError as :meth:`call` does, for a raw call that returned ``status``."""
        if status > _WARNING:
            raise FMUError(f"{self.name}: {what} failed ({FMICallException(function, status)}): {self._said(n)}")
        if any(m.status in ("ERROR", "FATAL") for m in self.log[n:]):
            raise FMUError(f"{self.name}: {what} logged an error: {self._said(n)}")

    # -- raw channels for a master's inner loop ----------------------------------------------------
    # fmpy's getReal/setReal build two ctypes arrays and a list per call and convert every
    # argument through argtypes; these bind the value references and the arrays once and call
    # the FMU's functions directly. Status and log are checked exactly as by :meth:`call`.
    def _raw(self, function: str):
        # A fresh function pointer without fmpy's argtypes, through a PyDLL view of the same
        # library: the GIL stays held over the call, so an FMU that runs Python (pythonfmu)
        # re-enters it instead of re-acquiring it (~0.4 us of a 1.3 us getReal), and a C FMU
        # runs as it would. A master calling from one thread loses nothing by it.
        fn = ctypes.PyDLL(self.slave.dll._name, handle=self.slave.dll._handle)[function]
        fn.restype = ctypes.c_int
        return fn

    def reader(self, vrs, typ: str = "Real"):
        """A function filling and returning one preallocated array with the values of ``vrs``.

        The array is reused by every call (copy it, e.g. ``values[:]``, to keep the values).
        ``typ`` is ``"Real"`` (fmi2Real values) or ``"Boolean"`` (fmi2Boolean, a C int).
        """
        function, ctype = {"Real": ("fmi2GetReal", fmi2Real), "Boolean": ("fmi2GetBoolean", ctypes.c_int)}[typ]
        what = "getReal" if typ == "Real" else "getBoolean"
        fn, handle, log = self._raw(function), ctypes.c_void_p(self.slave.component), self.log
        vr, nvr, values = (fmi2ValueReference * len(vrs))(*vrs), ctypes.c_size_t(len(vrs)), (ctype * len(vrs))()
        failed = self._failed

        def read():
            n = len(log)
            status = fn(handle, vr, nvr, values)
            if status or len(log) != n:
                failed(what, function, status, n)
            return values

        return read

    def writer(self, vrs, what: str = "setReal"):
        """``(values, write)``: write() sets the Real variables ``vrs`` to the preallocated
        ctypes array ``values`` (fill it first, e.g. ``values[:] = [...]``); ``what`` names the
        call in error messages."""
        fn, handle, log = self._raw("fmi2SetReal"), ctypes.c_void_p(self.slave.component), self.log
        vr, nvr, values = (fmi2ValueReference * len(vrs))(*vrs), ctypes.c_size_t(len(vrs)), (fmi2Real * len(vrs))()
        failed = self._failed

        def write():
            n = len(log)
            status = fn(handle, vr, nvr, values)
            if status or len(log) != n:
                failed(what, "fmi2SetReal", status, n)

        return values, write

    def stepper(self):
        """A function ``step(t, h)`` doing what :meth:`step` does, with less overhead."""
        fn, handle, log = self._raw("fmi2DoStep"), ctypes.c_void_p(self.slave.component), self.log
        c_double, no_prior = ctypes.c_double, ctypes.c_int(1)
        failed = self._failed

        def step(t: float, h: float) -> None:
            n = len(log)
            status = fn(handle, c_double(t), c_double(h), no_prior)
            if status or len(log) != n:
                failed(f"doStep at t = {t:g} s", "fmi2DoStep", status, n)

        return step

    def instantiate(self, logging_on: bool = True) -> None:
        self.call("instantiate", self.slave.instantiate, callbacks=self._callbacks, loggingOn=logging_on)
        self._instantiated = True

    def setup(self, start_time: float = 0.0, stop_time: float | None = None) -> None:
        self.call("setupExperiment", self.slave.setupExperiment, startTime=start_time, stopTime=stop_time)

    def enter_initialization(self) -> None:
        self.call("enterInitializationMode", self.slave.enterInitializationMode)

    def exit_initialization(self) -> None:
        self.call("exitInitializationMode", self.slave.exitInitializationMode)

    def initialize(self, values: dict | None = None, start_time: float = 0.0) -> None:
        """setupExperiment, set ``values`` in initialization mode, exit it."""
        self.setup(start_time)
        self.enter_initialization()
        if values:
            self.set(values)
        self.exit_initialization()

    def vr(self, name: str) -> int:
        try:
            return self.variables[name].valueReference
        except KeyError:
            raise FMUError(f"{self.name}: no variable named {name!r} in {self.path.name}") from None

    def set(self, values: dict) -> None:
        """Set variables by name; the FMI type comes from the modelDescription."""
        by_type: dict[str, tuple[list, list]] = {}
        for name, value in values.items():
            vrs, vals = by_type.setdefault(self.variables[name].type if name in self.variables else "?", ([], []))
            vrs.append(self.vr(name))
            vals.append(value)
        for typ, (vrs, vals) in by_type.items():
            setter = {"Real": self.slave.setReal, "Integer": self.slave.setInteger,
                      "Boolean": self.slave.setBoolean, "String": self.slave.setString}[typ]
            self.call(f"set {typ}", setter, vrs, vals)

    def get(self, names) -> list:
        """Values of the named variables, in order."""
        out = []
        for name in names:
            typ = self.variables[name].type if name in self.variables else "?"
            getter = {"Real": self.slave.getReal, "Integer": self.slave.getInteger,
                      "Boolean": self.slave.getBoolean, "String": self.slave.getString}.get(typ)
            if getter is None:
                raise FMUError(f"{self.name}: no variable named {name!r}")
            out.append(self.call(f"get {name}", getter, [self.vr(name)])[0])
        return out

    def step(self, t: float, h: float) -> None:
        self.call(f"doStep at t = {t:g} s", self.slave.doStep, currentCommunicationPoint=t, communicationStepSize=h)

    def reset(self) -> None:
        self.call("reset", self.slave.reset)

    def terminate(self) -> None:
        self.call("terminate", self.slave.terminate)

    def free(self) -> None:
        """Free the instance and the library, and remove the extracted files."""
        try:
            if self._instantiated:
                self.slave.fmi2FreeInstance(self.slave.component)
                release_pythonfmu_state(self.slave.dll)
        finally:
            self._instantiated = False
            if self._own_dir:
                shutil.rmtree(self.unzip_dir, ignore_errors=True)


def release_pythonfmu_state(dll: ctypes.CDLL) -> None:
    """Let a pythonfmu binary drop its shared interpreter state now that an instance is gone.

    pythonfmu (0.7) keeps that state in a static ``shared_ptr`` and resets it again from an
    ``__attribute__((destructor))`` that runs at process exit after the static's own destructor:
    a use-after-free (valgrind: an invalid read in ``finalizePythonInterpreter``) that now and
    then aborts the host at exit ("corrupted double-linked list"). Resetting it here, through
    the same exported function, leaves the exit path an empty pointer. Instances still alive
    hold their own reference; the next instantiation makes a new state. Other FMUs do not
    export the function and are left alone.
    """
    try:
        finalize = dll.finalizePythonInterpreter
    except AttributeError:
        return
    finalize.restype = None
    finalize()


def release_loaded_pythonfmu_states() -> int:
    """:func:`release_pythonfmu_state` for every pythonfmu binary mapped into this process
    (Linux; e.g. those another master such as libcosim loaded). Returns how many."""
    try:
        maps = Path("/proc/self/maps").read_text().splitlines()
    except OSError:
        return 0
    fields = (line.split(None, 5) for line in maps)  # address perms offset dev inode [path]
    paths = {f[5].removesuffix(" (deleted)") for f in fields if len(f) == 6}
    released = 0
    for path in sorted(p for p in paths if p.endswith(".so")):
        try:
            dll = ctypes.CDLL(path, mode=os.RTLD_NOLOAD | os.RTLD_LAZY)  # already loaded, or nothing
        except OSError:
            continue
        if hasattr(dll, "finalizePythonInterpreter"):
            release_pythonfmu_state(dll)
            released += 1
    return released
