"""Stage `train`: one run (flow x network x training set x seed) on the training groups of its flow store."""

from __future__ import annotations

from pipeline import experiments
from pipeline.config import Params
from pipeline.variants import group_name, phases, step_of
from pipeline.vo.train import TrainConfig, train
from stages.common import log, quiet


def config(params: Params, run: experiments.Run) -> TrainConfig:
    """The TrainConfig of `run` from params.yaml's `train` section."""
    section, net = params.train, params.network(run.arch)
    return TrainConfig(
        arch=run.arch, epochs=net.epochs, batch_size=net.batch_size, lr=net.lr, lr_schedule=net.lr_schedule,
        seed=run.seed, encoding=section.encoding[run.flow], flow_scale=section.flow_scale,
        color_max_norm=section.color_max_norm, rotation=section.rotation, pose_loss=net.pose_loss, beta=net.beta,
        flow_loss=net.flow_loss, flow_weight=net.flow_weight,
        val_sequences=tuple(params.train_data.validation), buffer_chunks=section.buffer_chunks, precision=section.precision,
        network=section.network, mirror=section.mirror[run.flow],
    )


def run(params: Params, run_name: str) -> None:
    run_ = experiments.parse_run(run_name)
    spec = params.train_data
    every_phase = params.train.phases == "all"
    sources = [(str(experiments.flow_store(spec.name, run_.flow, variant)), group_name(sequence, variant, phase))
               for variant in run_.train_variants for sequence in spec.train + spec.validation
               for phase in phases(step_of(variant), every_phase)]
    history = train(sources, experiments.model_dir(spec.name, run_), config(params, run_), progress=not quiet(),
                    checkpoint_seconds=params.train.checkpoint_seconds)
    if history:
        log.info("train %s: %d epochs, last %s", run_name, len(history), history[-1])
