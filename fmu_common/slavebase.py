"""SlaveBase: what the project's pythonfmu slaves share, written once.

A slave declares its variables in ``__init__`` with the ``add_*`` helpers and its behaviour in
a few hooks:

- :meth:`SlaveBase.output_values` – every output, in the order they were added;
- :meth:`SlaveBase.check` – why exitInitializationMode must refuse (bad parameters), or None;
- :meth:`SlaveBase.start` – what a successful initialization does (bind the model, first outputs);
- :meth:`SlaveBase.step` – one doStep, called only once the guards passed;
- :meth:`SlaveBase.restored` – what follows setFMUstate (re-bind what the state does not hold);
- :attr:`SlaveBase.state_attributes` – the attributes that getFMUstate saves beside the inputs.

The base does the rest: refusal at exitInitializationMode, the doStep guards (refusal, step
size, finite inputs), the fast get/set paths of the master's per-step calls and the FMU state.

Slaves never raise: pythonfmu 0.7 maps an exception to fmi2Fatal, and its exception path
corrupts a Python host's reference counts. A problem is logged with status error; a doStep
that cannot be made returns False (fmi2Discard) and leaves the slave as it was; a slave that
cannot initialize says so at exitInitializationMode and discards every later doStep with that
message.

Bundled into each Python FMU (renamed to the FMU's runtime package). The bundle is flat and its
module basenames unique, hence ``slavebase`` and not ``slave`` beside the three ``slave.py``.
Standard library, pythonfmu and the project's runtime modules only.
"""

from __future__ import annotations

import copy
import json
import math
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, ClassVar, TypeVar

from pythonfmu import Boolean, Fmi2Causality, Fmi2Slave, Fmi2Variability, Integer, Real
from pythonfmu.default_experiment import DefaultExperiment
from pythonfmu.enums import Fmi2Status
from pythonfmu.variables import ScalarVariable

from fmu_common import guards

T = TypeVar("T")

#: What getFMUstate always saves: the inputs, whether the slave initialized, and why it refused.
_BASE_STATE = ("inputs", "initialized", "refused")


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
    load_problem : str
        Why a resource file could not be used ("" when it could); makes initialization refuse.
    """

    # Slots, not the instance dict: CPython 3.11 shares (and so reads fast) at most 30 keys of an
    # instance dict, and pythonfmu's own attributes with the slave's would exceed that.
    __slots__ = ("refused", "load_problem", "initialized", "inputs", "_input_names", "_input_index", "_input_vrs",
                 "_n_connected", "_connected", "_output_index", "_output_vrs", "_flag_vr", "_flag_attr")

    author = "ts-pdc-cosim"
    default_experiment = DefaultExperiment(start_time=0.0, stop_time=3.0, step_size=1e-3)
    #: Attributes that, with the inputs, make the state the next doStep depends on. They are
    #: saved and restored as deep copies, so every getter and setter must look them up on self
    #: (never hold on to the object an attribute had at registration).
    state_attributes: ClassVar[tuple[str, ...]] = ()

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self.refused = ""
        self.load_problem = ""
        self.initialized = False
        self.inputs: list[float] = []
        self._input_names: list[str] = []
        self._input_index: dict[int, int] = {}  # value reference -> index in self.inputs
        self._input_vrs: list[int] = []  # the connected inputs: what a master sets every step
        self._n_connected, self._connected = 0, slice(0, 0)  # their count, their slice of self.inputs
        self._output_index: dict[int, int] = {}  # value reference -> index in output_values()
        self._output_vrs: list[int] = []  # every output in order: what a master reads every step
        self._flag_vr: int | None = None
        self._flag_attr = ""

    # -- hooks ------------------------------------------------------------------------------------
    def output_values(self) -> list[float]:
        """Every Real output, in the order they were added (a new list)."""
        return []

    def check(self) -> str | None:
        """Why the parameters set so far cannot be used (exitInitializationMode refuses), or None."""
        return None

    def start(self) -> None:
        """What exitInitializationMode does once the checks passed."""

    def step(self, t: float, h: float) -> bool:
        """One doStep, once the guards passed (initialized, h > 0 finite, every input finite).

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
            then leave the slave as it was.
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

        As pythonfmu does for any variable, it gets an attribute setter when the slave has an
        attribute of the same name.
        """
        k = len(self._output_vrs)
        var = Real(name, causality=Fmi2Causality.output, variability=variability, description=description,
                   getter=lambda: self.output_values()[k])
        self.register_variable(var)
        self._output_index[var.value_reference] = k
        self._output_vrs.append(var.value_reference)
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
        """Add a fixed Real (or Integer) parameter; without a getter its value is ``self.<name>``."""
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

    # -- lifecycle --------------------------------------------------------------------------------
    def exit_initialization_mode(self) -> None:
        problem = self.load_problem or self.check()
        if problem:
            # Raising here would give fmi2Fatal (see the module docstring): log and refuse instead.
            self.refused = f"{self.modelName} refuses to initialize: {problem}"
            self.log(self.refused, status=Fmi2Status.error)
            return
        self.initialized = True
        self.start()

    def do_step(self, current_time: float, step_size: float) -> bool:
        # The checks are inlined for the common case (called every step); the messages come from guards.
        if self.refused or not 0.0 < step_size < math.inf:
            self.log(guards.step_refusal(self.modelName, self.refused, step_size), status=Fmi2Status.error)
            return False
        if not math.isfinite(sum(self.inputs)) and not self.inputs_finite(current_time):
            return False
        return self.step(current_time, step_size)

    def inputs_finite(self, t: float) -> bool:
        """True when every input is finite; else False after logging ``X: input NAME is VALUE at t = T s``."""
        bad = guards.non_finite_input(self._input_names, self.inputs)
        if bad:
            return self.fail(f"{bad} at t = {t:g} s")
        return True

    def fail(self, message: str) -> bool:
        """Log ``X: message`` with status error; returns False, what a failed doStep returns."""
        self.log(f"{self.modelName}: {message}", status=Fmi2Status.error)
        return False

    def warn(self, message: str) -> None:
        """Log ``X: message`` with status warning."""
        self.log(f"{self.modelName}: {message}", status=Fmi2Status.warning)

    # -- variable access --------------------------------------------------------------------------
    # pythonfmu's get_real/set_real/get_boolean look every value reference up, check its type and
    # call its getter or setter. The master's per-step calls (all the outputs, the connected
    # inputs, the one Boolean) take a direct path with the same result; anything else goes the
    # generic way, with its errors (KeyError for an unknown value reference, TypeError for a
    # variable of another type or without a setter).
    def get_real(self, vrs: list[int]) -> list[float]:
        if vrs == self._output_vrs:
            return self.output_values()
        index = self._output_index
        try:
            values = self.output_values()
            return [values[index[vr]] for vr in vrs]
        except KeyError:
            return super().get_real(vrs)

    def set_real(self, vrs: list[int], values: Sequence[float]) -> None:
        if vrs == self._input_vrs and len(values) == self._n_connected:  # same length: the list keeps its size
            self.inputs[self._connected] = values
            return
        inputs, index = self.inputs, self._input_index
        try:
            for vr, v in zip(vrs, values):
                inputs[index[vr]] = v
        except KeyError:  # not only inputs: all of them again, the generic way (same values)
            super().set_real(vrs, values)

    def get_boolean(self, vrs: list[int]) -> list[bool]:
        if len(vrs) == 1 and vrs[0] == self._flag_vr:
            return [bool(getattr(self, self._flag_attr))]
        return super().get_boolean(vrs)

    # -- FMU state --------------------------------------------------------------------------------
    # pythonfmu keeps the returned object as the FMU state and serializes it with json: deep
    # copies of plain lists, dicts, numbers and strings.
    def _get_fmu_state(self) -> dict[str, Any]:
        return {name: copy.deepcopy(getattr(self, name)) for name in (*_BASE_STATE, *self.state_attributes)}

    def _set_fmu_state(self, state: dict[str, Any]) -> None:
        for name in (*_BASE_STATE, *self.state_attributes):
            setattr(self, name, copy.deepcopy(state[name]))
        self.restored()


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
