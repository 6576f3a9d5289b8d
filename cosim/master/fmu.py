"""The one host-side handle on an FMI 2.0 co-simulation FMU (fmpy's FMU2Slave), and its logger.

Used by the master, the compliance battery and ``compare``. :class:`MessageLog` captures the
FMU's log messages so that a failing call can be reported with what the FMU said;
:class:`Component` looks variables up by name once, not per step, and offers raw channels for
a master's inner loop. :data:`STATUS` is the one table of fmi2Status names.
"""

from __future__ import annotations

import ctypes
import os
import shutil
import tempfile
from dataclasses import dataclass
from pathlib import Path

from fmpy import read_model_description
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

from cosim.master.archive import ArchiveError, extract_fmu

#: fmi2Status names by value: fmi2OK … fmi2Pending.
STATUS = ("OK", "WARNING", "DISCARD", "ERROR", "FATAL", "PENDING")
_WARNING = 1  # fmi2Warning: a status above it is a failed call (as fmpy raises FMICallException)


def status_name(status: int) -> str:
    """The name of an fmi2Status value, e.g. ``"DISCARD"`` for 2; the number itself when unknown."""
    return STATUS[status] if 0 <= status < len(STATUS) else str(status)


class FMUError(Exception):
    """A call into an FMU returned a non-OK status; the message carries its log."""


@dataclass(frozen=True)
class LogMessage:
    """One message an FMU logged: its status (a name of :data:`STATUS`), category and text."""

    status: str
    category: str
    text: str

    @property
    def level(self) -> int:
        """The fmi2Status value of :attr:`status` (an unknown name counts as fatal)."""
        return STATUS.index(self.status) if self.status in STATUS else STATUS.index("FATAL")


class MessageLog:
    """The FMU logger callback: collects every message an FMU logs, in order, in :attr:`messages`.

    Parameters
    ----------
    format_messages : bool
        Route the messages through fmpy's native logger proxy, which expands printf-style
        arguments (``%s``, ``%g``) before they reach Python. The proxy keeps one Python logger
        per process, so only a process with one FMU instance at a time may use it (the
        checker's child); the master leaves the messages as the FMU wrote them.
    """

    def __init__(self, format_messages: bool = False):
        self.messages: list[LogMessage] = []
        self.callbacks = fmi2CallbackFunctions()
        self.callbacks.logger = fmi2CallbackLoggerTYPE(self.record)
        self.callbacks.allocateMemory = fmi2CallbackAllocateMemoryTYPE(_calloc)
        self.callbacks.freeMemory = fmi2CallbackFreeMemoryTYPE(_free)
        if format_messages:
            try:
                from fmpy.logging import addLoggerProxy

                addLoggerProxy(ctypes.byref(self.callbacks))
            except Exception:  # noqa: BLE001 - without the proxy the messages just stay unformatted
                pass

    def record(self, component, instance, status: int, category, message) -> None:
        """Record one message (the signature of fmi2CallbackLogger, also fmpy's ``logger=``)."""
        text = message.decode("utf-8", "replace") if isinstance(message, bytes) else str(message or "")
        cat = category.decode("utf-8", "replace") if isinstance(category, bytes) else str(category or "")
        self.messages.append(LogMessage(status_name(status), cat, text))

    def errors_since(self, n: int) -> bool:
        """Whether a message after the first ``n`` has status ERROR or FATAL."""
        return any(m.status in ("ERROR", "FATAL") for m in self.messages[n:])

    def said(self, n: int) -> str:
        """The non-OK messages after the first ``n``, joined by "; " ("no message logged" if none)."""
        return "; ".join(m.text for m in self.messages[n:] if m.status != "OK") or "no message logged"

    def last_problem(self) -> LogMessage | None:
        """The last message with status WARNING or worse, or None."""
        return next((m for m in reversed(self.messages) if m.level >= _WARNING), None)


class Component:
    """One instance of a co-simulation FMU, addressed by variable names.

    Parameters
    ----------
    path : str or Path
        The .fmu file. It is extracted (by :func:`cosim.master.archive.extract_fmu`: nothing is
        written unless the archive passes every rule of that module, and other platforms' binaries
        are left out) to a temporary folder that :meth:`free` removes; an FMU breaking a rule
        raises :class:`FMUError` naming it.
    instance_name : str
        Name of the instance (shown in its log messages).
    unzip_dir : str, optional
        An extraction of ``path`` to use (and leave in place), made by the caller with
        :func:`~cosim.master.archive.extract_fmu`; by default it is extracted anew.
    md : fmpy ModelDescription, optional
        The FMU's model description, if already read (by default read, and validated, here).
    messages : MessageLog, optional
        The logger of the instance (by default a new one, messages unformatted).
    workdir : str, optional
        The folder to extract into (a new subfolder of it; default the system's temporary folder).
    errors_from_log : bool
        Treat an ERROR or FATAL message logged during a call as a failed call (the default: some
        FMUs, pythonfmu ones among them, can report an error only by logging it). The checker,
        which judges the returned statuses itself, turns this off.
    """

    def __init__(self, path: str | Path, instance_name: str, unzip_dir: str | None = None, md=None,
                 messages: MessageLog | None = None, errors_from_log: bool = True, workdir: str | None = None):
        self.path = Path(path)
        self.name = instance_name
        self._own_dir = unzip_dir is None
        if unzip_dir is None:
            target = tempfile.mkdtemp(prefix="cosim_", dir=workdir)
            try:
                unzip_dir = str(extract_fmu(self.path, target))
            except ArchiveError as e:
                shutil.rmtree(target, ignore_errors=True)
                raise FMUError(f"{instance_name}: cannot open {e}") from None
        self.unzip_dir = unzip_dir
        try:
            self.md = md if md is not None else read_model_description(str(self.path))
            if self.md.coSimulation is None:
                raise FMUError(f"{self.path.name} is not a co-simulation FMU")
        except BaseException:
            if self._own_dir:
                shutil.rmtree(self.unzip_dir, ignore_errors=True)
            raise
        self.variables = {v.name: v for v in self.md.modelVariables}
        self.messages = messages if messages is not None else MessageLog()
        self.log: list[LogMessage] = self.messages.messages
        self._errors_from_log = errors_from_log
        self.slave = FMU2Slave(guid=self.md.guid, unzipDirectory=self.unzip_dir,
                               modelIdentifier=self.md.coSimulation.modelIdentifier, instanceName=instance_name)
        self._instantiated = False
        self._raw_fns: dict[str, ctypes._CFuncPtr] = {}  # by function name: a master re-binding per run reuses them

    # -- calls, each raising FMUError with the FMU's own words on a non-OK status ----------------
    def call(self, what: str, fn, *args, **kwargs):
        """Call ``fn``; a non-OK status, or an ERROR/FATAL logged meanwhile, raises FMUError."""
        n = len(self.log)
        try:
            result = fn(*args, **kwargs)
        except FMICallException as e:
            raise FMUError(f"{self.name}: {what} failed ({e}): {self.messages.said(n)}") from None
        if self._errors_from_log and len(self.log) != n and self.messages.errors_since(n):
            # Some FMUs (pythonfmu ones among them) can only report an error by logging it.
            raise FMUError(f"{self.name}: {what} logged an error: {self.messages.said(n)}")
        return result

    def _failed(self, what: str, function: str, status: int, n: int) -> None:
        """Raise FMUError as :meth:`call` does, for a raw call that returned ``status``."""
        if status > _WARNING:
            raise FMUError(f"{self.name}: {what} failed ({FMICallException(function, status)}): "
                           f"{self.messages.said(n)}")
        if self._errors_from_log and self.messages.errors_since(n):
            raise FMUError(f"{self.name}: {what} logged an error: {self.messages.said(n)}")

    def judge_raw(self, what: str, function: str, status: int, n: int) -> None:
        """Judge a raw call of ``function`` that returned ``status`` or logged (the log had ``n``
        messages before it) as the raw channels below do: FMUError if it failed (for a master that
        makes the calls itself, e.g. :mod:`cosim.master.fastloop`)."""
        self._failed(what, function, status, n)

    # -- raw channels for a master's inner loop ----------------------------------------------------
    # fmpy's getReal/setReal build two ctypes arrays and a list per call and convert every
    # argument through argtypes; these bind the value references and the arrays once and call
    # the FMU's functions directly. Status and log are checked exactly as by :meth:`call`.
    def _raw(self, function: str):
        # A fresh function pointer without fmpy's argtypes, through a PyDLL view of the same
        # library: the GIL stays held over the call, so an FMU that runs Python (pythonfmu)
        # re-enters it instead of re-acquiring it (~0.4 us of a 1.3 us getReal), and a C FMU
        # runs as it would. A master calling from one thread loses nothing by it.
        fn = self._raw_fns.get(function)
        if fn is None:
            fn = ctypes.PyDLL(self.slave.dll._name, handle=self.slave.dll._handle)[function]
            fn.restype = ctypes.c_int
            self._raw_fns[function] = fn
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
        """fmi2Instantiate. An instance that is returned is used even if an error was logged on the
        way (fmi2Instantiate has no status: it fails by returning NULL, which raises FMUError).
        fmu-manipulation-toolbox's container logs an unformatted error while it instantiates and
        then works; its message stays in the log."""
        n = len(self.log)
        try:
            self.slave.instantiate(callbacks=self.messages.callbacks, loggingOn=logging_on)
        except Exception as e:  # noqa: BLE001 - fmpy raises a plain Exception when fmi2Instantiate returns NULL
            raise FMUError(f"{self.name}: instantiate failed ({e}): {self.messages.said(n)}") from None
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
            typ = self.variables[name].type if name in self.variables else "?"
            vrs, vals = by_type.setdefault(typ, ([], []))
            vrs.append(self.vr(name))
            vals.append(_as_type(self.name, name, typ, value))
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

    @property
    def instantiated(self) -> bool:
        """Whether fmi2Instantiate made the instance (and :meth:`free` has not freed it)."""
        return self._instantiated

    def terminate(self) -> None:
        self.call("terminate", self.slave.terminate)

    def free(self, unload: bool = False) -> None:
        """Free the instance and remove the extracted files (when this handle extracted them);
        ``unload`` also unloads the library."""
        try:
            if self._instantiated:
                self.slave.fmi2FreeInstance(self.slave.component)
                release_pythonfmu_state(self.slave.dll)
            if unload:
                self.slave.freeLibrary()
        finally:
            self._instantiated = False
            if self._own_dir:
                shutil.rmtree(self.unzip_dir, ignore_errors=True)


def _as_type(instance: str, name: str, typ: str, value):
    """``value`` (a number, or True/False) as the FMI type of the variable; FMUError if it is not one."""
    if typ == "Integer":
        if isinstance(value, float) and not value.is_integer() or not -2**31 <= value < 2**31:
            raise FMUError(f"{instance}: {name} is an Integer variable, got {value!r}")
        return int(value)
    if typ == "Boolean":
        if value not in (0, 1):
            raise FMUError(f"{instance}: {name} is a Boolean variable (true/false, 1/0), got {value!r}")
        return bool(value)
    if typ == "Real":
        return float(value)
    return value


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
