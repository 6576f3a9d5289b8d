"""ts-pdc-cosim on the host: build the FMUs, co-simulate them, check FMUs, analyse and report.

Subpackages by job, in the order of the data path: ``build`` (FMUs from the runtime packages and
a design), ``master`` (the FMU handle and the co-simulation loop), ``check`` (the compliance
battery), ``analysis`` (reference simulations, figures of merit, plots, the comparison) and
``cli`` (the command line, which may import all of them). Each subpackage's docstring says what
it may import; ``tests/test_layout.py`` holds them to it.
"""
