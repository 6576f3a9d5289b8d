"""The compliance battery for anyone's FMI 2.0 co-simulation FMUs (``python -m cosim check``).

``battery`` holds the checks; ``__main__`` is the child process that runs them on one FMU.
May import fmpy, numpy, ``cosim.master`` (its FMU handle) and ``atomicio`` (the JUnit file);
nothing else of the project.
"""
