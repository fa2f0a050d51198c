"""Stage `flow`: dense flow of every group of one variant into data/flow/<dataset>/<method>/<variant>.zarr."""

from __future__ import annotations

from pipeline.config import Params
from pipeline.flowstore import compute_store
from pipeline.variants import BLURRED, read_index, select
from stages.common import log, quiet, store_path


def run(params: Params, method: str, variant: str, scheduler: str | None = None) -> None:
    spec = params.dataset()
    section = params.section("flow")
    index_file = spec.variants / "blur" / "index.json" if variant in BLURRED else spec.variants / "index.json"
    groups = select(read_index(index_file), [variant])
    summary = compute_store(
        store_path(spec, method, variant), groups, method, dict(section.get(method) or {}),
        chunk_size=int(section["chunk"]), dtype=section["dtype"], scheduler=scheduler or section.get("scheduler"),
        progress=not quiet(), size=(spec.height, spec.width),
    )
    log.info("flow %s %s: %d groups, %d chunks computed in %.1f s (flow %.1f s, write %.1f s)", method, variant,
             len(summary["groups"]), summary["chunks_computed"], summary["seconds"],
             summary.get("flow_seconds", 0.0), summary.get("write_seconds", 0.0))
