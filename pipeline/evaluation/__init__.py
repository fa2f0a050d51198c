"""Evaluation: the KITTI odometry metric, trajectory alignment and errors, plots and the report."""
