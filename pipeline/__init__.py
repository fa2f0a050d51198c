"""LS-VO pipeline: learned monocular visual odometry from dense optical flow.

The library half of the project. Modules follow the pipeline's flow:
datasets -> frames -> variants -> flow -> flowstore -> models -> training/predict -> evaluation.
"""

__version__ = "0.1.0"
