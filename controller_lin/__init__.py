"""LinearController: a drop-in linear state-feedback controller FMU (u = K (x − x_ref)).

The slave (``slave.py``) is bundled as ``linctl_slave`` with its runtime modules under
``linctl_rt``, so it imports only the standard library, pythonfmu and the runtime packages
(``fmu_common``, ``plant_fmu``, ``controller_fmu``). ``control_design.lqr`` designs the gain
(LQR at the nominal operating point); ``cosim.build.pythonfmus`` builds ``LinearController.fmu``.
"""

MODEL_NAME = "LinearController"
