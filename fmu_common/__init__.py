"""What every pythonfmu slave of the project shares: the slave base and the step guards.

Bundled into each Python FMU (renamed to the FMU's own runtime package), so it imports only the
standard library and pythonfmu.
"""
