"""The interface tables in docs/fmus.md are those of freshly built FMUs."""

from __future__ import annotations

import re
from pathlib import Path

from cosim.docgen import interface_table

DOC = Path(__file__).parents[1] / "docs" / "fmus.md"


def test_interface_tables_match_the_built_fmus(fmu_dir):
    text = DOC.read_text()
    for name in ("ArmPlant", "TSPDCController"):
        block = re.search(rf"<!-- interface:{name} -->\n(.*?)<!-- /interface -->", text, re.S).group(1)
        assert block == interface_table(fmu_dir / f"{name}.fmu"), f"docs/fmus.md table of {name} is stale"
