"""Stage `flownet_pretrain`: FlowNet weights pretrained on synthetic pairs with exact flow.

The embedded default of the FlowNet flow (no public weights can be downloaded here); a public
checkpoint imported with `lsvo flownet import` at the same path replaces it.
"""

from __future__ import annotations

from pipeline.config import Params
from pipeline.flow.flownet.pretrain import pretrain
from stages.common import log, quiet


def run(params: Params) -> None:
    section = params.section("flownet")
    out = params.section("flow")["flownet"]["checkpoint"]
    info = pretrain(
        out, variant=section["variant"], steps=int(section["steps"]), batch_size=int(section["batch_size"]),
        lr=float(section["lr"]), size=tuple(section["size"]), seed=int(section["seed"]), progress=not quiet(),
    )
    log.info("FlowNet%s pretrained: %s", section["variant"], {k: v for k, v in info.items() if k != "training"})
