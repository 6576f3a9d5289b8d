"""The compliance battery for anyone's FMI 2.0 co-simulation FMUs (``python -m cosim check``).

``battery`` holds the checks (the XML rows run in-process); ``probe`` builds and runs the native
probe (``native/check/probe.c``, a C process per FMU) that runs the binary rows.
May import fmpy, numpy, ``cosim.master`` (the archive rules, the C compiler and cache of its fast
loop), ``atomicio`` (the JUnit file) and ``native`` (the probe's C source); nothing else of the project.
"""
