"""A verified PDC design and its file (``design.json``, format ``ts-pdc-design/1``).

numpy only (no cvxpy): building an FMU from a design file reads and re-verifies it here
without loading the solver stack.
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from atomicio.files import atomic_write_text
from control_design.conditions import DesignOptions
from control_design.errors import DesignError
from control_design.sampled import SampledCertificate, certificate_from_dict
from control_design.tsmodel import Region, TSModel, build_ts_model
from control_design.uncertain import UncertainTSModel, box_of, build_uncertain_model, uncertain_to_dict
from control_design.verify import Verification, verify_design
from plant_fmu.model import ArmParams

FORMAT = "ts-pdc-design/1"


@dataclass(frozen=True)
class Design:
    """A verified PDC design.

    ``K`` has shape (r, 6), rows in the paper's rule order (N·m/rad, N·m·s/rad);
    ``P`` (6×6) is the common Lyapunov matrix (V = xᵀPx).
    """

    ts: TSModel
    options: DesignOptions
    P: np.ndarray
    K: np.ndarray
    solver: str
    build_time_s: float
    solve_time_s: float
    verification: Verification
    notes: tuple[str, ...] = ()
    #: the certificate of the sampled loop at one step and ordering (control_design.sampled), if asked for
    sampled: SampledCertificate | None = None

    @property
    def closed_loop_radius(self) -> float:
        """Largest |λ| (1/s) of the vertex closed loops Aⱼ + B Kⱼ."""
        return float(max(np.abs(np.linalg.eigvals(A + self.ts.B @ K[None, :])).max()
                         for A, K in zip(self.ts.A, self.K)))


def design_to_dict(d: Design) -> dict:
    ts = d.ts
    return {
        "format": FORMAT,
        "structure": ts.structure,
        "premises": [{"name": n, "z_min": lo, "z_max": hi} for n, lo, hi in zip(ts.premises, ts.z_min, ts.z_max)],
        "rules": list(ts.labels),
        "gains": d.K.tolist(),
        "P": d.P.tolist(),
        "options": {**asdict(d.options), "x0": list(d.options.x0)},
        "params": asdict(ts.params),
        "region": asdict(ts.region),
        "solver": d.solver,
        "build_time_s": d.build_time_s,
        "solve_time_s": d.solve_time_s,
        "closed_loop_radius": d.closed_loop_radius,
        "verification": d.verification.to_dict(),
        "notes": list(d.notes),
        **({"sampled": d.sampled.to_dict()} if d.sampled is not None else {}),
        # the parameter box the certificate covers (absent: the nominal plant only)
        **({"uncertain": uncertain_to_dict(ts)} if isinstance(ts, UncertainTSModel) else {}),
    }


def save_design(d: Design, path: str | Path) -> None:
    """Write the design file atomically: a failure (a full disk, a signal) leaves an earlier file as it was."""
    atomic_write_text(path, json.dumps(design_to_dict(d), indent=2) + "\n")


def load_design(path: str | Path) -> Design:
    """Read a design file, rebuilding the T–S model and re-verifying the gains.

    Raises ``DesignError`` with one line when the file is missing, malformed,
    or does not verify.
    """
    path = Path(path)
    try:
        data = json.loads(path.read_text())
    except FileNotFoundError:
        raise DesignError(f"design file not found: {path}") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise DesignError(f"design file {path} is not valid JSON: {e}") from None
    try:
        if data.get("format") != FORMAT:
            raise ValueError(f"format is {data.get('format')!r}, expected {FORMAT!r}")
        ts = build_ts_model(ArmParams.from_dict(data["params"]), data["structure"], Region(**data["region"]))
        if data.get("uncertain") is not None:  # every corner of the box is re-verified below
            ts = build_uncertain_model(ts.params, ts.structure, ts.region, box_of(data["params"], data["uncertain"]))
        opts = dict(data["options"])
        opts["x0"] = tuple(float(v) for v in opts["x0"])
        options = DesignOptions(**opts)
        K = np.array(data["gains"], dtype=float)
        P = np.array(data["P"], dtype=float)
        if K.shape != (ts.n_rules, 6) or P.shape != (6, 6):
            raise ValueError(f"gains must be {ts.n_rules}x6 and P 6x6, got {K.shape} and {P.shape}")
        if not (np.all(np.isfinite(K)) and np.all(np.isfinite(P))):
            raise ValueError("gains and P must be finite")
    except (KeyError, TypeError, ValueError, AttributeError) as e:
        msg = f"missing field {e}" if isinstance(e, KeyError) else str(e)
        raise DesignError(f"design file {path} is malformed: {msg}") from None
    check = verify_design(ts, options, P, K)
    if not check.verified:
        raise DesignError(f"design file {path} fails verification: {'; '.join(check.failures)}")
    sampled = None
    if data.get("sampled") is not None:  # re-checked with numpy like the rest
        try:
            sampled = certificate_from_dict(ts, K, data["sampled"], x0=options.x0, mu=options.mu)
        except (KeyError, TypeError, ValueError, AttributeError) as e:
            msg = f"missing field {e}" if isinstance(e, KeyError) else str(e)
            raise DesignError(f"design file {path} is malformed: sampled: {msg}") from None
        except DesignError as e:
            raise DesignError(f"design file {path}: {e}") from None
    return Design(ts, options, P, K, str(data.get("solver", "?")), float(data.get("build_time_s", math.nan)),
                  float(data.get("solve_time_s", math.nan)), check, tuple(data.get("notes", ())), sampled)
