"""The co-simulation master: the rules for opening an FMU archive safely (``archive``, shared
with the checker), the host-side FMU handle, the system description (SSP), the fixed-step loop,
the child process that runs it, the rows on disk, and libcosim as a second master.

May import fmpy, numpy and the standard library; never the runtime packages, ``control_design``,
or the other parts of ``cosim`` (build, check, analysis, cli), which use it.
"""

#: Orderings of the fixed-step loop (the first is the default): Gauss–Seidel steps the components
#: one after the other in system order; Jacobi steps all of them from the previous exchange.
ORDERINGS = ("gauss-seidel", "jacobi")
