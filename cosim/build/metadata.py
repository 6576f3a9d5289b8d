"""What every FMU the project builds says about where it comes from: version, license, copyright, tool.

The version is the installed distribution's (``importlib.metadata``); a source tree run without
installing (``PYTHONPATH`` at a checkout or an unpacked sdist) reads it from ``pyproject.toml``.
The copyright line is the one in ``LICENSE`` (a test holds the two together).
"""

from __future__ import annotations

import tomllib
from functools import cache
from importlib import metadata
from pathlib import Path

#: The distribution name, as in pyproject.toml and on the command line.
PROJECT = "ts-pdc-cosim"
#: SPDX identifier of the license (pyproject.toml ``license``).
LICENSE = "MIT"
#: The copyright line of LICENSE.
COPYRIGHT = "Copyright (c) 2026 the ts-pdc-cosim authors"
#: The version when neither the distribution nor pyproject.toml can be found.
UNKNOWN_VERSION = "0+unknown"


@cache
def project_version() -> str:
    """The project's version, e.g. ``"0.1.0"``.

    Returns
    -------
    str
        The installed distribution's version; if it is not installed, the ``version`` of the
        ``pyproject.toml`` beside the ``cosim`` package (a source tree); else ``UNKNOWN_VERSION``.
    """
    try:
        return metadata.version(PROJECT)
    except metadata.PackageNotFoundError:
        pass
    pyproject = Path(__file__).resolve().parents[2] / "pyproject.toml"
    try:
        project = tomllib.loads(pyproject.read_text()).get("project", {})
    except (OSError, tomllib.TOMLDecodeError):
        return UNKNOWN_VERSION
    return str(project.get("version", UNKNOWN_VERSION)) if project.get("name") == PROJECT else UNKNOWN_VERSION


def generation_tool(detail: str = "") -> str:
    """``generationTool`` of an FMU: the project and its version, then what else made it.

    Parameters
    ----------
    detail : str
        The other tools, e.g. ``"PythonFMU 0.7.0"`` or ``"CMake, GNU 12.2.0"``; none if empty.

    Returns
    -------
    str
        ``"ts-pdc-cosim 0.1.0"`` or ``"ts-pdc-cosim 0.1.0 (<detail>)"``.
    """
    tool = f"{PROJECT} {project_version()}"
    return f"{tool} ({detail})" if detail else tool


def provenance_attributes(detail: str = "") -> dict[str, str]:
    """The fmiModelDescription attributes (FMI 2.0) that say where an FMU comes from.

    Parameters
    ----------
    detail : str
        Passed to :func:`generation_tool`.

    Returns
    -------
    dict of str to str
        ``version``, ``copyright``, ``license`` and ``generationTool``.
    """
    return {"version": project_version(), "copyright": COPYRIGHT, "license": LICENSE,
            "generationTool": generation_tool(detail)}
