"""The built-in synthetic driving world: KITTI-layout sequences with exact GT depth and flow.

A small static town per sequence (textured road with lane markings, facades at 3-25 m with gaps
onto a far row of buildings, walls, parked cars, poles, sky), seen by a KITTI-like camera (f = 0.58
x width, 1.65 m above the road, 10 Hz) on a car-like drive (0-60 km/h, stops, turns up to 20 deg/s).

    render_dataset(root)                            # 11 sequences 00..10, 240 frames, 620x188
    open_sequence(root, "03")                       # pipeline.datasets.kitti reads it
    depth = load_depth(root, "03", [i, j])          # (2, H, W) float32 metres, inf = sky
    flow, valid = gt_flow(depth[0], P[i], P[j], K, depth[1])
    flow, valid = gt_flow_at_size(depth[0], P[i], P[j], K, 300, 94, depth[1])
"""

from pipeline.datasets.synthetic.dataset import (
    DEFAULT_SEQUENCES,
    calibration,
    net_turn_deg,
    render_dataset,
    render_sequence,
    sequence_trajectory,
    turn_balanced,
)
from pipeline.datasets.synthetic.groundtruth import (
    DEPTH_FILE,
    depth_path,
    gt_flow,
    gt_flow_at_size,
    load_depth,
    resize_flow,
    sequence_gt_flow,
)
from pipeline.datasets.synthetic.motion import CAMERA_HEIGHT, MAX_SPEED, MAX_YAW_RATE, generate_trajectory
from pipeline.datasets.synthetic.render import camera_matrix, render_frame
from pipeline.datasets.synthetic.scene import build_scene

__all__ = [
    "CAMERA_HEIGHT", "DEFAULT_SEQUENCES", "DEPTH_FILE", "MAX_SPEED", "MAX_YAW_RATE", "build_scene", "calibration",
    "camera_matrix", "depth_path", "generate_trajectory", "gt_flow", "gt_flow_at_size", "load_depth", "net_turn_deg",
    "render_dataset", "render_frame", "render_sequence", "resize_flow", "sequence_gt_flow", "sequence_trajectory",
    "turn_balanced",
]
