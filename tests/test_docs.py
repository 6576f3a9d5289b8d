"""The interface tables in docs/fmus.md are those of freshly built FMUs."""

from __future__ import annotations

import re
from pathlib import Path

from cosim.build.docgen import interface_table

DOC = Path(__file__).parents[1] / "docs" / "fmus.md"


def test_interface_tables_match_the_built_fmus(fmu_dir):
    text = DOC.read_text()
    for name in ("ArmPlant", "TSPDCController"):
        block = re.search(rf"<!-- interface:{name} -->\n(.*?)<!-- /interface -->", text, re.S).group(1)
        assert block == interface_table(fmu_dir / f"{name}.fmu"), f"docs/fmus.md table of {name} is stale"


def test_readme_fmpy_script_runs_and_settles(fmu_dir, tmp_path):
    """The README's fmpy example is real: run it against freshly built FMUs."""
    import subprocess
    import sys

    readme = (DOC.parents[1] / "README.md").read_text()
    code = re.search(r"```python\n(.*?)```", readme, re.S).group(1).replace("fmus/", f"{fmu_dir}/")
    code += '\nprint(plant.getReal([pv["theta_arm"]])[0], ctrl.getReal([cv["tau_in"]])[0])\n'
    script = tmp_path / "example.py"
    script.write_text(code)
    r = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    theta_arm, tau = map(float, r.stdout.split()[-2:])
    assert abs(theta_arm) < 0.02 * 0.0349 and abs(tau) < 0.1
