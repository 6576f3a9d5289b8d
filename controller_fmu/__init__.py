"""The T–S PDC controller as it runs: premises, memberships, rule weights and the PDC law
(``pdc``), its FMU interface (``interface``) and the pythonfmu slave ``TSPDCController``.

Bundled into the controller FMU, so it imports only the standard library, pythonfmu (the
slave) and the runtime packages ``fmu_common`` and ``plant_fmu``. The design of its gains is
``control_design``.
"""
