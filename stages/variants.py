"""Stage `variants`: d1/d2/d3 index lists into the frame stores (no frames copied)."""

from __future__ import annotations

from pipeline.config import Params
from pipeline.variants import build_index, write_index
from stages.common import log


def run(params: Params) -> None:
    spec = params.dataset()
    section = params.section("variants")
    wanted: dict[str, list[str]] = {}
    for role, sequences in (("train", spec.train), ("test", spec.test)):
        for variant in section[role]:
            wanted.setdefault(variant, [])
            wanted[variant] += [s for s in sequences if s not in wanted[variant]]
    stores = {s: spec.frame_store(s) for s in spec.sequences}
    index = build_index(stores, wanted)
    write_index(spec.variants / "index.json", index)
    log.info("variants %s: %d groups (%s)", spec.name, len(index), ", ".join(f"{v}: {len(s)}" for v, s in wanted.items()))
