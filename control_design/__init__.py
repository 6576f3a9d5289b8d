"""Design-time code: the T–S model, the PDC LMIs, their verification, design files, the LQR baseline.

Runs on the host only, never inside an FMU. May import numpy, scipy, cvxpy and the runtime
packages (``plant_fmu`` for the physics, ``controller_fmu`` for the premises and the PDC law);
never ``cosim``. ``scenario`` and ``errors`` are standard-library only, so the command line can
import them without paying for cvxpy.
"""
