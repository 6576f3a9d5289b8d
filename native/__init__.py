"""The C sources of the native FMUs, shipped as package data: no Python code, and it imports nothing.

``CMakeLists.txt``, the FMI 2.0 layer ``fmi2/`` and one folder per model (``<model>/model.c``).
It is a package only so that an installed wheel carries these files and
:mod:`cosim.build.native` finds them beside this file, wherever the project is installed.
"""
