"""SlaveBase: what the project's pythonfmu slaves share, written once.

A slave declares its variables in ``__init__`` with the ``add_*`` helpers and its behaviour in
a few hooks:

- :meth:`SlaveBase.output_values` – every output, in the order they were added;
- :meth:`SlaveBase.check` – why exitInitializationMode must refuse (bad parameters), or None;
- :meth:`SlaveBase.start` – what a successful initialization does (bind the model, first outputs);
- :meth:`SlaveBase.step` – one doStep, called only once the guards passed;
- :meth:`SlaveBase.restored` – what follows setFMUstate (re-bind what the state does not hold);
- :attr:`SlaveBase.state_attributes` – the attributes that getFMUstate saves beside the base's.

The base does the rest: the call sequence (initialization, step mode, termination), the checks
of value references, types and causalities on every get/set, refusal at
exitInitializationMode, the doStep guards (mode, step size, communication point, finite inputs,
finite outputs), the fast get/set paths of the master's per-step calls and the FMU state (which
holds the FMU's time).

Statuses. No method of a slave ever lets an exception out, because pythonfmu 0.7 cannot survive
one: its C++ wrapper (PySlaveInstance.cpp, ``handle_py_exception``) answers a Python exception in
any call by releasing its references to the slave, its class and its log queue without forgetting
them (``cleanPyObject``) and throwing ``fatal_error``, which fmi2.cpp turns into fmi2Fatal. The
next call then runs on freed objects: a Python host segfaults after two or three such calls.
Without an exception, pythonfmu gives these statuses, whatever the slave logged:

- fmi2DoStep: fmi2OK when ``do_step`` returns a true value, else **fmi2Discard** (and pythonfmu
  then reports fmi2Terminated true). So every refused doStep -- before initialization, after
  termination or a refused initialization, a bad step size or communication point, a non-finite
  input, output or state -- returns False: fmi2Discard, never fmi2Error, which pythonfmu cannot
  return for a step.
- fmi2GetXXX, fmi2SetXXX, fmi2SetupExperiment, fmi2Enter/ExitInitializationMode, fmi2Terminate
  and the FMU-state functions: always **fmi2OK**. pythonfmu ignores what these methods return and
  has no status but fmi2OK and fmi2Fatal for them. A refused call (unknown value reference,
  wrong type, a fixed parameter after initialization, an output, a call in the wrong mode, a state
  of another FMU) therefore logs an error -- status error, category logStatusError -- changes
  nothing, and a get returns NaN, 0, False or "" for the refused values. The error is the only
  sign: pythonfmu passes logged messages on only when the host turned debug logging on
  (fmi2Instantiate's loggingOn or fmi2SetDebugLogging); cosim.master.fmu.Component turns it on
  and treats an error logged during a call as a failed call.

The native layer (native/fmi2/fmi2_layer.c) refuses the same calls with fmi2Error, in the same
words.

Bundled into each Python FMU (renamed to the FMU's runtime package). The bundle is flat and its
module basenames unique, hence ``slavebase`` and not ``slave`` beside the three ``slave.py``.
Standard library, pythonfmu and the project's runtime modules only.
"""

from __future__ import annotations

import copy
import json
import math
from collections.abc import Callable, Sequence
from operator import attrgetter
from pathlib import Path
from typing import Any, ClassVar, TypeVar

from pythonfmu import Boolean, Fmi2Causality, Fmi2Slave, Fmi2Variability, Integer, Real, String
from pythonfmu.default_experiment import DefaultExperiment
from pythonfmu.enums import Fmi2Status
from pythonfmu.variables import ScalarVariable

from fmu_common import guards

T = TypeVar("T")

#: What getFMUstate always saves: the inputs, the mode (initialized, why it refused, terminated)
#: and the FMU's time (the communication point the next doStep must start from).
_BASE_STATE = ("inputs", "initialized", "refused", "terminated", "time")
#: The key of a state naming the FMU it belongs to (model name and number of variables).
_OWNER = "fmu"
#: The key of what deserialization returns for bytes that are not a state: why.
_INVALID = "invalid_state"

_INF = math.inf
_TOL = guards.TIME_TOLERANCE
_isfinite = math.isfinite
_ERROR = Fmi2Status.error
_TUNABLE = Fmi2Variability.tunable
#: Per variable type: its FMI name, the conversion of a value, the value a refused get returns.
_KINDS: dict[type, tuple[str, Callable[[Any], Any], Any]] = {
    Real: ("Real", float, math.nan), Integer: ("Integer", int, 0), Boolean: ("Boolean", bool, False),
    String: ("String", str, "")}


def _describe(e: BaseException) -> str:
    """``Type: message`` of an exception, whatever its ``__str__`` does."""
    try:
        return f"{type(e).__name__}: {e}"
    except Exception:  # noqa: BLE001 - a message about an error must not raise in turn
        return type(e).__name__


def _time_text(t: Any) -> str:
    """``t`` as the messages write a time (``%g``), whatever it is."""
    try:
        return format(t, "g")
    except Exception:  # noqa: BLE001 - not a number: as it is
        return repr(t)


class SlaveBase(Fmi2Slave):
    """Base of the project's co-simulation slaves (see the module docstring for the hooks).

    Attributes
    ----------
    inputs : list of float
        The value of every Real input, in the order they were added; a step reads them here.
    initialized : bool
        True once exitInitializationMode succeeded.
    refused : str
        ``"X refuses to initialize: …"`` once it refused, else "".
    terminated : bool
        True once fmi2Terminate succeeded.
    time : float
        The FMU's time (s): the start time of setupExperiment, then the end of the last
        successful doStep. The next doStep must start there (:func:`guards.on_time`).
    load_problem : str
        Why a resource file could not be used ("" when it could); makes initialization refuse.
    """

    # Slots, not the instance dict: CPython 3.11 shares (and so reads fast) at most 30 keys of an
    # instance dict, and pythonfmu's own attributes with the slave's would exceed that.
    __slots__ = ("refused", "load_problem", "initialized", "terminated", "time", "inputs", "_entered",
                 "_input_names", "_input_index", "_input_vrs", "_n_connected", "_connected", "_output_index",
                 "_output_vrs", "_output_names", "_flag_vr", "_flag_attr", "_step_saved", "_fresh")

    author = "ts-pdc-cosim"
    default_experiment = DefaultExperiment(start_time=0.0, stop_time=3.0, step_size=1e-3)
    #: Attributes that, with the base's, make the state the next doStep depends on. They are
    #: saved and restored as deep copies, so every getter and setter must look them up on self
    #: (never hold on to the object an attribute had at registration).
    state_attributes: ClassVar[tuple[str, ...]] = ()
    #: The attributes :meth:`step` changes (None: all of :attr:`state_attributes`). A step must
    #: assign new objects to them, never change them in place: the base undoes a step whose
    #: outputs are not finite by putting the previous objects back.
    step_attributes: ClassVar[tuple[str, ...] | None] = None

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self.refused = ""
        self.load_problem = ""
        self.initialized = False
        self.terminated = False
        self.time = 0.0
        self._entered = False  # enterInitializationMode was called (only for the messages)
        self.inputs: list[float] = []
        self._input_names: list[str] = []
        self._input_index: dict[int, int] = {}  # value reference -> index in self.inputs
        self._input_vrs: list[int] = []  # the connected inputs: what a master sets every step
        self._n_connected, self._connected = 0, slice(0, 0)  # their count, their slice of self.inputs
        self._output_index: dict[int, int] = {}  # value reference -> index in output_values()
        self._output_vrs: list[int] = []  # every output in order: what a master reads every step
        self._output_names: list[str] = []
        self._flag_vr: int | None = None
        self._flag_attr = ""
        # The outputs a successful doStep checked, for the master's next read of all of them (handed
        # out once; None after anything else that may change them: a set, a state, initialization).
        self._fresh: list[float] | None = None
        names = self._changed_by_step()
        # what a step may change, by reference (a tuple of the attributes' objects)
        self._step_saved = attrgetter(*names) if len(names) > 1 else (
            (lambda s: (getattr(s, names[0]),)) if names else (lambda s: ()))

    # -- hooks ------------------------------------------------------------------------------------
    def output_values(self) -> list[float]:
        """Every Real output, in the order they were added (a new list).

        They may change only in a doStep, a set, exitInitializationMode or setFMUstate: the list a
        successful doStep checked is what the next read of all the outputs returns.
        """
        return []

    def check(self) -> str | None:
        """Why the parameters set so far cannot be used (exitInitializationMode refuses), or None."""
        return None

    def start(self) -> None:
        """What exitInitializationMode does once the checks passed."""

    def step(self, t: float, h: float) -> bool:
        """One doStep, once the guards passed (step mode, h > 0 finite, t the FMU's time, every
        input finite).

        Parameters
        ----------
        t : float
            Current communication point (s).
        h : float
            Communication step size (s).

        Returns
        -------
        bool
            True when done; False, after logging why (:meth:`fail`), to discard the step, which must
            then leave the slave as it was. The base discards a step that returned True with a
            non-finite output, and puts the :attr:`step_attributes` back as they were.
        """
        return True

    def restored(self) -> None:
        """Called after setFMUstate restored the state attributes."""

    # -- declaring variables ----------------------------------------------------------------------
    def add_input(self, name: str, description: str, *, connected: bool = True) -> Real:
        """Add a continuous Real input whose value is ``self.inputs[k]``, k counting from 0 (0.0 until set).

        Parameters
        ----------
        name, description : str
            The variable's FMI name and description.
        connected : bool
            Whether a master sets it every step (the fast set_real path takes the connected inputs
            together). Connected inputs come first: one added after an unconnected one raises
            ValueError, which the build's instantiation shows (a programming error, never a run-time one).

        Returns
        -------
        pythonfmu.Real
            The registered variable.
        """
        if connected and len(self._input_vrs) != len(self.inputs):
            raise ValueError(f"connected input {name} added after an unconnected one")  # at build time
        k = len(self.inputs)
        self.inputs.append(0.0)
        var = Real(name, causality=Fmi2Causality.input, variability=Fmi2Variability.continuous,
                   description=description, getter=lambda: self.inputs[k],
                   setter=lambda v: self.inputs.__setitem__(k, v))
        self.register_variable(var)
        self._input_names.append(name)
        self._input_index[var.value_reference] = k
        if connected:
            self._input_vrs.append(var.value_reference)
            self._n_connected, self._connected = k + 1, slice(0, k + 1)
        return var

    def add_output(self, name: str, description: str,
                   variability: Fmi2Variability = Fmi2Variability.continuous) -> Real:
        """Add a Real output, the next value of :meth:`output_values`.

        pythonfmu gives it an attribute setter when the slave has an attribute of the same name,
        as it does for any variable; the base never calls it (an output cannot be set).
        """
        k = len(self._output_vrs)
        var = Real(name, causality=Fmi2Causality.output, variability=variability, description=description,
                   getter=lambda: self.output_values()[k])
        self.register_variable(var)
        self._output_index[var.value_reference] = k
        self._output_vrs.append(var.value_reference)
        self._output_names.append(name)
        return var

    def add_flag_output(self, name: str, description: str) -> Boolean:
        """Add the slave's (one) discrete Boolean output, the attribute ``self.<name>``."""
        var = Boolean(name, causality=Fmi2Causality.output, variability=Fmi2Variability.discrete,
                      description=description, getter=lambda: getattr(self, name))
        self.register_variable(var)
        self._flag_vr, self._flag_attr = var.value_reference, name
        return var

    def add_parameter(self, name: str, description: str, getter: Callable[[], Any] | None = None,
                      setter: Callable[[Any], None] | None = None, *, integer: bool = False) -> ScalarVariable:
        """Add a fixed Real (or Integer) parameter; without a getter its value is ``self.<name>``.

        It can be set until exitInitializationMode, not after (the base refuses).
        """
        kind = Integer if integer else Real
        var = kind(name, causality=Fmi2Causality.parameter, variability=Fmi2Variability.fixed,
                   description=description, getter=getter, setter=setter)
        self.register_variable(var)
        return var

    def add_item_parameter(self, name: str, description: str, attr: str, *path: int | str) -> ScalarVariable:
        """Add a fixed Real parameter stored in an item of an attribute.

        Parameters
        ----------
        name, description : str
            The variable's FMI name and description.
        attr : str
            Name of the attribute holding it (a list or dict, possibly nested).
        *path : int or str
            Indices or keys into it: the value is ``self.<attr>[path[0]][path[1]]…``.

        Returns
        -------
        pythonfmu.Real
            The registered variable.
        """
        *outer, last = path

        def container() -> Any:
            c = getattr(self, attr)  # looked up at each call: setFMUstate replaces the attribute
            for p in outer:
                c = c[p]
            return c

        return self.add_parameter(name, description, getter=lambda: container()[last],
                                  setter=lambda v: container().__setitem__(last, v))

    # -- resources --------------------------------------------------------------------------------
    def read_resource(self, filename: str, parse: Callable[[Any], T]) -> T | None:
        """Read a JSON file of the FMU's resources without raising.

        Parameters
        ----------
        filename : str
            File name in the resources folder.
        parse : callable
            Turns the file's JSON into what the slave needs; raises (ValueError, KeyError, …) saying
            what is wrong when it cannot.

        Returns
        -------
        object or None
            ``parse(json)``; None when the file is missing, not JSON or ``parse`` raised: then
            ``load_problem`` says why and exitInitializationMode refuses.
        """
        try:
            data = json.loads((Path(self.resources) / filename).read_text())
        except Exception as e:  # noqa: BLE001 - never raise in a slave: refuse to initialize instead
            self.load_problem = f"cannot read resources/{filename}: {e}"
            return None
        try:
            return parse(data)
        except Exception as e:  # noqa: BLE001 - as above; a KeyError says only the key
            reason = f"no {e.args[0]!r} entry" if isinstance(e, KeyError) and e.args else str(e)
            self.load_problem = f"cannot use resources/{filename}: {reason}"
            return None

    # -- logging ----------------------------------------------------------------------------------
    def fail(self, message: str) -> bool:
        """Log ``X: message`` with status error; returns False, what a failed doStep returns."""
        self.log(f"{self.modelName}: {message}", status=_ERROR)
        return False

    def warn(self, message: str) -> None:
        """Log ``X: message`` with status warning."""
        self.log(f"{self.modelName}: {message}", status=Fmi2Status.warning)

    def mode_name(self) -> str:
        """The instance's mode as the messages name it (those of the native layer)."""
        if self.refused:
            return "error (refused to initialize)"
        if self.terminated:
            return "terminated"
        if self.initialized:
            return "step mode"
        return "initialization mode" if self._entered else "instantiated"

    def _not_allowed(self, function: str) -> None:
        self.fail(f"{function} is not allowed when the instance is {self.mode_name()}")

    def _internal_error(self, function: str, e: BaseException) -> None:
        self.fail(f"{function} failed: {_describe(e)}")

    # -- lifecycle --------------------------------------------------------------------------------
    def setup_experiment(self, start_time: float, stop_time: float | None = None,
                         tolerance: float | None = None) -> None:
        try:
            if self.initialized or self.refused or self.terminated or self._entered:
                self._not_allowed("fmi2SetupExperiment")
            elif not math.isfinite(start_time):
                self.fail(f"fmi2SetupExperiment: start time must be finite, got {float(start_time)!r}")
            else:
                self.time = float(start_time)
        except Exception as e:  # noqa: BLE001 - never raise in a slave (module docstring)
            self._internal_error("fmi2SetupExperiment", e)

    def enter_initialization_mode(self) -> None:
        if self.initialized or self.refused or self.terminated or self._entered:
            self._not_allowed("fmi2EnterInitializationMode")
            return
        self._entered = True

    def exit_initialization_mode(self) -> None:
        if self.initialized or self.refused or self.terminated:
            self._not_allowed("fmi2ExitInitializationMode")
            return
        self._fresh = None
        try:
            problem = self.load_problem or self.check()
            if not problem:
                self.initialized = True
                self.start()
                problem = guards.non_finite_output(self._output_names, self.output_values())
                if problem:
                    self.initialized = False
        except Exception as e:  # noqa: BLE001 - never raise in a slave (module docstring)
            self.initialized = False
            problem = _describe(e)
        if problem:
            self.refused = f"{self.modelName} refuses to initialize: {problem}"
            self.log(self.refused, status=_ERROR)

    def terminate(self) -> None:
        if not (self.initialized or self.terminated):
            self._not_allowed("fmi2Terminate")
            return
        self.terminated = True

    def do_step(self, current_time: float, step_size: float) -> bool:
        # The checks are inlined for the common case (called every step); the messages come from guards.
        saved = None
        try:
            t = self.time
            a = t if t >= 0.0 else -t
            if not (self.initialized and not self.terminated and 0.0 < step_size < _INF
                    and abs(current_time - t) <= _TOL * (a if a > step_size else step_size)):
                return self._refuse_step(current_time, step_size)
            if not _isfinite(sum(self.inputs)) and not self.inputs_finite(current_time):
                return False
            saved = self._step_saved(self)
            if not self.step(current_time, step_size):
                return False
            out = self.output_values()
            if not _isfinite(sum(out)) and not all(map(_isfinite, out)):
                self._put_back(saved)
                return self.fail(f"{guards.non_finite_output(self._output_names, out)} after the step "
                                 f"at t = {current_time:g} s")
            self.time = current_time + step_size
            self._fresh = out
            return True
        except Exception as e:  # noqa: BLE001 - never raise in a slave (module docstring)
            self._fresh = None
            if saved is not None:
                self._put_back(saved)
            self._internal_error(f"doStep at t = {_time_text(current_time)} s", e)
            return False

    def _refuse_step(self, t: float, h: float) -> bool:
        mode = "" if self.initialized and not self.terminated else self.mode_name()
        self.log(guards.step_refusal(self.modelName, self.refused, mode, h, t, self.time)
                 or f"{self.modelName}: doStep refused", status=_ERROR)
        return False

    def _changed_by_step(self) -> tuple[str, ...]:
        return self.state_attributes if self.step_attributes is None else self.step_attributes

    def _put_back(self, saved: tuple) -> None:
        for name, value in zip(self._changed_by_step(), saved):
            setattr(self, name, value)

    def inputs_finite(self, t: float) -> bool:
        """True when every input is finite; else False after logging ``X: input NAME is VALUE at t = T s``."""
        bad = guards.non_finite_input(self._input_names, self.inputs)
        if bad:
            return self.fail(f"{bad} at t = {t:g} s")
        return True

    # -- variable access --------------------------------------------------------------------------
    # The master's per-step calls (all the outputs, the connected inputs, the one Boolean) take a
    # direct path; anything else is checked value reference by value reference (it exists, has
    # the type of the call and, for a set, may be set now) before a value is read or written: a
    # refused call logs the first problem and changes nothing (see the module docstring).
    def get_real(self, vrs: list[int]) -> list[float]:
        try:
            if vrs == self._output_vrs:
                out = self._fresh
                if out is None:
                    return self.output_values()
                self._fresh = None
                return out
            index = self._output_index
            try:
                values = self.output_values()
                return [values[index[vr]] for vr in vrs]
            except (KeyError, TypeError):
                return self._get(Real, vrs)
        except Exception as e:  # noqa: BLE001 - never raise in a slave (module docstring)
            return self._get_failed(Real, vrs, e)

    def get_integer(self, vrs: list[int]) -> list[int]:
        try:
            return self._get(Integer, vrs)
        except Exception as e:  # noqa: BLE001 - as in get_real
            return self._get_failed(Integer, vrs, e)

    def get_boolean(self, vrs: list[int]) -> list[bool]:
        try:
            if len(vrs) == 1 and vrs[0] == self._flag_vr:
                return [bool(getattr(self, self._flag_attr))]
            return self._get(Boolean, vrs)
        except Exception as e:  # noqa: BLE001 - as in get_real
            return self._get_failed(Boolean, vrs, e)

    def get_string(self, vrs: list[int]) -> list[str]:
        try:
            return self._get(String, vrs)
        except Exception as e:  # noqa: BLE001 - as in get_real
            return self._get_failed(String, vrs, e)

    def set_real(self, vrs: list[int], values: Sequence[float]) -> None:
        try:
            # same length: the list keeps its size
            self._fresh = None
            if (vrs == self._input_vrs and len(values) == self._n_connected
                    and not (self.terminated or self.refused)):
                self.inputs[self._connected] = values
                return
            self._set(Real, vrs, values)
        except Exception as e:  # noqa: BLE001 - as in get_real
            self._internal_error("fmi2SetReal", e)

    def set_integer(self, vrs: list[int], values: Sequence[int]) -> None:
        try:
            self._set(Integer, vrs, values)
        except Exception as e:  # noqa: BLE001 - as in get_real
            self._internal_error("fmi2SetInteger", e)

    def set_boolean(self, vrs: list[int], values: Sequence[bool]) -> None:
        try:
            self._set(Boolean, vrs, values)
        except Exception as e:  # noqa: BLE001 - as in get_real
            self._internal_error("fmi2SetBoolean", e)

    def set_string(self, vrs: list[int], values: Sequence[str]) -> None:
        try:
            self._set(String, vrs, values)
        except Exception as e:  # noqa: BLE001 - as in get_real
            self._internal_error("fmi2SetString", e)

    def _lookup(self, kind: type, vr: Any) -> tuple[ScalarVariable | None, str]:
        """The variable of ``vr`` if it is of type ``kind``; else None and why not."""
        try:
            var = self.vars.get(vr)
        except TypeError:  # not hashable: not a value reference
            var = None
        if var is None:
            return None, f"no variable with value reference {vr}"
        if not isinstance(var, kind):
            return None, f"value reference {vr} ({var.name}) is not of this type"
        return var, ""

    def _get(self, kind: type, vrs: Sequence[int]) -> list[Any]:
        label, convert, refused = _KINDS[kind]
        out, problem = [], ""
        for vr in vrs:
            var, why = self._lookup(kind, vr)
            if var is not None:
                try:
                    out.append(convert(var.getter()))
                    continue
                except Exception as e:  # noqa: BLE001 - a getter that fails refuses its value
                    why = f"value reference {vr} ({var.name}) is not readable: {_describe(e)}"
            out.append(refused)
            problem = problem or why
        if problem:
            self.fail(f"fmi2Get{label}: {problem}")
        return out

    def _get_failed(self, kind: type, vrs: Any, e: BaseException) -> list[Any]:
        label, _, refused = _KINDS[kind]
        self._internal_error(f"fmi2Get{label}", e)
        try:
            return [refused] * len(vrs)
        except Exception:  # noqa: BLE001 - vrs without a length: nothing to return
            return []

    def _set(self, kind: type, vrs: Sequence[int], values: Sequence[Any]) -> None:
        self._fresh = None
        label, convert, _ = _KINDS[kind]
        function = f"fmi2Set{label}"
        if len(values) != len(vrs):
            self.fail(f"{function}: {len(values)} values for {len(vrs)} value references")
            return
        todo = []
        for vr, value in zip(vrs, values):  # check all first: a refused call changes nothing
            var, why = self._lookup(kind, vr)
            if var is not None:
                why = self._set_problem(var)
            if not why:
                try:
                    value = convert(value)
                except Exception as e:  # noqa: BLE001 - a value of the wrong kind refuses the call
                    why = f"{var.name}: {_describe(e)}"
            if why:
                self.fail(f"{function}: {why}")
                return
            todo.append((var.setter, value))
        for setter, value in todo:
            setter(value)

    def _set_problem(self, var: ScalarVariable) -> str:
        """Why ``var`` cannot be set now, or "". Inputs until termination; fixed parameters only
        before exitInitializationMode, tunable ones also in step mode (FMI 2.0 section 3.2.3)."""
        causality, name = var.causality, var.name
        if causality == Fmi2Causality.input:
            if not (self.terminated or self.refused):
                return "" if var.setter is not None else f"{name} has no setter"
        elif causality == Fmi2Causality.parameter:
            if not (self.initialized or self.refused or self.terminated):
                return "" if var.setter is not None else f"{name} has no setter"
            if var.variability != _TUNABLE:
                return (f"parameter {name} is fixed and can only be set before fmi2ExitInitializationMode "
                        f"(the instance is {self.mode_name()})")
            if self.initialized and not self.terminated:
                return "" if var.setter is not None else f"{name} has no setter"
        elif causality == Fmi2Causality.output:
            return f"{name} is an output and cannot be set"
        else:
            what = causality.name if causality is not None else "local"
            return f"{name} is a {what} variable and cannot be set"
        return f"{name} cannot be set when the instance is {self.mode_name()}"

    # -- FMU state --------------------------------------------------------------------------------
    # pythonfmu keeps the returned object as the FMU state and serializes it with json: deep
    # copies of plain lists, dicts, numbers and strings. (De)serialization is called on the class.
    def _owner(self) -> str:
        return f"{self.modelName}/{len(self.vars)}"

    def _get_fmu_state(self) -> dict[str, Any]:
        try:
            state = {name: copy.deepcopy(getattr(self, name)) for name in (*_BASE_STATE, *self.state_attributes)}
            state[_OWNER] = self._owner()
            return state
        except Exception as e:  # noqa: BLE001 - never raise in a slave (module docstring)
            self._internal_error("fmi2GetFMUstate", e)
            return {_INVALID: f"fmi2GetFMUstate failed: {_describe(e)}"}

    def _set_fmu_state(self, state: dict[str, Any]) -> None:
        self._fresh = None
        try:
            names = (*_BASE_STATE, *self.state_attributes)
            if not isinstance(state, dict) or _INVALID in state:
                why = state[_INVALID] if isinstance(state, dict) else f"not a state: {type(state).__name__}"
                self.fail(f"fmi2SetFMUstate: {why}")
                return
            if state.get(_OWNER) != self._owner() or any(name not in state for name in names):
                self.fail(f"fmi2SetFMUstate: not a state of this FMU (it is of {state.get(_OWNER)!r})")
                return
            values = [copy.deepcopy(state[name]) for name in names]
            for name, value in zip(names, values):
                setattr(self, name, value)
            self.restored()
        except Exception as e:  # noqa: BLE001 - never raise in a slave (module docstring)
            self._internal_error("fmi2SetFMUstate", e)

    @staticmethod
    def _fmu_state_to_bytes(state: dict[str, Any]) -> bytes:
        try:
            return json.dumps(state).encode("utf-8")
        except Exception as e:  # noqa: BLE001 - never raise in a slave; setting it says why
            return json.dumps({_INVALID: f"fmi2SerializeFMUstate failed: {_describe(e)}"}).encode("utf-8")

    @staticmethod
    def _fmu_state_from_bytes(state: bytes) -> dict[str, Any]:
        try:
            value = json.loads(state.decode("utf-8"))
        except Exception as e:  # noqa: BLE001 - never raise in a slave; setting it says why
            return {_INVALID: f"fmi2DeSerializeFMUstate: not a serialized state ({_describe(e)})"}
        return value if isinstance(value, dict) else {_INVALID: "fmi2DeSerializeFMUstate: not a serialized state"}


def json_object(value: Any, what: str) -> dict[str, Any]:
    """``value`` when it is a JSON object; else ValueError naming ``what`` (for resource parsers)."""
    if not isinstance(value, dict):
        raise ValueError(f"{what} must be a JSON object, got {_short(value)}")
    return value


def finite_number(value: Any, what: str) -> float:
    """``value`` as a float when it is a finite JSON number; else ValueError naming ``what``."""
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise ValueError(f"{what} must be a finite number, got {_short(value)}")
    return float(value)


def finite_numbers(value: Any, what: str, n: int) -> list[float]:
    """``value`` as a list of floats when it is a JSON list of ``n`` finite numbers; else ValueError
    naming ``what``."""
    if not isinstance(value, list) or len(value) != n:
        raise ValueError(f"{what} must be a list of {n} finite numbers, got {_short(value)}")
    return [finite_number(v, f"{what}[{i}]") for i, v in enumerate(value, start=1)]


def _short(value: Any) -> str:
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."
