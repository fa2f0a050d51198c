"""The camera that images the synthetic world: auto-exposure, a clipping sensor with noise, grey or colour.

KITTI's odometry cameras (Point Grey Flea 2, 8 bit, auto exposure) expose for the street, so a bright
sky and sunlit walls saturate, and every frame carries photon and read noise. Per frame k, from the
renderer's linear radiance L (H, W, 3):

    Y = 0.299 L_r + 0.587 L_g + 0.114 L_b           the grey sensor's signal (colour: each channel)
    g_k = g_{k-1} (key / mean(Y_k) / g_{k-1})^adapt   auto-exposure towards the sequence's key, smoothed;
                                                      the mean over the lower METERED of the rows
    e = 255 g_k Y + n,  n ~ N(0, read^2 + shot 255 g_k Y)   electrons as 8-bit numbers, Poisson-Gaussian
    DN = round(255 (black + (1 - black) clip(e / 255, 0, 1)^gamma))

The first frame's gain is its own metered value. Noise of frame k is drawn from
default_rng([sensor.seed, k]): the same sequence gives the same bytes. Without noise the image is a
pure function of the radiance, which the exact-flow tests use.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

LUMA = np.array([0.299, 0.587, 0.114])
METERED = 0.6  # the fraction of the rows, from the bottom, that auto-exposure meters


@dataclass(frozen=True)
class Sensor:
    """One sequence's camera settings (drawn per sequence by draw_sensor)."""

    key: float  # the mean linear grey level auto-exposure aims for (0..1)
    adapt: float  # the fraction of the way (in log gain) auto-exposure moves a frame
    gamma: float  # tone curve exponent
    black: float  # black level, as a fraction of white
    read_noise: float  # std of the read noise, 8-bit numbers
    shot_noise: float  # photon noise variance per 8-bit number of signal
    seed: int  # noise of frame k: default_rng([seed, k])


def draw_sensor(rng: np.random.Generator) -> Sensor:
    """A KITTI-like camera: exposed for the street (the sky clips), noise of about 1.5-2.5 numbers at mid grey."""
    return Sensor(key=rng.uniform(0.24, 0.36), adapt=rng.uniform(0.15, 0.35), gamma=rng.uniform(0.85, 1.1),
                  black=rng.uniform(0.02, 0.06), read_noise=rng.uniform(0.6, 1.4), shot_noise=rng.uniform(0.015, 0.04),
                  seed=int(rng.integers(2**31)))


def signal(linear: np.ndarray, grey: bool) -> np.ndarray:
    """What the sensor integrates: luminance (H, W) for a grey camera, else the three channels (H, W, 3)."""
    return linear @ LUMA if grey else linear


def metered_gain(linear: np.ndarray, sensor: Sensor) -> float:
    """The gain that brings the mean luminance of the frame's lower METERED rows (the street, not the sky)
    to the sensor's key."""
    street = linear[int(round((1.0 - METERED) * linear.shape[0])):]
    return sensor.key / max(float((street @ LUMA).mean()), 1e-6)


class AutoExposure:
    """The exposure loop of one drive: call once per frame, in order, for that frame's gain."""

    def __init__(self, sensor: Sensor):
        self.sensor, self.gain = sensor, None

    def __call__(self, linear: np.ndarray) -> float:
        target = metered_gain(linear, self.sensor)
        self.gain = target if self.gain is None else self.gain * (target / self.gain) ** self.sensor.adapt
        return self.gain


def capture(linear: np.ndarray, sensor: Sensor, gain: float, grey: bool, frame: int | None) -> np.ndarray:
    """The 8-bit image (H, W) grey or (H, W, 3) RGB of radiance `linear` at `gain`; noise of `frame`, none if None."""
    electrons = 255.0 * gain * signal(linear, grey)
    if frame is not None:
        rng = np.random.default_rng([sensor.seed, frame])
        sigma = np.sqrt(sensor.read_noise ** 2 + sensor.shot_noise * np.maximum(electrons, 0.0))
        electrons = electrons + sigma * rng.standard_normal(electrons.shape)
    level = np.clip(electrons / 255.0, 0.0, 1.0) ** sensor.gamma
    return np.round(255.0 * (sensor.black + (1.0 - sensor.black) * level)).astype(np.uint8)
