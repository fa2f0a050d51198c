"""One thin module per DVC stage: read params, call the library, write outputs atomically.

Each module has ``run(params: Params, ...)``; the `lsvo` CLI calls it (dvc.yaml runs `lsvo <stage>`).
"""
