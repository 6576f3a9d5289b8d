"""The command line, ``python -m cosim COMMAND``: one module per large command (``run``,
``compare``), the small ones in ``main``, the shared design options in ``design_args``.

May import every other part of the project; nothing imports it but ``cosim.__main__``.
fmpy, numpy and cvxpy are imported by the command that needs them, not at start-up.
"""
