"""What every FMU ships beside its binary: ``documentation/index.html`` and a reference result.

Applies to any FMU once it is built (ArmPlant, TSPDCController, ArmPlantC, LinearController, …):

1. :func:`paper_signals` runs the paper's closed loop (plant + controller connected by name,
   arm at 2°, :data:`control_design.scenario.PAPER_T_END` s at :data:`~control_design.scenario.PAPER_STEP`)
   once with :func:`cosim.master.loop.run` and keeps every input the loop applied.
2. :func:`reference_result` runs one FMU alone over its own DefaultExperiment, its inputs
   driven by those signals (sample and hold at the communication points: the plant gets the
   loop's torque, a controller the loop's measured states, an input the loop does not feed its
   start value), and renders ``<Model>_in.csv``, ``<Model>_ref.csv`` and ``<Model>_ref.opt`` in
   the layout of the FMI cross-check rules (quoted names, time first, at most
   :data:`MAX_REF_COLUMNS` outputs).
3. :func:`add_documentation` rewrites the archive atomically with ``documentation/index.html``
   (description, interface table of :mod:`cosim.build.docgen`, how to connect it to its
   partners, the reference plot), the plot PNG and those files; every other member is kept
   as it was (same bytes, same zip entry).
4. :func:`write_cross_check` lays documented FMUs out as the FMI cross-check repository expects:
   ``fmus/2.0/cs/<platform>/ts-pdc-cosim/<version>/<Model>/`` with ``<Model>.fmu``,
   ``_ref.csv``, ``_ref.opt``, ``_in.csv`` and a ``ReadMe.md``; :func:`validate_cross_check`
   runs fmpy's validation of such a folder.
"""

from __future__ import annotations

import html
import io
import math
import zipfile
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import fmpy
import numpy as np
from fmpy import read_model_description

from atomicio.files import atomic_path, atomic_write_bytes, atomic_write_text
from control_design.scenario import PAPER_START, PAPER_STEP, PAPER_T_END
from cosim.build import BuildError
from cosim.build.docgen import interface_table
from cosim.build.metadata import PROJECT, project_version
from cosim.master.loop import Schedule, run
from cosim.master.system import System, connect_by_name

#: The folder of the archive that holds the documentation (FMI 2.0 §2.3).
DOC_DIR = "documentation"
#: Most output columns of a ``_ref.csv`` (the cross-check rules recommend at most 10 variables).
MAX_REF_COLUMNS = 10
#: Largest CSV file the cross-check rules accept (bytes).
MAX_CSV_BYTES = 1_000_000
#: The exporting tool, as the cross-check folder names it.
#: Time between the rows of a ``_ref.csv`` (s): every 10th communication point of the paper's 1 ms step
#: (the ``_in.csv`` keeps every one). ``_ref.opt`` says so as OutputIntervalLength.
REF_OUTPUT_INTERVAL = 0.01
#: The relative tolerance written to ``_ref.opt`` when the DefaultExperiment gives none.
DEFAULT_REL_TOL = 1e-4


@dataclass(frozen=True)
class Experiment:
    """An FMU's DefaultExperiment: start and stop time (s), communication step (s), tolerance."""

    start: float
    stop: float
    step: float
    tolerance: float | None

    @property
    def n_steps(self) -> int:
        return int(round((self.stop - self.start) / self.step))

    def times(self) -> np.ndarray:
        """The communication points, shape (n_steps + 1,), s."""
        return self.start + np.arange(self.n_steps + 1) * self.step


def default_experiment(md) -> Experiment:
    """The DefaultExperiment of fmpy's model description ``md``; the paper's 0–3 s at 1 ms where it
    says nothing."""
    de = md.defaultExperiment

    def value(name: str, default: float | None) -> float | None:
        text = getattr(de, name, None) if de is not None else None
        return float(text) if text not in (None, "") else default

    exp = Experiment(value("startTime", 0.0), value("stopTime", PAPER_T_END), value("stepSize", PAPER_STEP),
                     value("tolerance", None))
    if not (exp.stop > exp.start and 0 < exp.step <= exp.stop - exp.start):
        raise BuildError(f"{md.modelName}: DefaultExperiment {exp} has no communication step to run")
    return exp


@dataclass(frozen=True)
class Signals:
    """The inputs a closed loop applied, by variable name: ``time`` shape (n,) in s, each of
    ``inputs`` shape (n,) in the variable's unit, held from its time to the next."""

    time: np.ndarray
    inputs: dict[str, np.ndarray]
    description: str

    def held(self, name: str, t: np.ndarray) -> np.ndarray | None:
        """Input ``name`` sampled and held at the times ``t`` (s), or None when the loop has no such input."""
        if name not in self.inputs:
            return None
        k = np.clip(np.searchsorted(self.time, t + 1e-12, side="right") - 1, 0, len(self.time) - 1)
        return self.inputs[name][k]


def paper_signals(plant: str | Path, controller: str | Path, workdir: str | None = None) -> Signals:
    """Run the paper's closed loop (Gauss–Seidel, controller then plant) once and keep its inputs."""
    components = {"controller": Path(controller), "plant": Path(plant)}
    system = System(components, connect_by_name(components), {c: dict(v) for c, v in PAPER_START.items()})
    result = run(system, PAPER_T_END, PAPER_STEP, workdir=workdir)
    if result.error:
        raise BuildError(f"the paper's closed loop of {plant} and {controller} failed: {result.error}")
    data = result.array()
    inputs = {c.end_connector: data[:, result.columns.index(f"{c.end_element}.{c.end_connector}")]
              for c in system.connections}
    theta0 = math.degrees(PAPER_START["plant"]["theta_arm_0"])
    return Signals(data[:, 0], inputs, f"the paper's closed loop of {Path(plant).name} and {Path(controller).name} "
                   f"(arm at {theta0:g} deg, {PAPER_T_END:g} s at h = {PAPER_STEP:g} s, Gauss-Seidel)")


@dataclass(frozen=True)
class Reference:
    """One FMU's reference result: the texts of its cross-check files and what they hold.

    ``in_csv`` is None for an FMU without inputs. ``outputs`` and ``inputs`` map the names in
    the CSVs to their columns at every communication point, shape (n_steps + 1,), sampled at
    ``time`` (s); ``ref_csv`` holds every :func:`output_stride`-th row of ``outputs``.
    """

    model: str
    experiment: Experiment
    time: np.ndarray
    inputs: dict[str, np.ndarray]
    outputs: dict[str, np.ndarray]
    in_csv: str | None
    ref_csv: str
    ref_opt: str
    source: str

    def files(self) -> dict[str, str]:
        """Cross-check file name → text."""
        out = {f"{self.model}_ref.csv": self.ref_csv, f"{self.model}_ref.opt": self.ref_opt}
        if self.in_csv is not None:
            out[f"{self.model}_in.csv"] = self.in_csv
        return out


def model_name(md) -> str:
    """The ``<Model>`` of the cross-check files: the co-simulation model identifier (the FMU's file name)."""
    return md.coSimulation.modelIdentifier


def reference_columns(md, limit: int = MAX_REF_COLUMNS) -> list[str]:
    """The outputs a ``_ref.csv`` holds: scalars first, then array elements, at most ``limit``.

    Names with a comma (``K[1,2]``) would break the CSV header and are left out.
    """
    outs = [v.name for v in md.modelVariables if v.causality == "output" and "," not in v.name]
    return ([n for n in outs if "[" not in n] + [n for n in outs if "[" in n])[:limit]


def csv_text(time: np.ndarray, columns: dict[str, np.ndarray], booleans: set[str] = frozenset()) -> str:
    """A CSV file of the cross-check rules: ``"time"`` and the quoted names, then one row per time;
    Reals with 17 significant digits (they read back as the same doubles), Booleans as 0 and 1."""
    names = list(columns)
    lines = [",".join(f'"{n}"' for n in ["time", *names])]
    cols = [np.asarray(columns[n], dtype=float) for n in names]
    for k, t in enumerate(np.asarray(time, dtype=float)):
        cells = [repr(float(t))]
        for n, c in zip(names, cols):
            cells.append(str(int(c[k] != 0)) if n in booleans else repr(float(c[k])))
        lines.append(",".join(cells))
    return "\n".join(lines) + "\n"


def output_stride(exp: Experiment) -> int:
    """Communication steps between two rows of a ``_ref.csv`` (at least 1, dividing the run)."""
    stride = max(1, int(round(REF_OUTPUT_INTERVAL / exp.step)))
    return stride if exp.n_steps % stride == 0 else 1


def ref_opt_text(exp: Experiment) -> str:
    """``<Model>_ref.opt``: the options the reference was made with (cross-check rules §9.1.4)."""
    tol = exp.tolerance if exp.tolerance is not None else DEFAULT_REL_TOL
    return (f"StartTime,{exp.start!r}\nStopTime,{exp.stop!r}\nStepSize,{exp.step!r}\nRelTol,{tol!r}\n"
            f"OutputIntervalLength,{output_stride(exp) * exp.step!r}\n")


def _start_value(v) -> float:
    if v.start in (None, ""):
        return 0.0
    return 1.0 if str(v.start).lower() == "true" else 0.0 if str(v.start).lower() == "false" else float(v.start)


def reference_result(fmu: str | Path, signals: Signals, workdir: str | None = None) -> Reference:
    """Simulate ``fmu`` alone over its DefaultExperiment with the master, inputs from ``signals``.

    Each input is held over each communication step at the loop's value at its start (an input
    the loop does not feed stays at its start value); the ``_in.csv`` has one row per communication
    point, so an importer stepping at the ``_ref.opt`` StepSize applies exactly these values.
    Raises BuildError when the run fails or a CSV exceeds the cross-check size limit.
    """
    fmu = Path(fmu)
    md = read_model_description(str(fmu))
    exp = default_experiment(md)
    name = model_name(md)
    t = exp.times()
    in_vars = [v for v in md.modelVariables if v.causality == "input"]
    inputs: dict[str, np.ndarray] = {}
    for v in in_vars:
        held = signals.held(v.name, t)
        inputs[v.name] = held if held is not None else np.full(len(t), _start_value(v))
    schedule = None
    if inputs:
        values = np.column_stack([inputs[v.name] for v in in_vars])
        schedule = Schedule(tuple(float(x) for x in t), tuple(f"m.{v.name}" for v in in_vars),
                            tuple(tuple(float(x) for x in row) for row in values))
    result = run(System({"m": fmu}, ()), exp.stop, exp.step, t0=exp.start, schedule=schedule, workdir=workdir)
    if result.error:
        raise BuildError(f"{fmu}: the reference run failed: {result.error}")
    data = result.array()
    outputs = {n: data[:, result.columns.index(f"m.{n}")] for n in reference_columns(md)}
    booleans = {v.name for v in md.modelVariables if v.type == "Boolean"}
    rows = slice(None, None, output_stride(exp))  # keeps the last row: the stride divides the run
    ref_csv = csv_text(data[rows, 0], {n: c[rows] for n, c in outputs.items()}, booleans)
    in_csv = csv_text(t, inputs, booleans) if inputs else None
    for what, text in (("_ref.csv", ref_csv), ("_in.csv", in_csv)):
        if text is not None and len(text.encode()) > MAX_CSV_BYTES:
            raise BuildError(f"{fmu}: {name}{what} would be {len(text.encode())} bytes, above the cross-check "
                             f"limit of {MAX_CSV_BYTES}")
    fed = [v.name for v in in_vars if v.name in signals.inputs]
    source = (f"inputs {', '.join(fed)} from {signals.description}" if fed else "no input from the loop")
    if len(fed) < len(in_vars):
        source += "; " + ", ".join(f"{v.name} = {_start_value(v):g}" for v in in_vars if v.name not in fed)
        source += " (start value)"
    return Reference(name, exp, data[:, 0], inputs, outputs, in_csv, ref_csv, ref_opt_text(exp), source)


# -- documentation ------------------------------------------------------------------------------

def plot_png(ref: Reference, units: dict[str, str]) -> bytes:
    """The reference result as a PNG: one panel per unit, outputs first, then the inputs."""
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib.figure import Figure

    groups: dict[tuple[str, str], list[str]] = {}
    for kind, series in (("output", ref.outputs), ("input", ref.inputs)):
        for n in series:
            groups.setdefault((kind, units.get(n) or "1"), []).append(n)
    height = 1.9 * len(groups) + 0.6
    fig = Figure(figsize=(7.0, height), dpi=80)  # fixed margins: constrained layout costs seconds a plot
    fig.subplots_adjust(left=0.12, right=0.97, top=1 - 0.45 / height, bottom=0.45 / height, hspace=0.15)
    axes = fig.subplots(len(groups), 1, sharex=True, squeeze=False)[:, 0]
    for ax, ((kind, unit), names) in zip(axes, groups.items()):
        for n in names:
            ax.plot(ref.time, (ref.outputs if kind == "output" else ref.inputs)[n], lw=1.0, label=n)
        ax.set_ylabel(f"{kind}s [{unit}]")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, ncol=min(len(names), 5), loc="upper right")  # "best" searches: slow
    axes[-1].set_xlabel("time [s]")
    fig.suptitle(f"{ref.model}: reference result", fontsize=10)
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    return buf.getvalue()


def _markdown_table_html(markdown: str) -> str:
    """The table :func:`cosim.build.docgen.interface_table` writes, as HTML (one table maker only)."""
    out = []
    rows = [line for line in markdown.splitlines() if line.startswith("|")]
    for k, line in enumerate(rows):
        if k == 1:  # the |---| line
            continue
        cells = [c.strip() for c in line.strip().strip("|").split(" | ")]
        tag = "th" if k == 0 else "td"
        out.append("<tr>" + "".join(f"<{tag}>{_inline(c)}</{tag}>" for c in cells) + "</tr>")
    return "<table>\n" + "\n".join(out) + "\n</table>"


def _inline(text: str) -> str:
    """Markdown ``code`` spans and **bold** of a docgen cell, as HTML."""
    parts = html.escape(text.strip("|").strip()).split("`")
    text = "".join(f"<code>{p}</code>" if k % 2 else p for k, p in enumerate(parts))
    bold = text.split("**")
    return "".join(f"<strong>{p}</strong>" if k % 2 else p for k, p in enumerate(bold))


def connections(fmu: str | Path, partners: Sequence[str | Path]) -> list[tuple[str, str, str, str]]:
    """``(from model, output, to model, input)`` for every connection by name between ``fmu`` and
    each partner (:func:`cosim.master.system.connect_by_name`, the rule of docs/model.md §4)."""
    me = read_model_description(str(fmu)).modelName
    out = []
    for p in partners:
        if Path(p).resolve() == Path(fmu).resolve():
            continue
        other = read_model_description(str(p)).modelName
        names = {me: Path(fmu), other: Path(p)} if other != me else {}
        out += [(c.start_element, c.start_connector, c.end_element, c.end_connector) for c in connect_by_name(names)]
    return out


def index_html(fmu: str | Path, ref: Reference, partners: Sequence[str | Path] = ()) -> str:
    """``documentation/index.html`` of ``fmu``: what it is, its interface, how to connect it, its reference."""
    md = read_model_description(str(fmu))
    e = html.escape
    exp = ref.experiment
    conns = connections(fmu, partners)
    head = interface_table(fmu).split("\n\n", 1)
    parts = [
        "<!DOCTYPE html>", '<html lang="en">', "<head>", '<meta charset="utf-8">',
        f"<title>{e(md.modelName)}</title>",
        "<style>body{font-family:sans-serif;max-width:60em;margin:1em auto;line-height:1.4}"
        "table{border-collapse:collapse}td,th{border:1px solid #bbb;padding:2px 6px;text-align:left}"
        "code{font-size:95%}</style>", "</head>", "<body>",
        f"<h1>{e(md.modelName)}</h1>",
        f"<p>{e(md.description or '')}</p>",
        f"<p>{_inline(head[0])}. GUID <code>{e(md.guid)}</code>, generated by {e(md.generationTool or 'unknown')}"
        f"{' on ' + e(md.generationDateAndTime) if md.generationDateAndTime else ''}. Default experiment: "
        f"{exp.start:g} to {exp.stop:g} s, communication step {exp.step:g} s.</p>",
        "<h2>How to connect it</h2>",
    ]
    if conns:
        parts += ["<p>Outputs feed the inputs of the same name (docs/model.md &sect;4 of ts-pdc-cosim):</p>",
                  "<table>", "<tr><th>from</th><th>output</th><th>to</th><th>input</th></tr>"]
        parts += [f"<tr><td>{e(a)}</td><td><code>{e(b)}</code></td><td>{e(c)}</td><td><code>{e(d)}</code></td></tr>"
                  for a, b, c, d in conns]
        parts += ["</table>"]
    else:
        parts += ["<p>Inputs and outputs connect by name to an FMU with the matching interface.</p>"]
    unfed = [v.name for v in md.modelVariables if v.causality == "input"
             and not any(c[2] == md.modelName and c[3] == v.name for c in conns)]
    if unfed and conns:
        parts += [f"<p>Not fed by a partner (set them, or leave their start values): "
                  f"{', '.join(f'<code>{e(n)}</code>' for n in unfed)}.</p>"]
    parts += ["<h2>Variables</h2>", _markdown_table_html(head[1] if len(head) > 1 else head[0]),
              "<h2>Reference result</h2>",
              f"<p>The FMU alone over its default experiment, {e(ref.source)}, stepped by the ts-pdc-cosim "
              f"master at {exp.step:g} s with each input held over the step. The files of the FMI cross-check "
              f"rules: <a href=\"{e(ref.model)}_ref.csv\">{e(ref.model)}_ref.csv</a> (outputs every "
              f"{output_stride(exp) * exp.step:g} s), "
              + (f"<a href=\"{e(ref.model)}_in.csv\">{e(ref.model)}_in.csv</a> (inputs, one row per "
                 "communication point), " if ref.in_csv is not None else "")
              + f"<a href=\"{e(ref.model)}_ref.opt\">{e(ref.model)}_ref.opt</a>.</p>",
              f'<p><img src="{e(ref.model)}_ref.png" alt="reference result of {e(ref.model)}"></p>',
              "</body>", "</html>"]
    return "\n".join(parts) + "\n"


@dataclass(frozen=True)
class Documented:
    """One documented FMU: its path, its size before and after (bytes), its reference result."""

    path: Path
    size_before: int
    size_after: int
    reference: Reference


def add_documentation(fmu: str | Path, ref: Reference, partners: Sequence[str | Path] = ()) -> Documented:
    """Rewrite ``fmu`` (atomically) with ``documentation/``: index.html, the plot and the reference files.

    Every member outside ``documentation/`` is written back with its own zip entry (name, date,
    attributes, compression) and bytes; an earlier ``documentation/`` is replaced.
    """
    fmu = Path(fmu)
    md = read_model_description(str(fmu))
    units = {v.name: v.unit or "" for v in md.modelVariables}
    new = {f"{DOC_DIR}/index.html": index_html(fmu, ref, partners).encode(),
           f"{DOC_DIR}/{ref.model}_ref.png": plot_png(ref, units)}
    new.update({f"{DOC_DIR}/{n}": text.encode() for n, text in ref.files().items()})
    before = fmu.stat().st_size
    with zipfile.ZipFile(fmu) as z:
        kept = [(info, z.read(info)) for info in z.infolist() if not info.filename.startswith(f"{DOC_DIR}/")]
    with atomic_path(fmu) as tmp, zipfile.ZipFile(tmp, "w") as z:
        for info, data in kept:
            z.writestr(info, data)
        for name, data in new.items():
            info = zipfile.ZipInfo(name, date_time=kept[0][0].date_time)
            info.external_attr = 0o644 << 16  # a regular file (cosim.master.archive reads the mode bits)
            z.writestr(info, data, zipfile.ZIP_DEFLATED)
    return Documented(fmu, before, fmu.stat().st_size, ref)


def document_fmus(fmus: Sequence[str | Path], plant: str | Path, controller: str | Path,
                  workdir: str | None = None) -> list[Documented]:
    """Document each of ``fmus``: run the paper's loop of ``plant`` and ``controller`` once, then give
    every FMU its reference result and ``documentation/`` (partners: the other FMUs given)."""
    signals = paper_signals(plant, controller, workdir)
    everyone = [Path(p) for p in dict.fromkeys([*map(str, fmus), str(plant), str(controller)])]
    done = []
    for fmu in fmus:
        ref = reference_result(fmu, signals, workdir)
        done.append(add_documentation(fmu, ref, [p for p in everyone if p != Path(fmu)]))
    return done


def document_folder(folder: str | Path) -> list[Documented]:
    """Document every FMU in ``folder`` from the loop of its ArmPlant.fmu and TSPDCController.fmu."""
    folder = Path(folder)
    return document_fmus(sorted(folder.glob("*.fmu")), folder / "ArmPlant.fmu", folder / "TSPDCController.fmu")


def shipped_files(fmu: str | Path) -> dict[str, bytes]:
    """The cross-check files an FMU ships in ``documentation/`` (name → bytes); BuildError when it has none."""
    md = read_model_description(str(fmu))
    name = model_name(md)
    with zipfile.ZipFile(fmu) as z:
        have = set(z.namelist())
        files = {n: z.read(f"{DOC_DIR}/{n}") for n in (f"{name}_ref.csv", f"{name}_ref.opt", f"{name}_in.csv")
                 if f"{DOC_DIR}/{n}" in have}
    if f"{name}_ref.csv" not in files or f"{name}_ref.opt" not in files:
        raise BuildError(f"{fmu} ships no reference result in {DOC_DIR}/ (build it with 'cosim build')")
    return files


# -- FMI cross-check --------------------------------------------------------------------------

def cross_check_folder(root: str | Path, fmu: str | Path) -> Path:
    """``root/fmus/2.0/cs/<platform>/ts-pdc-cosim/<version>/<Model>``: where ``fmu`` goes."""
    md = read_model_description(str(fmu))
    return Path(root, "fmus", md.fmiVersion, "cs", fmpy.platform, PROJECT, project_version(), model_name(md))


def readme_text(fmu: str | Path) -> str:
    """The ReadMe.md of a cross-check model folder."""
    md = read_model_description(str(fmu))
    name = model_name(md)
    files = shipped_files(fmu)
    with zipfile.ZipFile(fmu) as z:
        page = z.read(f"{DOC_DIR}/index.html").decode()
    source = page.split("<h2>Reference result</h2>", 1)[-1].split("</p>", 1)[0]
    source = html.unescape(source.replace("<p>", "").split(" The files of", 1)[0]).strip()
    source = source[:1].lower() + source[1:]
    inputs = f"`{name}_in.csv` holds its inputs at every communication point; " if f"{name}_in.csv" in files else ""
    return (f"# {md.modelName}\n\n{md.description or ''}\n\n"
            f"Exported by {PROJECT} {project_version()} ({md.generationTool}), FMI {md.fmiVersion} co-simulation, "
            f"platform {fmpy.platform}. The FMU carries its own documentation in `documentation/index.html`.\n\n"
            f"`{name}_ref.csv` is the reference result: {source} {inputs}"
            f"`{name}_ref.opt` gives the experiment. Simulated with a fixed communication step equal to "
            f"StepSize and the inputs of `{name}_in.csv` applied at each communication point, an importer "
            "reproduces the reference to rounding.\n\n"
            f"Made with `python -m cosim build --cross-check DIR` (ts-pdc-cosim); checked with "
            "`fmpy.cross_check.validate_vendor_repo.validate_repo` and by simulating the FMU with "
            "`fmpy.simulate_fmu` against `fmpy.cross_check.validate_result`.\n")


def write_cross_check(fmus: Sequence[str | Path], root: str | Path) -> list[Path]:
    """Lay documented ``fmus`` out under ``root`` as the FMI cross-check repository expects; the model folders.

    Every file is written atomically; the ``_ref.csv``, ``_ref.opt`` and ``_in.csv`` are the ones
    the FMU ships in ``documentation/``, byte for byte.
    """
    folders = []
    for fmu in fmus:
        fmu = Path(fmu)
        files = shipped_files(fmu)
        folder = cross_check_folder(root, fmu)
        folder.mkdir(parents=True, exist_ok=True)
        atomic_write_bytes(folder / f"{folder.name}.fmu", fmu.read_bytes())
        for n, data in files.items():
            atomic_write_bytes(folder / n, data)
        atomic_write_text(folder / "ReadMe.md", readme_text(fmu))
        folders.append(folder)
    return folders


def validate_cross_check(root: str | Path) -> tuple[int, list[str]]:
    """fmpy's validation of a cross-check folder: ``(FMUs validated, problems)``."""
    from fmpy.cross_check.validate_vendor_repo import validate_repo

    n_fmus, _, problems = validate_repo(str(root))
    return n_fmus, list(problems)

