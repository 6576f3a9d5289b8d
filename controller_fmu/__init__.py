"""The T–S PDC controller: its runtime law (bundled in the FMU) and its design.

``pdc`` is standard-library only and runs inside the controller FMU; ``tsmodel``,
``lmi`` and ``design`` are design-time code (numpy, scipy, cvxpy).
"""
