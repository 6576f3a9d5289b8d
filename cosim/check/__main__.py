"""The child process of :func:`cosim.check.battery.run_checks`: ``python -m cosim.check FMU [WORKDIR] [--strict]``.

Runs the battery on one FMU in this process and prints one JSON line per result as it is known.
"""

import json
import os
import sys
from dataclasses import asdict
from pathlib import Path

from cosim.check.battery import run_battery

strict = "--strict" in sys.argv[2:]
positional = [a for a in sys.argv[1:] if a != "--strict"]
run_battery(Path(positional[0]), report=lambda r: print(json.dumps(asdict(r)), flush=True),
            workdir=positional[1] if len(positional) > 1 else None, strict=strict)
sys.stdout.flush()
os._exit(0)  # skip interpreter teardown: a broken FMU may have corrupted it
