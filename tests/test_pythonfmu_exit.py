"""No pythonfmu interpreter state is left for process exit to free twice.

pythonfmu 0.7 keeps a static ``shared_ptr<PyState>`` and resets it from an
``__attribute__((destructor))`` that runs after the static's own destructor at exit: a
use-after-free (valgrind shows the invalid read in ``finalizePythonInterpreter``) that now and
then aborts a host with "corrupted double-linked list". cosim resets it once an instance is
freed (``cosim.master.fmu.release_pythonfmu_state``), and after a libcosim run for the binaries libcosim
loaded. These tests read the static itself: its two pointers, found from the binary's symbol
table (``nm``), must be null.
"""

from __future__ import annotations

import ctypes
import shutil
import subprocess
from pathlib import Path

import pytest

from cosim.master.fmu import Component

pytestmark = pytest.mark.skipif(shutil.which("nm") is None, reason="needs nm (binutils) to find the static")


def _symbols(so: Path) -> dict[str, int]:
    out = subprocess.run(["nm", "-C", "--defined-only", str(so)], capture_output=True, text=True, check=True).stdout
    found = {}
    for line in out.splitlines():
        value, _, name = line.split(" ", 2)
        if name in ("(anonymous namespace)::pyState", "finalizePythonInterpreter"):
            found[name] = int(value, 16)
    return found


def py_state_pointers(dll: ctypes.CDLL, so: Path) -> tuple[int, int]:
    """(object, control block) pointers of the binary's static pyState, as loaded in this process."""
    symbols = _symbols(so)
    base = ctypes.cast(dll.finalizePythonInterpreter, ctypes.c_void_p).value - symbols["finalizePythonInterpreter"]
    address = base + symbols["(anonymous namespace)::pyState"]
    return (ctypes.c_void_p.from_address(address).value or 0, ctypes.c_void_p.from_address(address + 8).value or 0)


@pytest.mark.parametrize("name", ["ArmPlant.fmu", "TSPDCController.fmu"])
def test_freeing_an_instance_leaves_no_state_for_exit(fmu_dir, name):
    comp = Component(fmu_dir / name, "exit")
    so = next(Path(comp.unzip_dir, "binaries").rglob("*.so"))
    try:
        comp.instantiate()
        comp.initialize({})
        assert all(py_state_pointers(comp.slave.dll, so))  # alive while the instance is: the reading is real
        second = Component(fmu_dir / name, "again", unzip_dir=comp.unzip_dir)  # same binary, second instance
        second.instantiate()
        second.free()
        assert py_state_pointers(comp.slave.dll, so) == (0, 0)
        comp.step(0.0, 1e-3)  # the first instance holds its own reference and goes on
        third = Component(fmu_dir / name, "third", unzip_dir=comp.unzip_dir)  # a new instance makes a new state
        third.instantiate()
        assert all(py_state_pointers(comp.slave.dll, so))
        third.free()
        dll = comp.slave.dll
        so_copy = so.read_bytes()
    finally:
        comp.free()
    tmp = Path(comp.unzip_dir).with_suffix(".so")  # the extracted folder is gone; nm reads a copy
    tmp.write_bytes(so_copy)
    try:
        assert py_state_pointers(dll, tmp) == (0, 0)
    finally:
        tmp.unlink()


def test_a_libcosim_run_leaves_no_state_for_exit(fmu_dir, tmp_path):
    pytest.importorskip("libcosimpy")
    import os
    import zipfile

    from cosim.master.libcosim import run_libcosim
    from cosim.master.system import System, connect_by_name, write_ssd

    binaries = {}
    for name in ("ArmPlant", "TSPDCController"):
        shutil.copy(fmu_dir / f"{name}.fmu", tmp_path / f"{name}.fmu")
        with zipfile.ZipFile(fmu_dir / f"{name}.fmu") as z:  # the same bytes libcosim extracts: for nm
            binaries[f"{name}.so"] = tmp_path / f"{name}.so"
            binaries[f"{name}.so"].write_bytes(z.read(f"binaries/linux64/{name}.so"))
    components = {"controller": tmp_path / "TSPDCController.fmu", "plant": tmp_path / "ArmPlant.fmu"}
    ssd = write_ssd(System(components, connect_by_name(components)), tmp_path / "SystemStructure.ssd")
    result = run_libcosim(ssd, 0.01, 5e-4, start_values={"plant": {"theta_arm_0": 0.035}})
    assert result.error is None and len(result.rows) == 21
    # libcosim's own copies, mapped from its (by now removed) extraction folder
    maps = Path("/proc/self/maps").read_text().splitlines()
    paths = {f[5].removesuffix(" (deleted)") for f in (line.split(None, 5) for line in maps) if len(f) == 6}
    theirs = [p for p in paths if Path(p).name in binaries and "/binaries/" in p and "libcosim" in p]
    assert len(theirs) >= 2, paths
    for so in theirs:
        dll = ctypes.CDLL(so, mode=os.RTLD_NOLOAD | os.RTLD_LAZY)
        assert py_state_pointers(dll, binaries[Path(so).name]) == (0, 0), so
