"""Stage `flownet_pretrain@synthetic`: the FlowNet weights of the FlowNet flow, as `flownet.weights` says.

`pretrain` (the quick profile; no public weights can be downloaded here): trained on FlyingChairs-
like pairs mixed with pairs of the rendered driving world's training sequences. `import` (the paper
profile; build.flownet_pretraining is then empty and the graph has no such stage): the public FlowNetS
weights that `lsvo flownet import` wrote at the checkpoint path, checked.
"""

from __future__ import annotations

from pathlib import Path

from pipeline import experiments
from pipeline.config import Dataset, FlowNetPretrain, Params
from pipeline.datasets.synthetic.pairs import cycle_random, driving_pairs
from pipeline.flow.flownet.checkpoints import check_imported
from pipeline.flow.flownet.pretrain import pretrain
from stages.common import log, quiet


def run(params: Params) -> None:
    settings = params.flownet
    if settings.weights == "import":
        log.info("FlowNet weights: %s", check_imported(Path(params.flow.settings["flownet"].checkpoint)))
        return
    info = pretrain_on_world(settings, params.spec("synthetic"), Path(params.flow.settings["flownet"].checkpoint))
    log.info("FlowNet%s pretrained: %s", settings.variant, {k: v for k, v in info.items() if k != "training"})


def pretrain_on_world(settings: FlowNetPretrain, world: Dataset, out: Path, progress: bool | None = None) -> dict:
    """Pretrain FlowNet by `settings` on the synthetic world's training sequences (their exact flow) into `out`."""
    height, width = settings.input_hw
    pool = driving_pairs(experiments.raw_dir(world.name), world.train, width, height, settings.driving_pairs,
                         seed=settings.seed)
    return pretrain(
        out, variant=settings.variant, width=settings.width, steps=settings.steps,
        batch_size=settings.batch_size, lr=settings.lr, lr_schedule=settings.lr_schedule, size=(height, width),
        seed=settings.seed, n_pairs=settings.chairs_pairs, extra_pairs=cycle_random(pool, settings.seed),
        extra_fraction=settings.driving_fraction, progress=not quiet() if progress is None else progress,
    )
