"""A native fast path of :func:`cosim.master.loop.run`: the same FMI call sequence, stepped in C.

When every component is a native FMU (``needsExecutionTool="false"``) and no schedule drives an
input, the per-step work of the Python loop (setting inputs, doStep, reading outputs, building the
row) is what limits the run: ~20 µs a macro step for two C FMUs that need ~3 µs of their own. This
module compiles (on first use, cached per user) a small C routine that makes exactly the calls the
Python loop makes, in the same order, on the same value references and buffers (fmi2SetReal of
the connected inputs from the sources' last outputs, fmi2DoStep(t, h, fmi2True), fmi2GetReal and
fmi2GetBoolean of the outputs), for a block of steps at a time, and writes the rows the loop would
record into a float64 buffer. It stops at the first call that returns a non-OK status *or* during
which the FMU logged anything (the test of the raw channels of :class:`cosim.master.fmu.Component`):
the caller then judges that call with the same ``Component.judge_raw`` and, when it is not an error,
resumes with the next call. Results, error messages and the rows kept are those of the Python loop
(``tests/test_fastloop.py`` holds it to it).

Without a C compiler (``$CC``, ``cc``, ``gcc`` or ``clang``), :func:`stepper` says why and the
master runs its Python loop.
"""

from __future__ import annotations

import ctypes
import hashlib
import os
import shutil
import subprocess
import tempfile
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from atomicio.files import atomic_path

# The op codes below, the layout of ``struct op`` and ``fast_steps``'s signature are mirrored by
# _Op and _bind; keep them together.
OP_SET, OP_STEP, OP_GET_REAL, OP_GET_BOOL = 0, 1, 2, 3

#: Macro steps per call of the routine. Rows reach the master's sink a block at a time: with
#: RowSink's flush_every (200) rows a block, a crash leaves the same rows on disk as the Python loop.
BLOCK = 200

C_SOURCE = r"""
#include <stddef.h>
#include <sys/types.h>

/* The GIL is held (the library is loaded through ctypes.PyDLL): the FMU's logger, a Python
   callback, appends to a Python list whose length tells whether anything was logged. */
extern ssize_t PyList_Size(void *list);

typedef int (*set_real_fn)(void *, const unsigned *, size_t, const double *);
typedef int (*do_step_fn)(void *, double, double, int);
typedef int (*get_real_fn)(void *, const unsigned *, size_t, double *);
typedef int (*get_bool_fn)(void *, const unsigned *, size_t, int *);

struct op {
    long kind;              /* 0 setReal, 1 doStep, 2 getReal, 3 getBoolean */
    void *fn, *comp, *log;  /* the FMU's function, its fmi2Component, its log (a list) */
    const unsigned *vr;     /* value references (set/get) */
    long n;                 /* how many */
    const long *src;        /* set: where each input's value is in vals */
    long off;               /* set: first column of its inputs in the row; get: first slot in vals */
    double *dbuf;           /* set/getReal: the values passed */
    int *ibuf;              /* getBoolean: the values read */
};

/* Steps k0 .. k1-1 (absolute step numbers; row k is rows[(k - kbase) * width ...]), starting the
   first at op c0 (0: a new step; > 0: resuming it after op c0 - 1). Returns the number of the step
   it stopped in (k1 when all are done: rows kbase .. k1-1 complete); when it stopped early, *at is
   the op whose call returned *status with the log at *log_n entries before the call. */
long fast_steps(const struct op *ops, long n_ops, double *vals, long n_out, double *rows, long width,
                long kbase, double t0, double h, long k0, long k1, long c0,
                long *at, long *status, long *log_n)
{
    for (long k = k0; k < k1; k++) {
        double *row = rows + (k - kbase) * width;
        double t = t0 + (double)k * h;
        long c = (k == k0) ? c0 : 0;
        if (c == 0) {
            row[0] = t;
            for (long i = 0; i < n_out; i++)
                row[1 + i] = vals[i];
        }
        for (; c < n_ops; c++) {
            const struct op *o = &ops[c];
            ssize_t n = PyList_Size(o->log);
            int st;
            switch (o->kind) {
            case 0:
                for (long i = 0; i < o->n; i++) {
                    double v = vals[o->src[i]];
                    o->dbuf[i] = v;
                    row[o->off + i] = v;
                }
                st = ((set_real_fn)o->fn)(o->comp, o->vr, (size_t)o->n, o->dbuf);
                break;
            case 1:
                st = ((do_step_fn)o->fn)(o->comp, t, h, 1);
                break;
            case 2:
                st = ((get_real_fn)o->fn)(o->comp, o->vr, (size_t)o->n, vals + o->off);
                break;
            default:
                st = ((get_bool_fn)o->fn)(o->comp, o->vr, (size_t)o->n, o->ibuf);
                for (long i = 0; i < o->n; i++)
                    vals[o->off + i] = (double)o->ibuf[i];
                break;
            }
            if (st != 0 || PyList_Size(o->log) != n) {
                *at = c;
                *status = st;
                *log_n = (long)n;
                return k;
            }
        }
    }
    return k1;
}
"""


class _Op(ctypes.Structure):
    _fields_ = [("kind", ctypes.c_long), ("fn", ctypes.c_void_p), ("comp", ctypes.c_void_p),
                ("log", ctypes.py_object), ("vr", ctypes.c_void_p), ("n", ctypes.c_long),
                ("src", ctypes.c_void_p), ("off", ctypes.c_long), ("dbuf", ctypes.c_void_p),
                ("ibuf", ctypes.c_void_p)]


_LIB: ctypes.PyDLL | None = None
_WHY_NOT: str | None = None


def _compiler() -> str | None:
    for name in (os.environ.get("CC"), "cc", "gcc", "clang"):
        if name and shutil.which(name):
            return shutil.which(name)
    return None


def cache_dir() -> Path:
    """Where the compiled routine is kept: ``$XDG_CACHE_HOME/ts-pdc-cosim`` (default ``~/.cache``)."""
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "ts-pdc-cosim"


def compiler() -> str | None:
    """The C compiler of the native helpers: the path of ``$CC``, ``cc``, ``gcc`` or ``clang``, or None."""
    return _compiler()


def cached_build(cc: str, stem: str, source: str, suffix: str, flags: Sequence[str], libs: Sequence[str] = ()) -> Path:
    """Compile the C ``source`` once per user: ``cache_dir()/<stem>-<hash><suffix>``, written atomically.

    The hash covers the source, the compiler and the flags, so a changed source gets a new file.
    ``flags`` come before the source on the command line, ``libs`` after it. Raises OSError or
    subprocess.SubprocessError (``CalledProcessError.stderr``: the compiler's message) when it fails.
    """
    key = hashlib.sha256("\0".join([source, cc, *flags, *libs]).encode()).hexdigest()[:16]
    target = cache_dir() / f"{stem}-{key}{suffix}"
    if not target.is_file():
        target.parent.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryDirectory(prefix=f"cosim_{stem}_") as tmp:
            src = Path(tmp) / f"{stem}.c"
            src.write_text(source)
            with atomic_path(target) as out:
                subprocess.run([cc, *flags, "-o", str(out), str(src), *libs],
                               check=True, capture_output=True, text=True, timeout=120)
    return target


def library() -> ctypes.PyDLL | None:
    """The compiled routine (compiled on first use and cached), or None: see :func:`why_not`."""
    global _LIB, _WHY_NOT
    if _LIB is not None or _WHY_NOT is not None:
        return _LIB
    cc = _compiler()
    if cc is None:
        _WHY_NOT = "no C compiler (cc, gcc, clang or $CC) to build the native stepping routine"
        return None
    try:
        # -ffp-contract=off: t = t0 + k*h rounded as Python rounds it (no fused multiply-add)
        target = cached_build(cc, "fastloop", C_SOURCE, ".so", ["-O2", "-ffp-contract=off", "-shared", "-fPIC"])
        lib = ctypes.PyDLL(str(target))
    except (OSError, subprocess.SubprocessError) as e:
        detail = getattr(e, "stderr", None) or str(e)
        first = detail.strip().splitlines()[0] if detail.strip() else str(e)
        _WHY_NOT = f"cannot build the native stepping routine: {first}"
        return None
    fn = lib.fast_steps
    fn.restype = ctypes.c_long
    lp, cl, cd = ctypes.POINTER(ctypes.c_long), ctypes.c_long, ctypes.c_double
    fn.argtypes = [ctypes.c_void_p, cl, ctypes.c_void_p, cl, ctypes.c_void_p, cl, cl, cd, cd, cl, cl, cl, lp, lp, lp]
    _LIB = lib
    return lib


def why_not() -> str | None:
    """Why :func:`library` gave None (after it was called)."""
    return _WHY_NOT


def eligible(units) -> bool:
    """Whether the fast path applies: every component a native FMU (needsExecutionTool false)."""
    return all(not u.comp.md.coSimulation.needsExecutionTool for u in units)


class Stepper:
    """The ops of one macro step for ``units`` (bound ``cosim.master.loop._Unit`` objects) and the
    buffers they share; :meth:`steps` runs a block of steps.

    The state is ``vals`` (shape (n_out,)): every unit's outputs in the order of the row's output
    columns, updated in place as the FMUs are read (the Python loop's ``u.values``).
    """

    def __init__(self, lib: ctypes.PyDLL, units, ordering: str, t0: float, h: float, error=Exception):
        self._fn = lib.fast_steps
        self.units, self._error = units, error
        self.t0, self.h = t0, h
        offsets, n_out = {}, 0
        for u in units:
            offsets[id(u)] = n_out
            n_out += len(u.real_out) + len(u.bool_out)
        self.n_out = n_out
        self.vals = np.array([v for u in units for v in u.values], dtype=float).reshape(n_out)
        self._keep = []  # ctypes arrays the ops point into
        col = 1 + n_out
        per_unit = []  # (set ops, step op, read ops) of each unit, each op with (unit, what, function)
        for u in units:
            comp, log, handle = u.comp, u.comp.log, u.comp.slave.component

            def fp(name, dll=comp.slave.dll):
                return ctypes.cast(getattr(dll, name), ctypes.c_void_p).value

            vs = comp.variables
            sets = []
            if u.inputs:
                vr = self._array(ctypes.c_uint, [i[2] for i in u.inputs])
                src = self._array(ctypes.c_long, [offsets[id(s)] + k for s, k in u.sources])
                dbuf = self._array(ctypes.c_double, [0.0] * len(u.inputs))
                sets.append((_Op(OP_SET, fp("fmi2SetReal"), handle, log, vr, len(u.inputs), src, col, dbuf, None),
                             (u, "setReal", "fmi2SetReal")))
                col += len(u.inputs)
            step = (_Op(OP_STEP, fp("fmi2DoStep"), handle, log, None, 0, None, 0, None, None),
                    (u, None, "fmi2DoStep"))
            reads, off = [], offsets[id(u)]
            if u.real_out:
                vr = self._array(ctypes.c_uint, [vs[n].valueReference for n in u.real_out])
                reads.append((_Op(OP_GET_REAL, fp("fmi2GetReal"), handle, log, vr, len(u.real_out), None,
                                  off, None, None), (u, "getReal", "fmi2GetReal")))
            if u.bool_out:
                vr = self._array(ctypes.c_uint, [vs[n].valueReference for n in u.bool_out])
                ibuf = self._array(ctypes.c_int, [0] * len(u.bool_out))
                reads.append((_Op(OP_GET_BOOL, fp("fmi2GetBoolean"), handle, log, vr, len(u.bool_out), None,
                                  off + len(u.real_out), None, ibuf), (u, "getBoolean", "fmi2GetBoolean")))
            per_unit.append((sets, step, reads))
        if ordering == "jacobi":  # all inputs from the previous exchange, all steps, all reads
            seq = [o for sets, _, _ in per_unit for o in sets] + [step for _, step, _ in per_unit] + \
                  [o for _, _, reads in per_unit for o in reads]
        else:  # Gauss–Seidel: each unit's inputs, doStep and reads in turn
            seq = [o for sets, step, reads in per_unit for o in (*sets, step, *reads)]
        self.width = col
        self._ops = (_Op * len(seq))(*[op for op, _ in seq])
        self.what = [w for _, w in seq]
        self._at, self._status, self._log_n = ctypes.c_long(), ctypes.c_long(), ctypes.c_long()
        self._vals_p = self.vals.ctypes.data

    def _array(self, ctype, values):
        arr = (ctype * len(values))(*values)
        self._keep.append(arr)
        return ctypes.cast(arr, ctypes.c_void_p)

    def steps(self, rows: np.ndarray, kbase: int, k0: int, k1: int, c0: int = 0):
        """Run steps k0 … k1-1 into ``rows`` (C-contiguous float64, shape (≥ k1 - kbase, width);
        row k at index k - kbase), the first from op ``c0``. Returns ``(k, None)`` when all are
        done (k = k1), else ``(k, (op, status, log_n))`` for the op that stopped step k."""
        k = self._fn(self._ops, len(self.what), self._vals_p, self.n_out, rows.ctypes.data, self.width,
                     kbase, self.t0, self.h, k0, k1, c0, self._at, self._status, self._log_n)
        if k == k1:
            return k, None
        return k, (self._at.value, self._status.value, self._log_n.value)

    def judge(self, k: int, op: int, status: int, log_n: int) -> None:
        """Judge the call that stopped step k as the raw channels do (FMUError if it failed)."""
        u, what, function = self.what[op]
        if what is None:
            what = f"doStep at t = {self.t0 + k * self.h:g} s"
        u.comp.judge_raw(what, function, status, log_n)

    def blocks(self, n_steps: int, arrays: bool = False):
        """The rows of steps 0 … n_steps-1 (lists of floats), in lists of up to :data:`BLOCK`
        (``arrays``: as float64 arrays of shape (≤ BLOCK, width) instead).

        A call that stopped the routine is judged by :meth:`judge`: when it raised (``error``, the
        FMUError class), the rows completed before its step are yielded and then it is raised;
        otherwise the step goes on. At the end the units' ``values`` are the last outputs read."""
        block = np.empty((BLOCK, self.width))
        k = 0
        while k < n_steps:
            kb, k1, c0, failure = k, min(k + BLOCK, n_steps), 0, None
            while True:
                k, stop = self.steps(block, kb, k, k1, c0)
                if stop is None:
                    break
                op, status, log_n = stop
                try:
                    self.judge(k, op, status, log_n)
                except self._error as e:
                    failure = e
                    break
                c0 = op + 1
            yield block[:k - kb].copy() if arrays else block[:k - kb].tolist()
            if failure is not None:
                raise failure
        self.values_of(self.units)

    def values_of(self, units) -> None:
        """Copy the state back into the units' ``values`` (lists of floats, as the loop keeps them)."""
        k = 0
        for u in units:
            m = len(u.real_out) + len(u.bool_out)
            u.values = self.vals[k:k + m].tolist()
            k += m
