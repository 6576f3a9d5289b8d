"""Opening an FMU archive safely: the one set of rules the master, ``check_system`` and the checker apply.

An FMU is a zip archive written by someone else. Before anything is extracted (or loaded),
:func:`inspect` decides, from the archive's central directory alone, whether it is safe to
unpack, then reads every member once to verify it, then reads the modelDescription and looks
for the binary of this platform. The rules, in that order; a later stage runs only when the
earlier ones found nothing, so one cause gives one problem, not a cascade:

archive (decided from the central directory, nothing read or written)
    the path is an existing regular file (not a folder: an extracted FMU is not accepted) and a
    zip archive; at most :data:`MAX_MEMBERS` members; no unsafe member name (empty, NUL byte,
    backslash, absolute, drive letter or colon, a ``..`` component); no name twice; no symbolic
    link or other special file (the Unix mode bits of ``external_attr``); no encrypted member
    and no compression method the zipfile module cannot read; at most :data:`MAX_TOTAL_BYTES`
    unpacked in all, and no member above :data:`RATIO_MIN_BYTES` unpacking to more than
    :data:`MAX_RATIO` times its compressed size (a zip bomb).
archive data (each member read once, to its end, in memory only)
    every member decompresses and matches its CRC-32.
modelDescription
    ``modelDescription.xml`` at the top, without a DOCTYPE, parses, is ``fmiModelDescription``
    with ``fmiVersion="2.0"`` and a ``guid`` (a non-blank normalizedString: what the binary
    compares in fmi2Instantiate, which only the binary knows) and has a ``CoSimulation`` element
    whose ``modelIdentifier`` is a C identifier (it names the binary file); fmpy reads it.
binary
    ``binaries/<platform>/<modelIdentifier><extension>`` is a member (``fmpy.platform``).

:func:`inspect_fmu` gives the problems as one line each, naming the FMU; :func:`extract_fmu`
applies the same rules, on the same open archive, before it writes anything, and then writes only
the members needed on this platform (every member except other platforms' binaries), verifying
each CRC again as it goes.
"""

from __future__ import annotations

import os
import re
import stat
import struct
import zipfile
import zlib
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from xml.etree import ElementTree
from xml.parsers import expat

import fmpy
from fmpy import read_model_description

#: fmpy's name of this platform's binaries folder (e.g. ``linux64``) and its library extension.
PLATFORM, LIBRARY_EXTENSION = fmpy.platform, fmpy.sharedLibraryExtension

#: Most bytes all members of an archive may unpack to (their declared sizes, summed).
MAX_TOTAL_BYTES = 1024**3
#: Most members an archive may have (each one a file to create).
MAX_MEMBERS = 10_000
#: Largest ratio of unpacked to compressed size of one member, for members above RATIO_MIN_BYTES.
MAX_RATIO = 100
#: Members unpacking to at most this many bytes are exempt from the ratio rule (small files
#: of one repeated byte legitimately compress far better than 100:1).
RATIO_MIN_BYTES = 1024**2
#: Names listed in one problem before "and N more".
MAX_LISTED = 5
#: Compression methods the zipfile module reads.
READABLE_METHODS = {zipfile.ZIP_STORED: "store", zipfile.ZIP_DEFLATED: "deflate",
                    zipfile.ZIP_BZIP2: "bzip2", zipfile.ZIP_LZMA: "lzma"}

_C_IDENTIFIER = re.compile(r"[A-Za-z_][A-Za-z0-9_]*\Z")
_CHUNK = 1024**2
#: What the zipfile module raises on a damaged archive.
_CORRUPT = (zipfile.BadZipFile, zipfile.LargeZipFile, zlib.error, EOFError, ValueError, struct.error,
            NotImplementedError)


class ArchiveError(Exception):
    """The FMU may not be opened: :attr:`problems` are its problems, one line each, naming the FMU."""

    def __init__(self, problems: Sequence[str]):
        self.problems = list(problems)
        super().__init__("; ".join(self.problems))


@dataclass(frozen=True)
class Problem:
    """One broken rule: ``rule`` a short name (e.g. ``"ratio"``), ``text`` one line without the FMU's name."""

    rule: str
    text: str

    def __str__(self) -> str:
        return self.text


@dataclass
class Inspection:
    """What :func:`inspect` found: the problems of each stage (a stage not reached has none)
    and, when read, the members, the modelDescription (fmpy's) and its modelIdentifier."""

    path: Path
    archive: list[Problem] = field(default_factory=list)
    description: list[Problem] = field(default_factory=list)
    binary: list[Problem] = field(default_factory=list)
    infos: list[zipfile.ZipInfo] = field(default_factory=list)
    md: object | None = None
    model_identifier: str | None = None

    @property
    def problems(self) -> list[Problem]:
        return self.archive + self.description + self.binary

    @property
    def unpacked_bytes(self) -> int:
        return sum(i.file_size for i in self.infos)

    def messages(self) -> list[str]:
        """The problems as one line each: ``<path>: <text>``."""
        return [f"{self.path}: {p.text}" for p in self.problems]


def needed_member(name: str) -> bool:
    """Whether a member is extracted for this platform: everything but other platforms' binaries."""
    return not name.startswith("binaries/") or name.startswith(f"binaries/{PLATFORM}/")


def binary_member(model_identifier: str) -> str:
    """The archive member holding the binary for this platform."""
    return f"binaries/{PLATFORM}/{model_identifier}{LIBRARY_EXTENSION}"


def inspect_fmu(path: str | Path) -> list[str]:
    """The problems that make the FMU at ``path`` unsafe or unusable to open, one line each
    (``<path>: <what is wrong>``); empty when it may be extracted and loaded."""
    return inspect(path).messages()


def inspect(path: str | Path) -> Inspection:
    """Apply every rule of this module to the FMU at ``path``, extracting nothing."""
    path = Path(path)
    result = Inspection(path)
    result.archive = _file_problems(path)
    if result.archive:
        return result
    try:
        with zipfile.ZipFile(path) as zf:
            _inspect_open(zf, result)
    except _CORRUPT as e:
        result.archive.append(Problem("zip", f"corrupt zip archive: {e}"))
    except OSError as e:
        result.archive.append(Problem("file", f"cannot read: {e.strerror or e}"))
    return result


def extract_fmu(path: str | Path, dest: str | Path,
                include: Callable[[str], bool] = needed_member) -> Path:
    """Extract the FMU at ``path`` into the folder ``dest`` (created if absent) and return ``dest``.

    The rules of :func:`inspect` are applied first, on the archive as it is opened for the
    extraction; any problem raises :class:`ArchiveError` before anything is written. Only the
    members ``include`` accepts are written (by default all but other platforms' binaries),
    none of them over an existing file, each no larger than declared and with its CRC checked
    again as it is written; a member failing that removes what was written and raises
    :class:`ArchiveError`.
    """
    path, dest = Path(path), Path(dest)
    result = Inspection(path)
    result.archive = _file_problems(path)
    if result.archive:
        raise ArchiveError(result.messages())
    def members(zf: zipfile.ZipFile) -> list[zipfile.ZipInfo]:
        _inspect_open(zf, result)
        if result.problems:
            raise ArchiveError(result.messages())
        return [info for info in result.infos if include(info.filename)]

    return _extract_checked(path, dest, members)


def extract_zip(path: str | Path, dest: str | Path) -> Path:
    """Extract a zip archive that is not itself an FMU (an SSP ``.ssp``) into ``dest`` and return ``dest``.

    The archive rules of :func:`inspect` (names, links, members, sizes, ratio, then every CRC)
    apply as to an FMU, before anything is written; the FMU rules (modelDescription, binary) do
    not: the FMUs inside are inspected as components. Every member is written, none over an
    existing file; any problem raises :class:`ArchiveError` (one line each, naming the archive)
    and leaves nothing behind.
    """
    path, dest = Path(path), Path(dest)
    problems = _file_problems(path)
    if problems and problems[0].rule == "zip":
        problems = [Problem("zip", "not a zip archive")]
    if problems:
        raise ArchiveError([f"{path}: {p.text}" for p in problems])
    def members(zf: zipfile.ZipFile) -> list[zipfile.ZipInfo]:
        infos = zf.infolist()
        problems = _directory_problems(infos) or _data_problems(zf, infos)
        if problems:
            raise ArchiveError([f"{path}: {p.text}" for p in problems])
        return infos

    return _extract_checked(path, dest, members)


def _extract_checked(path: Path, dest: Path, members: Callable[[zipfile.ZipFile], list[zipfile.ZipInfo]]) -> Path:
    """Open ``path``, let ``members`` check it (raising ArchiveError) and name what to write, then
    write those members into ``dest``; any failure removes what was written."""
    written: list[Path] = []
    try:
        with zipfile.ZipFile(path) as zf:
            infos = members(zf)
            if not dest.exists():
                dest.mkdir(parents=True)
                written.append(dest)
            root = os.path.realpath(dest)
            for info in infos:
                _extract_member(zf, info, dest, root, written)
    except ArchiveError:
        _remove(written)
        raise
    except (*_CORRUPT, OSError) as e:
        _remove(written)
        raise ArchiveError([f"{path}: cannot extract into {dest}: {e}"]) from None
    return dest


# -- the stages ------------------------------------------------------------------------------------


def _file_problems(path: Path) -> list[Problem]:
    if not path.exists():
        return [Problem("file", "no such file")]
    if path.is_dir():
        return [Problem("file", "a folder, not an FMU file (give the .fmu archive, not an extracted FMU)")]
    if not path.is_file():
        return [Problem("file", "not a regular file")]
    try:
        if not zipfile.is_zipfile(path):
            return [Problem("zip", "not an FMU (not a zip archive)")]
    except OSError as e:
        return [Problem("file", f"cannot read: {e.strerror or e}")]
    return []


def _inspect_open(zf: zipfile.ZipFile, result: Inspection) -> None:
    """Every stage on an open archive, each only when the ones before found nothing."""
    result.infos = zf.infolist()
    result.archive += _directory_problems(result.infos)
    if not result.archive:
        result.archive += _data_problems(zf, result.infos)
    if result.archive:
        return
    result.description, result.md, result.model_identifier = _description_problems(zf, result.path)
    if result.description:
        return
    result.binary = _binary_problems(result.infos, result.model_identifier)


def _listing(items: Sequence[str]) -> str:
    shown = ", ".join(items[:MAX_LISTED])
    more = len(items) - MAX_LISTED
    return shown + (f" and {more} more" if more > 0 else "")


def _plural(items: Sequence, word: str) -> str:
    return word + ("s" if len(items) > 1 else "")


def _size(n: float) -> str:
    for unit, scale in (("GiB", 1024**3), ("MiB", 1024**2), ("KiB", 1024)):
        if n >= scale:
            return f"{n / scale:.1f} {unit}"
    return f"{n:.0f} B"


def unsafe_name(name: str) -> str | None:
    """Why a member name could escape the extraction folder (here or on Windows), or None.

    ``name`` is the name exactly as stored (``ZipInfo.orig_filename``: zipfile cuts a name at a NUL).
    """
    if not name:
        return "empty name"
    if "\x00" in name:
        return "NUL byte"
    # Windows treats a backslash as a separator, so "..\\x" climbs there even if not here.
    if "\\" in name:
        return "backslash"
    if name.startswith("/"):
        return "absolute path"
    if ":" in name:
        return "drive letter or colon"
    if ".." in name.split("/"):
        return "'..' component"
    return None


def _directory_problems(infos: list[zipfile.ZipInfo]) -> list[Problem]:
    """The rules decided from the central directory alone."""
    problems = []
    if len(infos) > MAX_MEMBERS:
        problems.append(Problem("members", f"{len(infos)} members (limit {MAX_MEMBERS})"))
    unsafe = [f"{i.orig_filename!r} ({why})" for i in infos if (why := unsafe_name(i.orig_filename))]
    if unsafe:
        problems.append(Problem("name", f"unsafe member {_plural(unsafe, 'path')}: {_listing(unsafe)}"))
    seen: set[str] = set()
    twice = []
    for i in infos:
        if i.orig_filename in seen and repr(i.orig_filename) not in twice:
            twice.append(repr(i.orig_filename))
        seen.add(i.orig_filename)
    if twice:
        problems.append(Problem("duplicate", f"duplicate member {_plural(twice, 'name')}: {_listing(twice)}"))
    links, special = [], []
    for i in infos:
        mode = i.external_attr >> 16  # the Unix mode, when the archiver stored one
        kind = stat.S_IFMT(mode)
        if stat.S_ISLNK(mode):
            links.append(repr(i.orig_filename))
        elif kind and kind not in (stat.S_IFREG, stat.S_IFDIR):
            special.append(f"{i.orig_filename!r} (mode {oct(mode)})")
    if links:
        problems.append(Problem("symlink", f"symbolic link {_plural(links, 'member')}: {_listing(links)}"))
    if special:
        problems.append(Problem("special", f"special file {_plural(special, 'member')}: {_listing(special)}"))
    encrypted = [repr(i.orig_filename) for i in infos if i.flag_bits & 0x1]
    if encrypted:
        problems.append(Problem("encrypted", f"encrypted {_plural(encrypted, 'member')}: {_listing(encrypted)}"))
    methods = [f"{i.orig_filename!r} (method {i.compress_type})" for i in infos
               if i.compress_type not in READABLE_METHODS]
    if methods:
        problems.append(Problem("compression", f"unsupported compression {_plural(methods, 'method')}: "
                                               f"{_listing(methods)}"))
    total = sum(i.file_size for i in infos)
    if total > MAX_TOTAL_BYTES:
        problems.append(Problem("size", f"would unpack to {_size(total)}, over the {_size(MAX_TOTAL_BYTES)} "
                                        "limit (zip bomb?)"))
    dense = [f"{i.orig_filename!r} ({_size(i.file_size)} from {_size(i.compress_size)})" for i in infos
             if i.file_size > RATIO_MIN_BYTES and i.file_size > MAX_RATIO * i.compress_size]
    if dense:
        problems.append(Problem("ratio", f"compression ratio over {MAX_RATIO}:1 (zip bomb?): {_listing(dense)}"))
    return problems


def _data_problems(zf: zipfile.ZipFile, infos: list[zipfile.ZipInfo]) -> list[Problem]:
    """Each member read to its end (in memory, a chunk at a time): it must decompress and match its CRC."""
    bad = []
    for info in infos:
        if info.is_dir():
            continue
        try:
            with zf.open(info) as f:
                while f.read(_CHUNK):
                    pass
        except zipfile.BadZipFile as e:
            why = "CRC mismatch" if "CRC" in str(e) else str(e)
            bad.append(f"{info.orig_filename!r} ({why})")
        except (zlib.error, EOFError, OSError, ValueError, NotImplementedError, RuntimeError) as e:
            bad.append(f"{info.orig_filename!r} ({type(e).__name__}: {e})")
    if bad:
        return [Problem("crc", f"corrupt {_plural(bad, 'member')} {_listing(bad)}")]
    return []


class _Doctype(Exception):
    pass


def _refuse_doctype(*_args) -> None:
    raise _Doctype


def _description_problems(zf: zipfile.ZipFile, path: Path):
    """``(problems, fmpy's model description or None, modelIdentifier or None)``."""
    if "modelDescription.xml" not in zf.namelist():
        return [Problem("modelDescription", "no modelDescription.xml at the top of the archive")], None, None
    xml = zf.read("modelDescription.xml")
    # No DTD: nothing an FMI 2.0 modelDescription needs, and the door to entity expansion.
    guard = expat.ParserCreate()
    guard.StartDoctypeDeclHandler = _refuse_doctype
    guard.EntityDeclHandler = _refuse_doctype
    try:
        guard.Parse(xml, True)
    except _Doctype:
        return [Problem("modelDescription", "modelDescription.xml declares a DOCTYPE (not accepted)")], None, None
    except expat.ExpatError:
        pass  # reported by the parse below, with ElementTree's words
    # The version first, read here: fmpy's reader may choke on an FMI 1.0 or 3.0 file in ways
    # that would hide the one thing worth saying, the version.
    try:
        root = ElementTree.fromstring(xml)
    except ElementTree.ParseError as e:
        return [Problem("modelDescription", f"modelDescription.xml does not parse: {e}")], None, None
    if root.tag != "fmiModelDescription":
        return [Problem("modelDescription", f"root element is <{root.tag}>, not <fmiModelDescription>")], None, None
    version = root.get("fmiVersion")
    if version is None:
        return [Problem("fmiVersion", "no fmiVersion attribute")], None, None
    if version != "2.0":
        return [Problem("fmiVersion", f"FMI version {version} is not supported (need 2.0)")], None, None
    problems = []
    cs = root.find("CoSimulation")
    identifier = cs.get("modelIdentifier") if cs is not None else None
    if cs is None:
        kind = "Model Exchange only" if root.find("ModelExchange") is not None else "no CoSimulation element"
        problems.append(Problem("coSimulation", f"not a co-simulation FMU ({kind})"))
    elif not identifier:
        problems.append(Problem("modelIdentifier", "CoSimulation has no modelIdentifier"))
    elif not _C_IDENTIFIER.match(identifier):
        problems.append(Problem("modelIdentifier", f"modelIdentifier {identifier!r} is not a C identifier "
                                                   "(it names the binary file)"))
    guid = root.get("guid")
    if guid is None:
        problems.append(Problem("guid", "no guid attribute"))
    elif not guid.strip() or any(ord(c) < 0x20 or ord(c) == 0x7F for c in guid):
        problems.append(Problem("guid", f"guid {guid!r} is not well-formed (need a non-blank string "
                                        "without control characters)"))
    if problems:
        return problems, None, None
    try:
        # An open file, not the name: fmpy would parse a zip named "*.xml" as bare XML.
        with path.open("rb") as f:
            md = read_model_description(f, validate=False)
    except Exception as e:  # noqa: BLE001 - fmpy raises bare Exception and KeyError alike
        return [Problem("modelDescription", f"fmpy cannot read modelDescription.xml: {type(e).__name__}: {e}")], \
            None, None
    return [], md, identifier


def _binary_problems(infos: list[zipfile.ZipInfo], identifier: str) -> list[Problem]:
    wanted = binary_member(identifier)
    names = {i.filename for i in infos if not i.is_dir()}
    if wanted in names:
        return []
    here = sorted(n.split("/", 2)[2] for n in names if n.startswith(f"binaries/{PLATFORM}/"))
    platforms = sorted({n.split("/")[1] for n in names if n.startswith("binaries/") and n.count("/") >= 2})
    if here:
        have = f"binaries/{PLATFORM} holds {_listing(here)}"
    else:
        have = f"binaries for {_listing(platforms)}" if platforms else "no binaries at all"
    return [Problem("binary", f"no {wanted} ({have})")]


# -- extraction ------------------------------------------------------------------------------------


def _extract_member(zf: zipfile.ZipFile, info: zipfile.ZipInfo, dest: Path, root: str,
                    written: list[Path]) -> None:
    """Write one vetted member under ``dest``; ``written`` collects what was created, to undo it."""
    parts = [p for p in info.filename.split("/") if p]
    target = dest.joinpath(*parts)
    # The names were vetted; this only makes sure no folder on the way is a link out of dest.
    if not os.path.realpath(target).startswith(root + os.sep):
        raise ArchiveError([f"{zf.filename}: member {info.filename!r} would land outside {dest}"])
    for sub in reversed(Path(*parts).parents[:-1]):  # the folders on the way, outermost first
        folder = dest / sub
        if not folder.exists():
            folder.mkdir()
            written.append(folder)
    if info.is_dir():
        if not target.exists():
            target.mkdir()
            written.append(target)
        return
    left = info.file_size
    with zf.open(info) as src, open(target, "xb") as out:
        written.append(target)
        while chunk := src.read(_CHUNK):
            left -= len(chunk)
            if left < 0:
                raise ArchiveError([f"{zf.filename}: member {info.filename!r} is larger than declared"])
            out.write(chunk)


def _remove(written: list[Path]) -> None:
    """Undo an extraction: the files written, then the folders made (deepest first)."""
    for p in reversed(written):
        try:
            if p.is_dir() and not p.is_symlink():
                p.rmdir()
            else:
                p.unlink()
        except OSError:
            pass
