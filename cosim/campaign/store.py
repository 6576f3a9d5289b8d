"""The results store of a campaign folder: ``DIR/campaign.sqlite``, one row per case.

SQLite in WAL mode with ``synchronous=NORMAL``: a commit is on disk once the transaction is in the
log, so a killed sweep keeps every committed case (a power cut may lose the last commits, never the
file). The sweep commits what has finished every ~0.2 s (:data:`COMMIT_EVERY_S`): an interrupted
sweep loses at most the cases in flight and those of the last fraction of a second. The spec's
canonical hash is kept in ``meta``: a folder made by another spec is refused.
"""

from __future__ import annotations

import json
import math
import sqlite3
import time
from pathlib import Path

from cosim.campaign.spec import CampaignError, Case, Spec

DB_NAME = "campaign.sqlite"
COMMIT_EVERY_S = 0.2
#: The metric columns of a row, in table order.
METRICS = ("settling_time_s", "peak_torque_Nm", "final_error_rad", "in_region_fraction")
STATUSES = ("ok", "failed")


def _value(v):
    """A float for SQLite: inf is kept as the text-free REAL inf, NaN as NULL."""
    if isinstance(v, float) and math.isnan(v):
        return None
    return v


class Store:
    """The SQLite file of a campaign folder, opened for one spec."""

    def __init__(self, folder: str | Path, spec: Spec, param_names: list[str] | None = None):
        from plant_fmu.model import PARAMETER_INFO

        self.folder = Path(folder)
        self.folder.mkdir(parents=True, exist_ok=True)
        self.path = self.folder / DB_NAME
        self.params = list(param_names or PARAMETER_INFO)
        self.db = sqlite3.connect(self.path, timeout=30.0)
        self.db.execute("PRAGMA journal_mode=WAL")
        self.db.execute("PRAGMA synchronous=NORMAL")
        self.db.execute("CREATE TABLE IF NOT EXISTS meta (key TEXT PRIMARY KEY, value TEXT)")
        param_cols = "".join(f', "{p}" REAL' for p in self.params)
        self.db.execute(
            "CREATE TABLE IF NOT EXISTS cases (id TEXT PRIMARY KEY, idx INTEGER, inputs TEXT"
            f"{param_cols}, theta_ref REAL, step REAL, ordering TEXT, "
            + ", ".join(f"{m} REAL" for m in METRICS)
            + ", certified INTEGER, status TEXT, error TEXT, wall_time_s REAL, finished_at REAL)")
        row = self.db.execute("SELECT value FROM meta WHERE key = 'spec_digest'").fetchone()
        if row is None:
            self.db.execute("INSERT INTO meta VALUES ('spec_digest', ?)", (spec.digest,))
            self.db.execute("INSERT INTO meta VALUES ('spec_text', ?)", (spec.text,))
            self.db.commit()
        elif row[0] != spec.digest:
            self.db.close()
            raise CampaignError(f"{self.folder}/ holds the results of another spec (or FMU kind): "
                                f"{spec.path} changed since; use a new --out folder, or the spec it was made with "
                                f"(kept in {self.path.name}, table meta)")

    def finished(self) -> set[str]:
        """The ids of the cases that have a row (ok or failed)."""
        return {r[0] for r in self.db.execute("SELECT id FROM cases")}

    def add(self, cases: dict[str, Case], rows: list[dict]) -> None:
        """Insert the rows of finished cases and commit them (one transaction)."""
        now = time.time()
        records = []
        for r in rows:
            c = cases[r["id"]]
            cert = r.get("certified")
            records.append((c.id, c.index, json.dumps(c.inputs(), sort_keys=True), *[c.params[p] for p in self.params],
                            c.theta_ref, c.step, c.ordering, *[_value(r.get(m)) for m in METRICS],
                            None if cert is None else int(bool(cert)), r["status"], r.get("error"),
                            r.get("wall_time_s"), now))
        marks = ", ".join("?" * len(records[0])) if records else ""
        with self.db:
            self.db.executemany(f"INSERT OR REPLACE INTO cases VALUES ({marks})", records)

    def rows(self) -> list[dict]:
        """Every row as a dict, in case order."""
        cur = self.db.execute("SELECT * FROM cases ORDER BY idx")
        names = [d[0] for d in cur.description]
        out = []
        for values in cur:
            row = dict(zip(names, values))
            row["certified"] = None if row["certified"] is None else bool(row["certified"])
            out.append(row)
        return out

    def close(self) -> None:
        self.db.close()


def read_rows(folder: str | Path) -> list[dict]:
    """The rows of a campaign folder's store, without a spec (for reports)."""
    db = sqlite3.connect(Path(folder) / DB_NAME)
    try:
        cur = db.execute("SELECT * FROM cases ORDER BY idx")
        names = [d[0] for d in cur.description]
        return [dict(zip(names, v)) for v in cur]
    finally:
        db.close()
