"""Stage `params`: params.yaml validated and resolved for its profile -> data/params.resolved.yaml.

Every other stage lists its settings from this file, so DVC compares resolved values: switching
`profile` reruns exactly the stages whose settings differ between the profiles.
"""

from __future__ import annotations

import json
from pathlib import Path

from pipeline.config import Params, plain
from pipeline.flow import METHODS
from pipeline.io import atomic_path
from stages.common import log

RESOLVED = Path("data/params.resolved.yaml")


def resolved(params: Params) -> dict:
    """The typed params as plain YAML values (`config.plain`), with a `flow.<method>` entry for every
    registered flow method (empty for one without settings), which the flow stages' params name."""
    values = plain(params)
    for method in METHODS:
        values["flow"].setdefault(method, {})
    return values


def run(params: Params) -> None:
    if params.flownet.weights == "import":  # before any work: the paper's FlowNet features need public weights
        from pipeline.flow.flownet.checkpoints import check_imported  # torch: only where FlowNet is imported

        check_imported(params.flow.settings["flownet"].checkpoint)
    with atomic_path(RESOLVED) as tmp:
        # JSON is YAML whose strings are always quoted: sequence names such as 08 stay strings for DVC's parser.
        tmp.write_text("# Written by `lsvo params` from params.yaml: edit params.yaml, not this file.\n"
                       + json.dumps(resolved(params), indent=1) + "\n")
    log.info("params: %s profile, dataset %s -> %s", params.profile, params.dataset, RESOLVED)
