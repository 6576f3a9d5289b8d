"""Helpers for tests that call an FMU's FMI functions through fmpy directly."""

from fmpy.fmi1 import FMICallException


def status_of(function, *args) -> int:
    """The status an FMI call returns (fmpy raises FMICallException from discard on)."""
    try:
        function(*args)
    except FMICallException as e:
        return e.status
    return 0
