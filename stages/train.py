"""Stage `train`: one network on one flow store's training groups -> data/models/<dataset>/<run>/."""

from __future__ import annotations

from pipeline.config import DATA, Params
from pipeline.training import TrainConfig, train
from stages.common import TRAININGS, log, parse_run, quiet, store_path


def config(params: Params, arch: str) -> TrainConfig:
    """The TrainConfig of `arch` from params.yaml's `train` section."""
    section = params.section("train")
    net = section[arch]
    return TrainConfig(
        arch=arch, epochs=int(net["epochs"]), batch_size=int(net["batch_size"]), lr=float(net["lr"]),
        seed=int(section["seed"]), encoding=section["encoding"], flow_scale=float(section["flow_scale"]),
        rotation=section["rotation"], pose_loss=net.get("pose_loss", "paper"), beta=net.get("beta"),
        flow_loss=net.get("flow_loss", "signed"), flow_weight=float(net.get("flow_weight", 1.0)),
        val_fraction=float(section["val_fraction"]), mirror=bool(section.get("mirror", False)),
        lr_schedule=net["lr_schedule"],
    )


def run(params: Params, run_name: str) -> None:
    flow, arch, training = parse_run(run_name)
    spec = params.train_dataset
    sources = [(store_path(spec, flow, variant), f"{sequence}_{variant}")
               for variant in TRAININGS[training] for sequence in spec.train]
    history = train(sources, DATA / "models" / spec.name / run_name, config(params, arch), progress=not quiet(),
                    checkpoint_seconds=float(params.section("train")["checkpoint_seconds"]))
    if history:
        log.info("train %s: %d epochs, last %s", run_name, len(history), history[-1])
