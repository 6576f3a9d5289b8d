"""Making the FMUs: the pythonfmu builds (plant, T–S and linear controllers), the native C
builds, the closed-loop container ArmLoop.fmu, the interface tables of the docs generated from
the built FMUs, and the documentation and reference result each FMU ships.

Host-side code. May import the runtime packages (whose sources it bundles), fmpy (headers,
model descriptions), fmu-manipulation-toolbox (the container), ``control_design.scenario`` and
``native`` (the C sources, as files); never the master, the checker, analysis or the CLI. The
exception is :mod:`cosim.build.fmudoc` (each FMU's documentation/ and reference result), which runs
the built FMUs with the master (``cosim.master``) and plots with matplotlib.
"""


class BuildError(Exception):
    """An FMU could not be built; the message is one line for the user."""
