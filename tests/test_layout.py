"""The source tree reads as the data path: an import-graph scan of every project module.

Physics → T–S model and LMI design → runtime FMUs → master → results. Checked here on the
source text (ast), function-local imports included, so that nothing hides a dependency:
no import cycles between modules, no private name used outside its module, each package
importing only what its docstring allows, and each package saying so in its docstring.
"""

from __future__ import annotations

import ast
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("atomicio", "fmu_common", "plant_fmu", "controller_fmu", "controller_lin", "control_design", "cosim",
            "native")
#: Other places whose code must not reach into a module's private names either.
USERS = ("bench", "tests")

RUNTIME = {"fmu_common", "plant_fmu", "controller_fmu", "controller_lin"}
#: What each part may import: project parts (a module path prefix) and third-party packages.
#: The standard library is always allowed; a part may import itself.
ALLOWED = {
    "atomicio": (set(), set()),
    "native": (set(), set()),  # the C sources as package data; its __init__.py imports nothing
    "fmu_common": ({"fmu_common"}, {"pythonfmu"}),
    "plant_fmu": ({"fmu_common"}, {"pythonfmu"}),
    "controller_fmu": ({"fmu_common", "plant_fmu"}, {"pythonfmu"}),
    "controller_lin": ({"fmu_common", "plant_fmu", "controller_fmu"}, {"pythonfmu"}),
    "control_design": ({"atomicio", "plant_fmu", "controller_fmu"}, {"numpy", "scipy", "cvxpy"}),
    "cosim.master": ({"atomicio"}, {"fmpy", "numpy", "libcosimpy"}),
    "cosim.build": (RUNTIME | {"atomicio", "native", "control_design.scenario"},
                    {"fmpy", "numpy", "pythonfmu", "fmu_manipulation_toolbox"}),
    # documentation and reference results of built FMUs: runs them with the master, plots with matplotlib
    "cosim.build.fmudoc": ({"atomicio", "control_design.scenario", "cosim.build", "cosim.master"},
                           {"fmpy", "numpy", "matplotlib"}),
    "cosim.check": ({"atomicio", "cosim.master", "native"}, {"fmpy", "numpy"}),
    "cosim.analysis": ({"atomicio", "cosim.master", "control_design", "plant_fmu", "controller_fmu"},
                       {"numpy", "scipy", "matplotlib"}),
    # campaigns: cases on worker processes or a Dask cluster, a SQLite store, Parquet and plots
    "cosim.campaign": ({"atomicio", "plant_fmu", "controller_fmu", "control_design", "cosim.master", "cosim.build",
                        "cosim.analysis"}, {"numpy", "scipy", "matplotlib", "fmpy", "pyarrow", "distributed"}),
    "cosim.cli": (RUNTIME | {"atomicio", "control_design", "cosim.master", "cosim.build", "cosim.check",
                             "cosim.analysis", "cosim.campaign"}, {"fmpy", "numpy"}),
    "cosim": ({"cosim.cli"}, set()),  # cosim/__init__.py and __main__.py
}


def module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def source_files(*tops: str) -> dict[str, Path]:
    return {module_name(p): p for top in tops for p in sorted((ROOT / top).rglob("*.py"))}


MODULES = source_files(*PACKAGES)


def resolve(name: str) -> str | None:
    """The project module that an imported dotted name lives in (itself or its longest module prefix)."""
    parts = name.split(".")
    while parts:
        candidate = ".".join(parts)
        if candidate in MODULES:
            return candidate
        parts.pop()
    return None


def imports(path: Path):
    """``(node, imported module, names)`` for every import statement, at any depth."""
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            for alias in node.names:
                yield node, alias.name, ()
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            yield node, node.module, tuple(a.name for a in node.names)


def edges(module: str) -> set[str]:
    """The project modules ``module`` imports (``from pkg import mod`` counts as importing ``pkg.mod``)."""
    out = set()
    for _, target, names in imports(MODULES[module]):
        for name in names or ("",):
            hit = resolve(f"{target}.{name}" if name else target)
            if hit is not None and hit != module:
                out.add(hit)
    return out


def part_of(module: str) -> str:
    for part in sorted(ALLOWED, key=len, reverse=True):
        if module == part or module.startswith(part + "."):
            return part
    raise AssertionError(f"{module} belongs to no part of the layout")


def find_cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """One cycle of the graph as a path, or None (depth-first search, colours)."""
    colour: dict[str, int] = {}
    stack: list[str] = []

    def visit(node: str) -> list[str] | None:
        colour[node] = 1
        stack.append(node)
        for nxt in sorted(graph.get(node, ())):
            if colour.get(nxt) == 1:
                return stack[stack.index(nxt):] + [nxt]
            if colour.get(nxt) is None and (found := visit(nxt)):
                return found
        stack.pop()
        colour[node] = 2
        return None

    for node in sorted(graph):
        if colour.get(node) is None and (found := visit(node)):
            return found
    return None


def test_the_scan_sees_the_project():
    assert {"plant_fmu.model", "control_design.lmi", "cosim.master.loop", "cosim.cli.main"} <= set(MODULES)
    # function-local imports are seen: the CLI imports the synthesis only when it designs
    assert "control_design.synthesis" in edges("cosim.cli.design_args")


def test_find_cycle_finds_one():
    assert find_cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]
    assert find_cycle({"a": {"b"}, "b": set()}) is None


def test_no_import_cycles():
    graph = {m: edges(m) for m in MODULES}
    assert find_cycle(graph) is None, " -> ".join(find_cycle(graph))


def test_no_import_cycles_between_parts():
    graph: dict[str, set[str]] = {}
    for m in MODULES:
        graph.setdefault(part_of(m), set()).update(part_of(t) for t in edges(m) if part_of(t) != part_of(m))
    assert find_cycle(graph) is None, " -> ".join(find_cycle(graph))


@pytest.mark.parametrize("module", sorted(MODULES))
def test_each_module_imports_only_what_its_part_may(module):
    part = part_of(module)
    own, third_party = ALLOWED[part]
    bad = []
    for node, target, _ in imports(MODULES[module]):
        top = target.split(".")[0]
        if resolve(target) is not None or top in PACKAGES:
            hit = resolve(target) or target
            if part_of(hit) != part and not any(hit == p or hit.startswith(p + ".") for p in own):
                bad.append(f"line {node.lineno}: {target}")
        elif top not in sys.stdlib_module_names and top not in third_party and top != "__future__":
            bad.append(f"line {node.lineno}: {target} (third-party)")
    assert not bad, f"{module} ({part}) may not import: " + ", ".join(bad)


@pytest.mark.parametrize("path", sorted(source_files(*PACKAGES, *USERS).values()),
                         ids=lambda p: str(p.relative_to(ROOT)))
def test_no_private_name_is_used_outside_its_module(path):
    me = module_name(path)
    aliases: dict[str, str] = {}  # local name -> project module
    bad = []
    for node, target, _ in imports(path):
        if isinstance(node, ast.Import):
            for alias in node.names:
                if resolve(alias.name) == alias.name:
                    aliases[alias.asname or alias.name] = alias.name
            continue
        if resolve(target) is None or resolve(target) == me:
            continue
        for alias in node.names:
            sub = f"{target}.{alias.name}"
            if resolve(sub) == sub:
                aliases[alias.asname or alias.name] = sub
            if alias.name.startswith("_") and not alias.name.startswith("__"):
                bad.append(f"line {node.lineno}: from {target} import {alias.name}")
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name) and node.value.id in aliases:
            if node.attr.startswith("_") and not node.attr.startswith("__"):
                bad.append(f"line {node.lineno}: {node.value.id}.{node.attr}")
    assert not bad, f"{path.relative_to(ROOT)} uses private names of other modules: " + ", ".join(bad)


@pytest.mark.parametrize("package", sorted(m for m, p in MODULES.items() if p.name == "__init__.py"))
def test_each_package_says_what_it_holds_and_may_import(package):
    doc = ast.get_docstring(ast.parse(MODULES[package].read_text())) or ""
    assert len(doc) > 80 and "import" in doc, f"{package}/__init__.py: docstring must say what it holds and imports"
