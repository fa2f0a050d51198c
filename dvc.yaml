# The paper's pipeline for the active `dataset` (params.yaml). Every stage is a thin `lsvo` command;
# deps/outs/params are exact so that caching is right. Long stages persist their outputs and resume.
stages:
  data:
    cmd: lsvo data
    params:
      - datasets.${dataset}
      - synth
    outs:
      - data/raw/${dataset}:
          cache: false

  prepare:
    cmd: lsvo prepare
    deps:
      - data/raw/${dataset}
    params:
      - datasets.${dataset}
    outs:
      - data/frames/${dataset}

  variants:
    cmd: lsvo variants
    deps:
      - data/frames/${dataset}
    params:
      - datasets.${dataset}
      - variants
    outs:
      - data/variants/${dataset}/index.json

  blur:
    cmd: lsvo blur
    deps:
      - data/raw/${dataset}
      - data/frames/${dataset}
    params:
      - datasets.${dataset}
      - blur
    outs:
      - data/variants/${dataset}/blur

  flownet_pretrain:
    cmd: lsvo flownet pretrain
    deps:
      - data/raw/synthetic
    params:
      - datasets.synthetic.train
      - flownet
    outs:
      - data/models/flownet/flownet.pt:
          persist: true
          cache: false

  flow:
    matrix:
      method: ${flow.methods}
      variant: [d1, d2, d3]
    cmd: lsvo flow compute --method ${item.method} --variant ${item.variant}
    deps:
      - data/variants/${dataset}/index.json
    params:
      - flow.chunk
      - flow.dtype
      - flow.${item.method}
    outs:
      - data/flow/${dataset}/${item.method}/${item.variant}.zarr:
          persist: true

  flow_blur:
    matrix:
      method: ${flow.methods}
    cmd: lsvo flow compute --method ${item.method} --variant d2blur
    deps:
      - data/variants/${dataset}/blur
    params:
      - flow.chunk
      - flow.dtype
      - flow.${item.method}
    outs:
      - data/flow/${dataset}/${item.method}/d2blur.zarr:
          persist: true

  flow_flownet:
    matrix:
      variant: [d1, d2, d3]
    cmd: lsvo flow compute --method flownet --variant ${item.variant}
    deps:
      - data/variants/${dataset}/index.json
      - data/models/flownet/flownet.pt
    params:
      - flow.chunk
      - flow.dtype
      - flow.flownet
    outs:
      - data/flow/${dataset}/flownet/${item.variant}.zarr:
          persist: true

  flow_flownet_blur:
    cmd: lsvo flow compute --method flownet --variant d2blur
    deps:
      - data/variants/${dataset}/blur
      - data/models/flownet/flownet.pt
    params:
      - flow.chunk
      - flow.dtype
      - flow.flownet
    outs:
      - data/flow/${dataset}/flownet/d2blur.zarr:
          persist: true

  train_d1:
    matrix:
      flow: [bf, flownet]
      arch: [stvo, lsvo]
    cmd: lsvo train --run ${item.flow}-${item.arch}-d1
    deps:
      - data/flow/${train_dataset}/${item.flow}/d1.zarr
    params:
      - datasets.${train_dataset}.train
      - train.encoding
      - train.flow_scale
      - train.rotation
      - train.seed
      - train.val_fraction
      - train.mirror
      - train.${item.arch}
    outs:
      - data/models/${train_dataset}/${item.flow}-${item.arch}-d1/model.pt:
          persist: true
          cache: false
    plots:
      - data/models/${train_dataset}/${item.flow}-${item.arch}-d1/log.csv:
          persist: true
          cache: false
          x: epoch

  train_d1d3:
    matrix:
      flow: [bf, flownet]
      arch: [stvo, lsvo]
    cmd: lsvo train --run ${item.flow}-${item.arch}-d1d3
    deps:
      - data/flow/${train_dataset}/${item.flow}/d1.zarr
      - data/flow/${train_dataset}/${item.flow}/d3.zarr
    params:
      - datasets.${train_dataset}.train
      - train.encoding
      - train.flow_scale
      - train.rotation
      - train.seed
      - train.val_fraction
      - train.mirror
      - train.${item.arch}
    outs:
      - data/models/${train_dataset}/${item.flow}-${item.arch}-d1d3/model.pt:
          persist: true
          cache: false
    plots:
      - data/models/${train_dataset}/${item.flow}-${item.arch}-d1d3/log.csv:
          persist: true
          cache: false
          x: epoch

  predict_d1:
    matrix:
      flow: [bf, flownet]
      arch: [stvo, lsvo]
    cmd: lsvo predict --run ${item.flow}-${item.arch}-d1
    deps:
      - data/models/${train_dataset}/${item.flow}-${item.arch}-d1/model.pt
      - data/flow/${dataset}/${item.flow}/d1.zarr
    params:
      - datasets.${dataset}.test
    outs:
      - data/predictions/${dataset}/${item.flow}-${item.arch}-d1

  predict_d1d3:
    matrix:
      flow: [bf, flownet]
      arch: [stvo, lsvo]
    cmd: lsvo predict --run ${item.flow}-${item.arch}-d1d3
    deps:
      - data/models/${train_dataset}/${item.flow}-${item.arch}-d1d3/model.pt
      - data/flow/${dataset}/${item.flow}/d2.zarr
      - data/flow/${dataset}/${item.flow}/d2blur.zarr
    params:
      - datasets.${dataset}.test
    outs:
      - data/predictions/${dataset}/${item.flow}-${item.arch}-d1d3

  baseline:
    cmd: lsvo baseline
    deps:
      - data/raw/${dataset}
      - data/frames/${dataset}
      - data/frames/${train_dataset}
      - data/variants/${dataset}/index.json
    params:
      - datasets.${dataset}.test
      - datasets.${train_dataset}.train
      - blur
      - baseline
    outs:
      - data/predictions/${dataset}/references

  evaluate:
    cmd: lsvo evaluate run
    deps:
      - data/frames/${dataset}
      - data/variants/${dataset}/index.json
      - data/predictions/${dataset}/references
      - data/predictions/${dataset}/bf-stvo-d1
      - data/predictions/${dataset}/bf-lsvo-d1
      - data/predictions/${dataset}/flownet-stvo-d1
      - data/predictions/${dataset}/flownet-lsvo-d1
      - data/predictions/${dataset}/bf-stvo-d1d3
      - data/predictions/${dataset}/bf-lsvo-d1d3
      - data/predictions/${dataset}/flownet-stvo-d1d3
      - data/predictions/${dataset}/flownet-lsvo-d1d3
    params:
      - evaluate
      - datasets.${dataset}.test
      - train.runs
    outs:
      - data/evaluation/${dataset}

  report:
    cmd: lsvo report
    deps:
      - data/frames/${dataset}
      - data/variants/${dataset}/index.json
      - data/evaluation/${dataset}
      - data/predictions/${dataset}/references
      - data/predictions/${dataset}/bf-stvo-d1
      - data/predictions/${dataset}/bf-lsvo-d1
      - data/predictions/${dataset}/flownet-stvo-d1
      - data/predictions/${dataset}/flownet-lsvo-d1
      - data/predictions/${dataset}/bf-stvo-d1d3
      - data/predictions/${dataset}/bf-lsvo-d1d3
      - data/predictions/${dataset}/flownet-stvo-d1d3
      - data/predictions/${dataset}/flownet-lsvo-d1d3
    params:
      - datasets.${dataset}.test
      - train.runs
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
