"""Opening FMUs safely (cosim/master/archive.py) and the plant-controller contract, through every door:
``inspect_fmu``, ``python -m cosim run`` and ``python -m cosim check``.

Each malformed FMU is made here from a good one (the conftest's ArmPlant.fmu) by rewriting its zip.
"""

from __future__ import annotations

import os
import random
import re
import shutil
import stat
import subprocess
import sys
import warnings
import zipfile
from collections.abc import Callable
from pathlib import Path

import fmpy
import pytest

from cosim.master import archive
from cosim.master.archive import ArchiveError, extract_fmu, inspect_fmu

ROOT = Path(__file__).resolve().parents[1]
BINARY = f"binaries/{fmpy.platform}/ArmPlant{fmpy.sharedLibraryExtension}"
#: The bomb's one extra member: this many MiB of zeros, ~0.3 MiB deflated (ratio ~1000:1).
BOMB_MIB = 300


# -- making malformed FMUs from a good one ---------------------------------------------------------


def rebuild(good: Path, dest: Path, edit_xml: Callable[[str], str] | None = None,
            keep: Callable[[str], bool] = lambda name: True,
            extra: tuple[tuple[zipfile.ZipInfo, bytes], ...] = ()) -> Path:
    """Copy ``good`` to ``dest`` member by member, dropping what ``keep`` rejects, editing the
    modelDescription text and appending ``extra`` members (names stored exactly as given)."""
    with zipfile.ZipFile(good) as zin, zipfile.ZipFile(dest, "w") as zout, warnings.catch_warnings():
        warnings.simplefilter("ignore")  # "Duplicate name" is what one case is about
        for info in zin.infolist():
            if not keep(info.filename):
                continue
            data = zin.read(info)
            if info.filename == "modelDescription.xml" and edit_xml is not None:
                data = edit_xml(data.decode()).encode()
            zout.writestr(info, data)
        for info, data in extra:
            zout.writestr(info, data)
    return dest


def member(name: str, data: bytes = b"x", mode: int | None = None) -> tuple[zipfile.ZipInfo, bytes]:
    info = zipfile.ZipInfo(name)
    if mode is not None:
        info.create_system = 3  # Unix: the mode is in the high 16 bits of external_attr
        info.external_attr = mode << 16
    return info, data


def patch(path: Path, old: bytes, new: bytes, count: int = -1) -> Path:
    """Replace bytes in the archive file itself (same length, so every offset stays right)."""
    assert len(old) == len(new)
    data = path.read_bytes()
    assert old in data
    path.write_bytes(data.replace(old, new, count))
    return path


def make_bomb(good: Path, dest: Path, mib: int = BOMB_MIB) -> Path:
    """``good`` plus one member of ``mib`` MiB of zeros, deflated at level 9 (small on disk)."""
    rebuild(good, dest)
    zeros = bytes(1024**2)
    with zipfile.ZipFile(dest, "a", compression=zipfile.ZIP_DEFLATED, compresslevel=9) as zf:
        with zf.open("resources/zeros.bin", "w", force_zip64=True) as f:
            for _ in range(mib):
                f.write(zeros)
    return dest


def make_absolute(good, dest):
    return rebuild(good, dest, extra=(member("/tmp/cosim_absolute_evil.txt"),))


def make_backslash(good, dest):
    return rebuild(good, dest, extra=(member("resources\\..\\..\\evil.txt"),))


def make_colon(good, dest):
    return rebuild(good, dest, extra=(member("C:/evil.txt"),))


def make_dotdot(good, dest):
    return rebuild(good, dest, extra=(member("resources/../../evil.txt"),))


def make_empty_name(good, dest):
    return rebuild(good, dest, extra=(member(""),))


def make_nul(good, dest):
    # zipfile cuts a name at a NUL when writing, so the NUL is put in afterwards, in both headers.
    return patch(rebuild(good, dest, extra=(member("resources/nul_Xname.txt"),)), b"nul_Xname", b"nul_\0name")


def make_symlink(good, dest):
    return rebuild(good, dest, extra=(member("resources/link", b"../../../../etc/passwd", stat.S_IFLNK | 0o777),))


def make_duplicate(good, dest):
    return rebuild(good, dest, extra=(member("modelDescription.xml", b"<fmiModelDescription/>"),))


def make_crc(good, dest):
    # A stored member: one payload byte changed leaves the archive readable but the CRC wrong.
    rebuild(good, dest, extra=(member("resources/payload.txt", b"CRCPAYLOAD" * 10),))
    return patch(dest, b"CRCPAYLOAD" * 2, b"CRCPAYLOADXRCPAYLOAD", 1)


def set_encrypted(path: Path, name: str) -> Path:
    """Set the "encrypted" flag of member ``name`` in its local header and its central directory
    entry (zipfile clears it when writing)."""
    data = bytearray(path.read_bytes())
    with zipfile.ZipFile(path) as zf:
        info, start = zf.getinfo(name), zf.start_dir
    data[info.header_offset + 6] |= 0x1
    at = start
    while data[at:at + 4] == b"PK\x01\x02":
        size = [int.from_bytes(data[at + k:at + k + 2], "little") for k in (28, 30, 32)]
        if data[at + 46:at + 46 + size[0]] == name.encode():
            data[at + 8] |= 0x1
        at += 46 + sum(size)
    path.write_bytes(bytes(data))
    return path


def make_encrypted(good, dest):
    return set_encrypted(rebuild(good, dest, extra=(member("resources/secret.txt"),)), "resources/secret.txt")


def make_no_binary(good, dest):
    return rebuild(good, dest, keep=lambda name: not name.startswith(f"binaries/{fmpy.platform}/"))


def make_wrong_identifier(good, dest):
    return rebuild(good, dest, lambda xml: xml.replace('modelIdentifier="ArmPlant"', 'modelIdentifier="OtherPlant"'))


def make_path_identifier(good, dest):
    return rebuild(good, dest, lambda xml: xml.replace('modelIdentifier="ArmPlant"',
                                                       'modelIdentifier="../../../../tmp/evil"'))


def make_blank_guid(good, dest):
    return rebuild(good, dest, lambda xml: re.sub(r' guid="[^"]*"', ' guid=" "', xml, count=1))


def make_doctype(good, dest):
    return rebuild(good, dest, lambda xml: xml.replace("<fmiModelDescription",
                                                       '<!DOCTYPE x [<!ENTITY a "aaaa">]>\n<fmiModelDescription', 1))


def make_folder(good, dest):
    with zipfile.ZipFile(good) as zf:
        zf.extractall(dest)
    return dest


def make_not_zip(good, dest):
    dest.write_bytes(random.Random(1).randbytes(4096))
    return dest


def make_renamed_plant(good, dest):
    """A plant whose modelDescription calls theta_arm theta_link: connected by name, the loop lacks it."""
    return rebuild(good, dest, lambda xml: xml.replace('name="theta_arm"', 'name="theta_link"'))


#: case -> (maker, the file name given, a fragment of the one-line problem naming the rule,
#: the row of ``python -m cosim check`` that fails).
CASES = {
    "bomb": (make_bomb, "bomb.fmu", "compression ratio over 100:1 (zip bomb?): 'resources/zeros.bin'", "zip"),
    "absolute": (make_absolute, "absolute.fmu", "'/tmp/cosim_absolute_evil.txt' (absolute path)", "zip"),
    "backslash": (make_backslash, "backslash.fmu", "(backslash)", "zip"),
    "colon": (make_colon, "colon.fmu", "'C:/evil.txt' (drive letter or colon)", "zip"),
    "dotdot": (make_dotdot, "dotdot.fmu", "'resources/../../evil.txt' ('..' component)", "zip"),
    "empty-name": (make_empty_name, "empty.fmu", "'' (empty name)", "zip"),
    "nul": (make_nul, "nul.fmu", "(NUL byte)", "zip"),
    "symlink": (make_symlink, "symlink.fmu", "symbolic link member: 'resources/link'", "zip"),
    "duplicate": (make_duplicate, "duplicate.fmu", "duplicate member name: 'modelDescription.xml'", "zip"),
    "crc": (make_crc, "crc.fmu", "corrupt member 'resources/payload.txt' (CRC mismatch)", "zip"),
    "encrypted": (make_encrypted, "encrypted.fmu", "encrypted member: 'resources/secret.txt'", "zip"),
    "folder": (make_folder, "extracted", "a folder, not an FMU file", "zip"),
    "not-zip": (make_not_zip, "random.fmu", "not an FMU (not a zip archive)", "zip"),
    "path-identifier": (make_path_identifier, "pathid.fmu", "is not a C identifier", "modelDescription"),
    "blank-guid": (make_blank_guid, "guid.fmu", "guid ' ' is not well-formed", "modelDescription"),
    "doctype": (make_doctype, "doctype.fmu", "declares a DOCTYPE", "modelDescription"),
    "no-binary": (make_no_binary, "nobinary.fmu", f"no {BINARY} (binaries for win64)", "binary"),
    "wrong-identifier": (make_wrong_identifier, "identifier.fmu",
                         f"no binaries/{fmpy.platform}/OtherPlant{fmpy.sharedLibraryExtension} "
                         f"(binaries/{fmpy.platform} holds ArmPlant{fmpy.sharedLibraryExtension})", "binary"),
}


# -- fixtures and helpers --------------------------------------------------------------------------


@pytest.fixture(scope="module")
def bad(tmp_path_factory, plant_path) -> dict[str, Path]:
    """Every malformed FMU of CASES, made once."""
    folder = tmp_path_factory.mktemp("bad_fmus")
    return {case: make(plant_path, folder / name) for case, (make, name, _, _) in CASES.items()}


def cosim(*args, cwd: Path) -> subprocess.CompletedProcess:
    """``python -m cosim ARGS`` in ``cwd``, with a temporary folder of its own (``cwd/tmp``)."""
    (cwd / "tmp").mkdir(exist_ok=True)
    env = {**os.environ, "PYTHONPATH": str(ROOT), "TMPDIR": str(cwd / "tmp")}
    return subprocess.run([sys.executable, "-m", "cosim", *map(str, args)], cwd=cwd, env=env, capture_output=True,
                          text=True, timeout=300)


def error_lines(proc: subprocess.CompletedProcess) -> list[str]:
    return [line for line in proc.stderr.splitlines() if line.startswith("error:")]


def files_under(folder: Path) -> list[Path]:
    return [p for p in folder.rglob("*") if not p.is_dir()]


# -- every malformed FMU, through each door ----------------------------------------------------------


@pytest.mark.parametrize("case", CASES)
def test_inspect_fmu_names_the_fmu_and_the_rule(bad, case):
    problems = inspect_fmu(bad[case])
    fragment = CASES[case][2]
    assert len(problems) == 1 and fragment in problems[0], problems
    assert problems[0].startswith(f"{bad[case]}: ") and "\n" not in problems[0]


@pytest.mark.parametrize("case", CASES)
def test_extract_fmu_refuses_before_writing_anything(bad, case, tmp_path):
    dest = tmp_path / "dest"
    with pytest.raises(ArchiveError) as e:
        extract_fmu(bad[case], dest)
    assert CASES[case][2] in str(e.value)
    assert not dest.exists()
    assert not list(tmp_path.parent.glob("**/evil.txt")) and not Path("/tmp/cosim_absolute_evil.txt").exists()


@pytest.mark.parametrize("case", CASES)
def test_cosim_run_refuses_with_one_error_line(bad, case, fmu_dir, tmp_path):
    proc = cosim("run", "--no-build", "--plant", bad[case], "--fmus", fmu_dir, "--out", tmp_path / "out",
                 cwd=tmp_path)
    assert proc.returncode == 2, proc.stderr
    assert "Traceback" not in proc.stderr
    errors = error_lines(proc)
    assert len(errors) == 1 and CASES[case][2] in errors[0], proc.stderr
    assert errors[0].startswith(f"error: cannot run this system: plant: {bad[case]}: ")
    assert not (tmp_path / "out").exists()
    assert files_under(tmp_path / "tmp") == []  # nothing was extracted


@pytest.mark.parametrize("case", CASES)
def test_cosim_check_gives_a_fail_row(bad, case, tmp_path):
    proc = cosim("check", bad[case], cwd=tmp_path)
    assert proc.returncode == 1 and "Traceback" not in proc.stderr, proc.stderr
    row = CASES[case][3]
    lines = [line for line in proc.stdout.splitlines() if line.startswith(f"{row} ")]
    assert len(lines) == 1 and "| FAIL " in lines[0] and CASES[case][2] in lines[0], proc.stdout


# -- the rules in detail ---------------------------------------------------------------------------------


def test_the_bomb_is_refused_from_the_central_directory_alone(bad, monkeypatch):
    def no_reading(*args, **kwargs):
        raise AssertionError("a member was read")

    monkeypatch.setattr(zipfile.ZipFile, "open", no_reading)
    problems = inspect_fmu(bad["bomb"])
    assert len(problems) == 1 and "ratio over 100:1" in problems[0]
    assert bad["bomb"].stat().st_size < 2 * 1024**2  # 300 MiB of zeros in under 2 MiB


def test_the_size_limit(bad, monkeypatch):
    monkeypatch.setattr(archive, "MAX_TOTAL_BYTES", 100 * 1024**2)
    problems = inspect_fmu(bad["bomb"])
    assert any("would unpack to 300.7 MiB, over the 100.0 MiB limit (zip bomb?)" in p for p in problems), problems
    monkeypatch.setattr(archive, "MAX_RATIO", 10_000)
    assert len(inspect_fmu(bad["bomb"])) == 1


def test_the_ratio_rule_spares_small_members(plant_path, tmp_path):
    fmu = rebuild(plant_path, tmp_path / "zeros.fmu")
    with zipfile.ZipFile(fmu, "a", compression=zipfile.ZIP_DEFLATED, compresslevel=9) as zf:
        zf.writestr("resources/small_zeros.bin", bytes(archive.RATIO_MIN_BYTES))  # ~1000:1, but only 1 MiB
    assert inspect_fmu(fmu) == []


def test_the_checker_extracts_nothing_from_a_bomb(bad, monkeypatch):
    from cosim.check.battery import FAIL, SKIP, run_checks

    calls = []
    monkeypatch.setattr(archive, "extract_fmu", lambda *a, **k: calls.append(a))
    results = run_checks(bad["bomb"], isolate=False)
    assert results[0].status == FAIL and "zip bomb" in results[0].detail
    assert all(r.status == SKIP for r in results[1:]) and calls == []


def test_a_component_refuses_a_bad_fmu_and_leaves_nothing(bad, tmp_path):
    from cosim.master.fmu import Component, FMUError

    for case in ("bomb", "crc", "no-binary", "folder"):
        with pytest.raises(FMUError, match=re.escape(CASES[case][2])):
            Component(bad[case], "plant", workdir=str(tmp_path))
    assert list(tmp_path.iterdir()) == []


def test_good_fmus_pass_and_extract_only_this_platform(plant_path, controller_path, tmp_path):
    assert inspect_fmu(plant_path) == [] and inspect_fmu(controller_path) == []
    dest = extract_fmu(plant_path, tmp_path / "plant")
    names = {p.relative_to(dest).as_posix() for p in files_under(dest)}
    with zipfile.ZipFile(plant_path) as zf:
        wanted = {n for n in zf.namelist() if archive.needed_member(n)}
    assert names == wanted and "modelDescription.xml" in names and BINARY in names
    assert not any(n.startswith("binaries/") and not n.startswith(f"binaries/{fmpy.platform}/") for n in names)
    with pytest.raises(ArchiveError, match="cannot extract"):  # never over an existing file
        extract_fmu(plant_path, dest)
    assert {p.relative_to(dest).as_posix() for p in files_under(dest)} == names


def test_check_system_lists_every_problem_of_every_fmu(bad):
    from cosim.master.system import System, check_system

    problems = check_system(System({"controller": bad["symlink"], "plant": bad["crc"]}, ()))
    assert problems == [f"controller: {bad['symlink']}: symbolic link member: 'resources/link'",
                        f"plant: {bad['crc']}: corrupt member 'resources/payload.txt' (CRC mismatch)"]


# -- the plant-controller contract ---------------------------------------------------------------------


def test_the_loop_connections_are_the_contract(plant_path, controller_path):
    from cosim.master.system import ARM_LOOP, ARM_STATES, System, connect_by_name, missing_connections
    from plant_fmu.model import STATE_NAMES

    assert ARM_STATES == tuple(STATE_NAMES)
    comps = {"controller": controller_path, "plant": plant_path}
    assert missing_connections(System(comps, connect_by_name(comps))) == []
    assert missing_connections(System(comps, ())) == list(ARM_LOOP)
    swapped = {"controller": plant_path, "plant": plant_path}
    assert missing_connections(System(swapped, connect_by_name(swapped))) == list(ARM_LOOP)


def test_a_plant_given_as_controller_is_refused(plant_path, fmu_dir, tmp_path):
    proc = cosim("run", "--no-build", "--controller", plant_path, "--fmus", fmu_dir, "--out", tmp_path / "out",
                 cwd=tmp_path)
    assert proc.returncode == 2 and "Traceback" not in proc.stderr, proc.stderr
    errors = error_lines(proc)
    assert len(errors) == 1, proc.stderr
    assert errors[0].startswith(f"error: --controller {plant_path}: the loop needs controller.tau_in -> "
                                "plant.tau_in, plant.theta_motor -> controller.theta_motor, ")
    assert errors[0].endswith("plant.omega_arm -> controller.omega_arm; these are missing (docs/model.md §4)")
    assert not (tmp_path / "out").exists()


def test_a_plant_with_other_names_is_refused(plant_path, fmu_dir, tmp_path):
    renamed = make_renamed_plant(plant_path, tmp_path / "renamed.fmu")
    assert inspect_fmu(renamed) == []  # a sound FMU: only its names are wrong
    proc = cosim("run", "--no-build", "--plant", renamed, "--fmus", fmu_dir, "--out", tmp_path / "out", cwd=tmp_path)
    assert proc.returncode == 2 and "Traceback" not in proc.stderr, proc.stderr
    assert error_lines(proc) == [f"error: --plant {renamed}: the loop needs plant.theta_arm -> controller.theta_arm; "
                                 "these are missing (docs/model.md §4)"]


@pytest.mark.parametrize("plant", ["renamed", "bomb"])
def test_compare_refuses_before_any_run(plant, bad, plant_path, controller_path, tmp_path):
    fmus = tmp_path / "fmus"
    fmus.mkdir()
    if plant == "renamed":
        make_renamed_plant(plant_path, fmus / "ArmPlant.fmu")
        expect = "the loop needs plant.theta_arm -> controller.theta_arm; these are missing"
    else:
        shutil.copy(bad["bomb"], fmus / "ArmPlant.fmu")
        expect = f"cannot run this system: plant: {fmus / 'ArmPlant.fmu'}: compression ratio over 100:1"
    shutil.copy(controller_path, fmus)
    proc = cosim("compare", "--fmus", fmus, "--out", tmp_path / "out", "--quiet", cwd=tmp_path)
    assert proc.returncode == 2 and "Traceback" not in proc.stderr, proc.stderr
    errors = error_lines(proc)
    assert len(errors) == 1 and expect in errors[0], proc.stderr
    assert not list((tmp_path / "out").glob("*.csv"))


def test_an_ssd_keeps_its_own_connections(plant_path, controller_path, tmp_path):
    from cosim.master.system import ARM_LOOP, Connection, System, write_ssd

    comps = {"controller": controller_path, "plant": plant_path}
    absent = write_ssd(System(comps, (*ARM_LOOP, Connection("plant", "no_such", "controller", "theta_ref"))),
                       tmp_path / "absent.ssd")
    proc = cosim("run", "--system", absent, "--out", tmp_path / "out", cwd=tmp_path)
    assert proc.returncode == 2 and "Traceback" not in proc.stderr, proc.stderr
    assert error_lines(proc) == ["error: cannot run this system: connection plant.no_such -> controller.theta_ref: "
                                 "plant has no variable 'no_such'"]
    # an SSD that leaves a loop connection out is its author's choice: it runs
    partial = write_ssd(System(comps, ARM_LOOP[1:]), tmp_path / "partial.ssd")
    proc = cosim("run", "--system", partial, "--out", tmp_path / "out", "--t-end", "0.01", "--quiet", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
