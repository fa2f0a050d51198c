"""The synthetic world's camera (sensor.py) and its sun's cast shadows (shadows.py), on exact cases."""

from __future__ import annotations

import math

import numpy as np
import pytest

from pipeline.datasets.synthetic.motion import CAMERA_HEIGHT
from pipeline.datasets.synthetic.sensor import METERED, AutoExposure, Sensor, capture, metered_gain
from pipeline.datasets.synthetic.shadows import SHADOW_SIZE, shadow_map, sun_frame, sun_shadow, sunlit

LINEAR = Sensor(key=0.3, adapt=0.25, gamma=1.0, black=0.0, read_noise=1.0, shot_noise=0.04, seed=7)


def test_noise_has_the_poisson_gaussian_variance_and_is_fixed_per_frame():
    radiance = np.full((200, 300, 3), 0.2)  # 51 numbers at gain 1
    image = capture(radiance, LINEAR, 1.0, grey=True, frame=3).astype(float)
    assert image.shape == (200, 300)
    assert image.mean() == pytest.approx(51.0, abs=0.05)
    assert image.std() == pytest.approx(math.sqrt(1.0 + 0.04 * 51.0), rel=0.03)  # 1.74, rounding adds 1/12
    again = capture(radiance, LINEAR, 1.0, grey=True, frame=3)
    other = capture(radiance, LINEAR, 1.0, grey=True, frame=4)
    assert np.array_equal(image, again) and not np.array_equal(image, other)
    clean = capture(radiance, LINEAR, 1.0, grey=True, frame=None)
    assert np.all(clean == 51)


def test_bright_parts_clip_at_white_and_colour_keeps_its_channels():
    radiance = np.zeros((10, 10, 3))
    radiance[:5] = 3.0  # a sky three times white
    radiance[5:] = (0.1, 0.2, 0.4)
    grey = capture(radiance, LINEAR, 1.0, grey=True, frame=None)
    assert np.all(grey[:5] == 255)
    assert np.all(grey[5:] == round(255 * (0.299 * 0.1 + 0.587 * 0.2 + 0.114 * 0.4)))
    colour = capture(radiance, LINEAR, 1.0, grey=False, frame=None)
    assert colour.shape == (10, 10, 3) and tuple(colour[9, 9]) == (26, 51, 102)


def test_auto_exposure_meters_the_street_and_adapts_geometrically():
    street = np.full((100, 50, 3), 0.15)
    sky = street.copy()
    sky[: int(round((1 - METERED) * 100))] = 5.0
    assert metered_gain(sky, LINEAR) == pytest.approx(0.3 / 0.15) == metered_gain(street, LINEAR)
    exposure = AutoExposure(LINEAR)
    assert exposure(street) == pytest.approx(2.0)  # the first frame: its own metering
    darker = np.full((100, 50, 3), 0.075)  # a step into shade: the target gain doubles
    gains = [exposure(darker) for _ in range(5)]
    expected = [2.0 * 2.0 ** (1 - 0.75 ** (k + 1)) for k in range(5)]
    assert gains == pytest.approx(expected, rel=1e-12)


def test_a_box_casts_the_shadow_its_height_and_the_sun_give():
    """A 4 m box of 2 x 2 m at z = 20 under a sun 45 deg high straight ahead (+z): its shadow covers the
    road from its near face (z = 19) 4 m towards the camera, x within +-1 m; the rest of the road and the
    box's sunward face are lit."""
    box = np.array([[0.0, CAMERA_HEIGHT - 2.0, 20.0, 1.0, 0.0, 1.0, 2.0, 1.0, 0, 1, 1, 1, 0, 0]])
    none_c, none_s = np.zeros((0, 9)), np.zeros((0, 8))
    sun = np.array([0.0, -math.sin(math.pi / 4), math.cos(math.pi / 4)])  # y down: towards the sun is up
    frame = sun_frame(sun, np.zeros(3), np.array([0.0, 0.0, 1.0]))
    shadow = np.empty((SHADOW_SIZE, SHADOW_SIZE))
    shadow_map(frame, box, none_c, none_s, shadow, np.empty((8, 3)))
    road = CAMERA_HEIGHT
    for z in (15.5, 17.0, 18.5):
        assert sunlit(frame, shadow, 0.0, road, z) == 0.0, z
    for x, z in ((0.0, 14.5), (0.0, 23.0), (1.5, 17.0), (-1.5, 17.0), (0.0, 10.0)):
        assert sunlit(frame, shadow, x, road, z) == 1.0, (x, z)
    assert sunlit(frame, shadow, 0.0, road - 2.0, 21.0) == 1.0  # the face turned to the sun
    assert sunlit(frame, shadow, 0.0, road - 2.0, 19.0) == 0.0  # the face turned away lies in its own shadow
    assert sunlit(frame, shadow, 0.0, road, 500.0) == 1.0  # beyond the map: lit


def test_maps_built_for_other_cameras_agree_where_both_reach():
    """The texel grid is fixed in the world: a map built a few metres back lights every point near the
    camera as a fresh one does, which is what lets a drive reuse its map between refreshes."""
    rng = np.random.default_rng(2)
    boxes = np.zeros((12, 14))
    boxes[:, 0], boxes[:, 2] = rng.uniform(-15, 15, 12), rng.uniform(5, 50, 12)
    boxes[:, 3], boxes[:, 5:8] = 1.0, rng.uniform(0.5, 3.0, (12, 3))
    boxes[:, 1] = CAMERA_HEIGHT - boxes[:, 6]
    spheres = np.array([[2.0, CAMERA_HEIGHT - 5.0, 12.0, 2.0, 0, 1, 1, 1]])
    poles = np.array([[-3.0, 8.0, 0.15, CAMERA_HEIGHT - 6.0, CAMERA_HEIGHT, 0, 1, 1, 1]])
    sun = np.array([0.5, -0.6, 0.4]) / np.linalg.norm([0.5, -0.6, 0.4])
    heading = np.array([0.1, 0.0, 1.0])
    here = sun_shadow(sun, np.array([3.3, 0.0, 5.1]), heading, boxes, poles, spheres)
    back = sun_shadow(sun, np.zeros(3), heading, boxes, poles, spheres)
    assert back.serves(np.array([3.3, 0.0, 5.1]), heading) and not back.serves(np.array([0.0, 0.0, 9.0]), heading)
    lit = [(sunlit(here.frame, here.texels, x, CAMERA_HEIGHT, z), sunlit(back.frame, back.texels, x, CAMERA_HEIGHT, z))
           for x in np.linspace(-12, 12, 25) for z in np.linspace(6, 40, 35)]
    np.testing.assert_allclose([a for a, _ in lit], [b for _, b in lit], rtol=0, atol=1e-9)  # float rounding only
    assert 0.1 < np.mean([a == 0.0 for a, _ in lit]) < 0.9  # the boxes shade part of the road
