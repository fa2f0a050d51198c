"""The geometric baseline's status file, `status.json` beside the reference trajectories: per test group
(`08_d1`), whether the geometric VO failed, why, and its counts. The baseline stage writes it, the
evaluate stage turns failed groups into failure records, and the report states the VO's priors from it.
"""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Mapping
from pathlib import Path

import numpy as np

from pipeline.errors import InputError
from pipeline.io import atomic_path

STATUS_NAME = "status.json"


@dataclasses.dataclass(frozen=True)
class RunStatus:
    """One geometric run: failed (no trajectory written), the reason ("" when it did not fail) and its
    counts (`pipeline.references.geometric.VoResult.stats` without wall times, so reruns write
    identical files)."""

    failed: bool
    reason: str
    stats: dict

    def held_pairs(self) -> str:
        """'3 of 90 pairs held at the previous motion'."""
        return f"{self.stats.get('failed_pairs', 0)} of {self.stats.get('pairs', 0)} pairs held at the previous motion"


def write_status(path: str | Path, status: Mapping[str, RunStatus]) -> None:
    """Write {group: RunStatus} as JSON, atomically (numpy values as lists)."""
    record = {group: dataclasses.asdict(run) for group, run in status.items()}
    with atomic_path(path) as tmp:
        tmp.write_text(json.dumps(record, indent=1, default=lambda o: np.asarray(o).tolist()) + "\n")


def read_status(path: str | Path) -> dict[str, RunStatus]:
    """{group: RunStatus} from a file `write_status` wrote; InputError naming the file otherwise."""
    path = Path(path)
    try:
        record = json.loads(path.read_text())
        return {group: RunStatus(bool(run["failed"]), str(run["reason"]), dict(run["stats"]))
                for group, run in record.items()}
    except FileNotFoundError:
        raise InputError(f"{path}: baseline status not found (run the baseline stage)") from None
    except (json.JSONDecodeError, AttributeError, KeyError, TypeError) as error:
        raise InputError(f"{path}: not a baseline status file ({type(error).__name__}: {error})") from None


def failed_runs(status: Mapping[str, RunStatus], variant: str) -> dict[str, RunStatus]:
    """The failed runs of one test variant ({'09_d2': ...} for 'd2')."""
    return {group: run for group, run in status.items() if group.endswith(f"_{variant}") and run.failed}
