"""Training and prediction of the VO networks, one module per concept.

`loader` (chunk-aware batches from the flow store), `device` (device, threads and precision),
`checkpoints` (the run's checkpoint and log files), `train` (the configuration and the loop),
`predict` (trajectories from a checkpoint).
"""
