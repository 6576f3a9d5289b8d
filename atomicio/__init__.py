"""Writing files so that a failure never destroys an earlier result: atomic replacement and locks.

Host-side and standard library only, so that every host-side part (``control_design`` and all
of ``cosim``) may import it; nothing that runs inside an FMU does. POSIX locks (``fcntl``).
"""
