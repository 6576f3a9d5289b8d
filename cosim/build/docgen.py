"""Markdown interface tables generated from an FMU's modelDescription.xml.

``docs/fmus.md`` embeds these tables between markers; a test regenerates them from
freshly built FMUs, so the documentation cannot drift from the FMUs.
"""

from __future__ import annotations

import re
from pathlib import Path

from fmpy import read_model_description

from atomicio.files import atomic_write_text

_INDEXED = re.compile(r"^(\w+)\[(\d+)(?:,(\d+))?\]$")
_ARRAY_TEXT = {
    "K": "gain of rule j on state i (i = 1..3 angles, 4..6 velocities)",
    "w": "normalized weight of rule j",
    "z_min": "lower bound of premise k over the designed region",
    "z_max": "upper bound of premise k over the designed region",
}


def interface_table(fmu: str | Path) -> str:
    """One row per variable; indexed arrays such as ``K[j,i]`` collapse to one row."""
    md = read_model_description(str(fmu))
    rows: list[list[str]] = []
    arrays: dict[str, dict] = {}
    for v in md.modelVariables:
        m = _INDEXED.match(v.name)
        if not m:
            rows.append([f"`{v.name}`", v.causality, v.variability, v.type, v.unit or "", v.description or ""])
            continue
        dims = [int(g) for g in m.groups()[1:] if g]
        a = arrays.get(m.group(1))
        if a is None:
            a = arrays[m.group(1)] = {"max": dims, "units": [], "row": len(rows)}
            rows.append(["", v.causality, v.variability, v.type, "", _ARRAY_TEXT.get(m.group(1), v.description)])
        a["max"] = [max(x, y) for x, y in zip(a["max"], dims)]
        if v.unit and v.unit not in a["units"]:
            a["units"].append(v.unit)
    for base, a in arrays.items():
        rows[a["row"]][0] = f"`{base}[{','.join(f'1..{n}' for n in a['max'])}]`"
        rows[a["row"]][4] = ", ".join(a["units"])
    head = [f"**{md.modelName}** — FMI {md.fmiVersion} co-simulation, model identifier "
            f"`{md.coSimulation.modelIdentifier}`", "",
            "| name | causality | variability | type | unit | description |", "|---|---|---|---|---|---|"]
    return "\n".join(head + ["| " + " | ".join(r) + " |" for r in rows]) + "\n"


def replace_between_markers(text: str, name: str, table: str) -> str:
    """Replace the block between ``<!-- interface:NAME -->`` and ``<!-- /interface -->``."""
    pattern = re.compile(rf"(<!-- interface:{name} -->\n).*?(<!-- /interface -->)", re.S)
    if not pattern.search(text):
        raise ValueError(f"no interface:{name} markers")
    return pattern.sub(lambda m: m.group(1) + table + m.group(2), text)


def refresh(doc: str | Path, fmu_dir: str | Path) -> None:
    """Rewrite the interface tables of ``doc`` from the FMUs in ``fmu_dir``."""
    doc = Path(doc)
    text = doc.read_text()
    for name in ("ArmPlant", "TSPDCController"):
        text = replace_between_markers(text, name, interface_table(Path(fmu_dir) / f"{name}.fmu"))
    atomic_write_text(doc, text)


if __name__ == "__main__":  # python -m cosim.build.docgen docs/fmus.md fmus/
    import sys

    refresh(sys.argv[1], sys.argv[2])
