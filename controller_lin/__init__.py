"""LinearController: a drop-in linear state-feedback controller FMU (u = K (x − x_ref)).

The slave (``slave.py``) is bundled as ``linctl_slave`` with its runtime modules under
``linctl_rt``; ``control_design.lqr`` designs the gain (LQR at the nominal operating
point) and builds ``LinearController.fmu``.
"""

MODEL_NAME = "LinearController"
