"""Image figures and flow errors without ground truth (pipeline.evaluation.scene_realism), on exact cases."""

from __future__ import annotations

import math

import numpy as np
import pytest

from pipeline.evaluation.scene_realism import endpoint_error, image_figures, photometric_error, sampson_error

K = np.array([[100.0, 0.0, 40.0], [0.0, 100.0, 15.0], [0.0, 0.0, 1.0]])


def planar_flow(relative: np.ndarray, depth: float, h: int = 30, w: int = 80) -> np.ndarray:
    """Exact flow (2, h, w) of a fronto-parallel plane at `depth` from camera i to camera j."""
    v, u = np.mgrid[0:h, 0:w].astype(np.float64)
    rays = np.linalg.inv(K) @ np.stack([u, v, np.ones_like(u)]).reshape(3, -1)
    points_j = np.linalg.inv(relative) @ np.vstack([rays * depth, np.ones(rays.shape[1])])
    pixels = K @ points_j[:3]
    return (pixels[:2] / pixels[2]).reshape(2, h, w) - np.stack([u, v])


def motion(yaw_deg: float, t: tuple[float, float, float]) -> np.ndarray:
    c, s = math.cos(math.radians(yaw_deg)), math.sin(math.radians(yaw_deg))
    relative = np.eye(4)
    relative[:3, :3] = [[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]]
    relative[:3, 3] = t
    return relative


def test_exact_matches_lie_on_their_epipolar_lines_and_an_offset_across_them_costs_half_its_norm():
    forward = motion(2.0, (0.1, 0.02, 1.0))
    for depth in (5.0, 40.0):
        assert sampson_error(planar_flow(forward, depth), K, forward) < 1e-9
    sideways = motion(0.0, (1.0, 0.0, 0.0))  # epipolar lines run along the rows
    flow = planar_flow(sideways, 10.0)
    flow[1] += 1.0  # one pixel down, across every line
    assert sampson_error(flow, K, sideways) == pytest.approx(1 / math.sqrt(2), rel=1e-9)
    flow[0] += 3.0  # along the lines: no epipolar cost
    assert sampson_error(flow, K, sideways) == pytest.approx(1 / math.sqrt(2), rel=1e-9)
    valid = np.zeros(flow.shape[1:], bool)
    valid[:, :10] = True
    flow[1, :, 10:] += 5.0
    assert sampson_error(flow, K, sideways, valid) == pytest.approx(1 / math.sqrt(2), rel=1e-9)
    assert sampson_error(flow, K, motion(3.0, (0.0, 0.0, 0.1))) is None  # too short a baseline


def test_photometric_error_is_zero_for_the_true_shift_and_grows_without_it():
    rng = np.random.default_rng(0)
    scene = rng.integers(0, 256, (30, 90)).astype(np.uint8)
    first, second = scene[:, 5:85], scene[:, 2:82]  # the content moves 3 px right
    flow = np.zeros((2, 30, 80))
    flow[0] = 3.0
    assert photometric_error(first, second, flow) == 0.0
    assert photometric_error(first, second, np.zeros_like(flow)) > 50.0
    colour = np.repeat(first[..., None], 3, axis=2)
    assert photometric_error(colour, second, flow) == 0.0
    valid = np.zeros((30, 80), bool)
    valid[:, 40:] = True
    assert photometric_error(first, second, flow + 0.0, valid) == 0.0


def test_image_figures_of_known_images():
    half = np.zeros((40, 60), np.uint8)
    half[:, 30:] = 255
    figures = image_figures(half)
    assert (figures["mean"], figures["std"], figures["saturated_pct"], figures["dark_pct"]) == (127.5, 127.5, 50.0, 50.0)
    assert figures["gradient_p50"] == 0.0 and figures["gradient_p90"] == 0.0  # 2 of 60 columns on the edge
    rng = np.random.default_rng(1)
    noisy = np.clip(np.round(100.0 + 3.0 * rng.standard_normal((200, 300))), 0, 255).astype(np.uint8)
    assert image_figures(noisy)["noise"] == pytest.approx(3.0, rel=0.05)
    assert endpoint_error(np.ones((2, 4, 5)), np.zeros((2, 4, 5)), np.ones((4, 5), bool)) == pytest.approx(math.sqrt(2))
