"""Making the FMUs: the pythonfmu builds (plant, T–S and linear controllers), the native C
builds, and the interface tables of the docs generated from the built FMUs.

Host-side code. May import the runtime packages (whose sources it bundles), fmpy (headers,
model descriptions), ``control_design`` and ``native`` (the C sources, as files); never the master,
the checker, analysis or the CLI.
"""


class BuildError(Exception):
    """An FMU could not be built; the message is one line for the user."""
