# The paper's pipeline for the active `dataset` (params.yaml). Every stage is a thin `lsvo` command.
# A stage's deps are its data and the fingerprint of exactly the code it runs, data/code/<module>.txt:
# the md5 of requirements.lock (the versions it runs with: a refreshed lock reruns everything) and of
# each file of the import closure of its stage module through stages/ and pipeline/, imports inside
# functions and package __init__ files included. The `code` stage writes the fingerprints from the
# code as it is (`lsvo code`, lsvo_cli/deps.py; the CLI files a stage command runs included), so an
# edit reruns exactly the stages that run the edited file, and a new import or module needs no edit
# here; `md5sum -c data/code/train.txt` lists what a stage runs. An edit shows in `dvc status` once
# `code` has rerun (`dvc repro code`; `dvc repro` runs it first). (Listing the files instead made dvc.lock 5,820 lines, which DVC parses and
# rewrites around every stage: 3.7 s a stage.) Its params are read from
# data/params.resolved.yaml, which the `params` stage writes from params.yaml: every value validated and
# resolved for the active profile, so that switching `profile` (or editing a value of the other profile)
# reruns exactly the stages whose resolved settings change. The matrices read build.datasets (every
# dataset read: its data, frames, variants and flow stores), build.flownet_pretraining, train.flows,
# train.archs, train.seeds and flow.methods, as written in params.yaml (`lsvo params` checks them against
# the active profile); the two trainings (d1, d1d3) are the paper's (pipeline/experiments.py). The flow,
# train and predict stages are derived from the records of the variants, flow methods and trainings
# (`lsvo dvc-yaml --write`, lsvo_cli/dvc_yaml.py): edit those, not the block between the markers;
# `lsvo dvc-yaml` also checks that every stage depends on its fingerprint and on no code file itself.
# No output is `persist`: long stages keep their resume points beside their outputs (<name>.resume.*,
# pipeline.io.resumable_path), so that DVC's run cache restores a configuration that has run before
# instead of recomputing it (it skips every stage with a persistent output, and every stage with an
# uncached output other than a metric or a plot: dvc/stage/__init__.py, `no_cache_outs`).
stages:
  code:
    cmd: lsvo code
    deps:
      - requirements.lock
      - lsvo_cli
      - pipeline
      - stages
    outs:
      - data/code

  params:
    cmd: lsvo params
    deps:
      - data/code/params.txt
      - params.yaml
    outs:
      - data/params.resolved.yaml

  data:
    matrix:
      dataset: ${build.datasets}
    cmd: lsvo data --dataset ${item.dataset}
    deps:
      - data/code/raw.txt
    params:
      - data/params.resolved.yaml:
          - datasets.${item.dataset}.source
          - datasets.${item.dataset}.sequences
          - datasets.${item.dataset}.color
          - datasets.${item.dataset}.camera
          - datasets.${item.dataset}.layout
          - datasets.${item.dataset}.frames
          - datasets.${item.dataset}.train
          - synth
    outs:
      - data/raw/${item.dataset}

  prepare:
    matrix:
      dataset: ${build.datasets}
    cmd: lsvo prepare --dataset ${item.dataset}
    deps:
      - data/code/prepare.txt
      - data/raw/${item.dataset}
    params:
      - data/params.resolved.yaml:
          - datasets.${item.dataset}
    outs:
      - data/frames/${item.dataset}

  variants:
    matrix:
      dataset: ${build.datasets}
    cmd: lsvo variants --dataset ${item.dataset}
    deps:
      - data/code/variants.txt
      - data/frames/${item.dataset}
    params:
      - data/params.resolved.yaml:
          - datasets.${item.dataset}
          - train.phases
    outs:
      - data/variants/${item.dataset}/index.json

  blur:
    matrix:
      dataset: ${build.datasets}
    cmd: lsvo blur --dataset ${item.dataset}
    deps:
      - data/code/blur.txt
      - data/raw/${item.dataset}
      - data/frames/${item.dataset}
    params:
      - data/params.resolved.yaml:
          - datasets.${item.dataset}
          - blur
    outs:
      - data/variants/${item.dataset}/blur

  flownet_pretrain:
    matrix:
      world: ${build.flownet_pretraining}
    cmd: lsvo flownet pretrain
    deps:
      - data/code/flownet.txt
      - data/raw/${item.world}
    params:
      - data/params.resolved.yaml:
          - datasets.${item.world}.train
          - flownet
          - flow.flownet.checkpoint
    outs:
      - data/models/flownet/flownet.pt

  # >>> derived stages: written by `lsvo dvc-yaml --write` (lsvo_cli/dvc_yaml.py); edit the records, not these
  flow:
    matrix:
      dataset: ${build.datasets}
      method: ${flow.methods}
      variant: [d1, d2, d3]
    cmd: lsvo flow compute --dataset ${item.dataset} --method ${item.method} --variant ${item.variant}
    deps:
      - data/code/flow.txt
      - data/variants/${item.dataset}/index.json
    params:
      - data/params.resolved.yaml:
          - datasets.${item.dataset}
          - flow.chunk
          - flow.dtype
          - flow.${item.method}
    outs:
      - data/flow/${item.dataset}/${item.method}/${item.variant}.zarr

  flow_blur:
    matrix:
      dataset: ${build.datasets}
      method: ${flow.methods}
      variant: [d2blur]
    cmd: lsvo flow compute --dataset ${item.dataset} --method ${item.method} --variant ${item.variant}
    deps:
      - data/code/flow.txt
      - data/variants/${item.dataset}/blur
    params:
      - data/params.resolved.yaml:
          - datasets.${item.dataset}
          - flow.chunk
          - flow.dtype
          - flow.${item.method}
    outs:
      - data/flow/${item.dataset}/${item.method}/${item.variant}.zarr

  flow_flownet:
    matrix:
      dataset: ${build.datasets}
      variant: [d1, d2, d3]
    cmd: lsvo flow compute --dataset ${item.dataset} --method flownet --variant ${item.variant}
    deps:
      - data/code/flow.txt
      - data/variants/${item.dataset}/index.json
      - data/models/flownet/flownet.pt
    params:
      - data/params.resolved.yaml:
          - datasets.${item.dataset}
          - flow.chunk
          - flow.dtype
          - flow.flownet
    outs:
      - data/flow/${item.dataset}/flownet/${item.variant}.zarr

  flow_flownet_blur:
    matrix:
      dataset: ${build.datasets}
      variant: [d2blur]
    cmd: lsvo flow compute --dataset ${item.dataset} --method flownet --variant ${item.variant}
    deps:
      - data/code/flow.txt
      - data/variants/${item.dataset}/blur
      - data/models/flownet/flownet.pt
    params:
      - data/params.resolved.yaml:
          - datasets.${item.dataset}
          - flow.chunk
          - flow.dtype
          - flow.flownet
    outs:
      - data/flow/${item.dataset}/flownet/${item.variant}.zarr

  train_d1:
    matrix:
      flow: ${train.flows}
      arch: ${train.archs}
      seed: ${train.seeds}
    cmd: lsvo train --run ${item.flow}-${item.arch}-d1-s${item.seed}
    deps:
      - data/code/train.txt
      - data/flow/${train_dataset}/${item.flow}/d1.zarr
    params:
      - data/params.resolved.yaml:
          - train_dataset
          - datasets.${train_dataset}.train
          - datasets.${train_dataset}.validation
          - train.encoding.${item.flow}
          - train.flow_scale
          - train.color_max_norm
          - train.rotation
          - train.buffer_chunks
          - train.precision
          - train.network
          - train.mirror.${item.flow}
          - train.phases
          - train.${item.arch}
    outs:
      - data/models/${train_dataset}/${item.flow}-${item.arch}-d1-s${item.seed}/model.pt
    plots:
      - data/models/${train_dataset}/${item.flow}-${item.arch}-d1-s${item.seed}/log.csv:
          x: epoch

  train_d1d3:
    matrix:
      flow: ${train.flows}
      arch: ${train.archs}
      seed: ${train.seeds}
    cmd: lsvo train --run ${item.flow}-${item.arch}-d1d3-s${item.seed}
    deps:
      - data/code/train.txt
      - data/flow/${train_dataset}/${item.flow}/d1.zarr
      - data/flow/${train_dataset}/${item.flow}/d3.zarr
    params:
      - data/params.resolved.yaml:
          - train_dataset
          - datasets.${train_dataset}.train
          - datasets.${train_dataset}.validation
          - train.encoding.${item.flow}
          - train.flow_scale
          - train.color_max_norm
          - train.rotation
          - train.buffer_chunks
          - train.precision
          - train.network
          - train.mirror.${item.flow}
          - train.phases
          - train.${item.arch}
    outs:
      - data/models/${train_dataset}/${item.flow}-${item.arch}-d1d3-s${item.seed}/model.pt
    plots:
      - data/models/${train_dataset}/${item.flow}-${item.arch}-d1d3-s${item.seed}/log.csv:
          x: epoch

  predict_d1:
    matrix:
      flow: ${train.flows}
      arch: ${train.archs}
      seed: ${train.seeds}
    cmd: lsvo predict --run ${item.flow}-${item.arch}-d1-s${item.seed}
    deps:
      - data/code/predict.txt
      - data/models/${train_dataset}/${item.flow}-${item.arch}-d1-s${item.seed}/model.pt
      - data/flow/${dataset}/${item.flow}/d1.zarr
    params:
      - data/params.resolved.yaml:
          - dataset
          - train_dataset
          - datasets.${dataset}.test
    outs:
      - data/predictions/${dataset}/${item.flow}-${item.arch}-d1-s${item.seed}

  predict_d1d3:
    matrix:
      flow: ${train.flows}
      arch: ${train.archs}
      seed: ${train.seeds}
    cmd: lsvo predict --run ${item.flow}-${item.arch}-d1d3-s${item.seed}
    deps:
      - data/code/predict.txt
      - data/models/${train_dataset}/${item.flow}-${item.arch}-d1d3-s${item.seed}/model.pt
      - data/flow/${dataset}/${item.flow}/d2.zarr
      - data/flow/${dataset}/${item.flow}/d2blur.zarr
    params:
      - data/params.resolved.yaml:
          - dataset
          - train_dataset
          - datasets.${dataset}.test
    outs:
      - data/predictions/${dataset}/${item.flow}-${item.arch}-d1d3-s${item.seed}
  # <<< end of the derived stages

  baseline:
    cmd: lsvo baseline
    deps:
      - data/code/baseline.txt
      - data/raw/${dataset}
      - data/frames/${dataset}
      - data/frames/${train_dataset}
      - data/variants/${dataset}/index.json
    params:
      - data/params.resolved.yaml:
          - dataset
          - train_dataset
          - datasets.${dataset}
          - datasets.${train_dataset}.train
          - blur
          - baseline
    outs:
      - data/predictions/${dataset}/references

  # The evaluation and the report read the runs of train.flows x train.archs x train.seeds: they depend
  # on the predictions folder as a whole (DVC links it to every predict stage inside it).
  evaluate:
    cmd: lsvo evaluate run
    deps:
      - data/code/evaluate.txt
      - data/frames/${dataset}
      - data/variants/${dataset}/index.json
      - data/predictions/${dataset}
    params:
      - data/params.resolved.yaml:
          - dataset
          - datasets.${dataset}.test
          - evaluate
          - baseline.scale
          - train.flows
          - train.archs
          - train.seeds
    outs:
      - data/evaluation/${dataset}

  report:
    cmd: lsvo report
    deps:
      - data/code/report.txt
      - data/frames/${dataset}
      - data/variants/${dataset}/index.json
      - data/evaluation/${dataset}
      - data/predictions/${dataset}
      - data/models/flownet/flownet.pt
    params:
      - data/params.resolved.yaml:
          - profile
          - dataset
          - train_dataset
          - datasets.${dataset}.test
          - datasets.${dataset}.source
          - train.flows
          - train.archs
          - train.seeds
          - train.encoding
          - train.mirror
          - train.flow_scale
          - train.lsvo.epochs
          - train.lsvo.beta
          - train.stvo.epochs
          - train.stvo.beta
          - flow.bf.preset
          - flow.flownet.checkpoint
          - baseline.scale
          - baseline.camera_height
    outs:
      - data/report/${dataset}/report.html
      - data/report/${dataset}/report.md
    metrics:
      - data/report/${dataset}/metrics.json:
          cache: false
    plots:
      - data/report/${dataset}/errors_by_length.csv:
          cache: false
          x: length_m
          y: t_err_pct
      - data/report/${dataset}/errors_by_speed.csv:
          cache: false
          x: speed_kmh
          y: t_err_pct
