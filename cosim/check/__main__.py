"""The child process of :func:`cosim.check.battery.run_checks`: ``python -m cosim.check FMU [WORKDIR]``.

Runs the battery on one FMU in this process and prints one JSON line per result as it is known.
"""

import json
import os
import sys
from dataclasses import asdict
from pathlib import Path

from cosim.check.battery import run_battery

run_battery(Path(sys.argv[1]), report=lambda r: print(json.dumps(asdict(r)), flush=True),
            workdir=sys.argv[2] if len(sys.argv) > 2 else None)
sys.stdout.flush()
os._exit(0)  # skip interpreter teardown: a broken FMU may have corrupted it
