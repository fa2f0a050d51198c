"""Stage `flow`: dense flow of every group of one variant into data/flow/<dataset>/<method>/<variant>.zarr.

The store is filled beside the output (`pipeline.io.resumable_path`) and renamed when complete: a killed
run resumes from the chunks written, and the finished store is an ordinary DVC output that DVC's run
cache restores when this configuration has run before.
"""

from __future__ import annotations

from pipeline import experiments
from pipeline.config import Params
from pipeline.flowstore import compute_store
from pipeline.io import resumable_path
from pipeline.variants import BLURRED, read_index, select
from stages.common import log, quiet


def run(params: Params, dataset: str | None, method: str, variant: str, scheduler: str | None = None) -> None:
    spec, flow = params.spec(dataset), params.flow
    if method == "flownet" and params.flownet.weights == "import":
        from pipeline.flow.flownet.checkpoints import check_imported  # torch: only where FlowNet is imported

        check_imported(flow.settings["flownet"].checkpoint)
    index_file = (experiments.blur_dir(spec.name) / "index.json" if variant in BLURRED
                  else experiments.variant_index(spec.name))
    groups = select(read_index(index_file), [variant])
    with resumable_path(experiments.flow_store(spec.name, method, variant)) as work:
        summary = compute_store(
            str(work), groups, method, flow.method_params(method), chunk_size=flow.chunk,
            dtype=flow.dtype, scheduler=scheduler or flow.scheduler, progress=not quiet(),
            size=(spec.height, spec.width),
        )
    log.info("flow %s %s: %d groups, %d chunks computed in %.1f s (flow %.1f s, write %.1f s)", method, variant,
             len(summary["groups"]), summary["chunks_computed"], summary["seconds"],
             summary.get("flow_seconds", 0.0), summary.get("write_seconds", 0.0))
