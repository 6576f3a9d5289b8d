"""What a run means: in-process reference simulations (scipy), figures of merit, plots, and the
scenarios, certificate check and report of ``cosim compare``.

May import numpy, scipy, matplotlib, the runtime packages (``plant_fmu``, ``controller_fmu``),
``control_design`` and ``cosim.master``; never build, check or cli.
"""
