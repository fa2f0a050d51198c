"""Evaluation: the KITTI odometry metric, trivial reference trajectories, plots and the report."""
