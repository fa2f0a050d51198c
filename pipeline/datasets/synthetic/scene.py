"""The static driving world of one sequence, laid out along its (already generated) trajectory.

Road (lanes, markings, parking strip, curbs) on the plane y = CAMERA_HEIGHT, sidewalks, building
boxes at 3..25 m from the path with gaps, low walls, a second row of tall buildings at 35..80 m seen
through the gaps, parked cars (three boxes each), poles (cylinders) and street trees (a trunk and a spherical crown). Every object is checked
against the whole path so that the car never drives through it. The appearance (palette,
textures, light, camera sensor) is drawn per sequence.

Primitive tables (float64, one row per object), the renderer's input:
    boxes (B, 14): cx, cy, cz, cos(yaw), sin(yaw), hx, hy, hz, material, r, g, b, u0, v0
        (local frame: x lateral, y down, z along the road; world = c + Ry(yaw) local)
    cylinders (C, 9): x, z, radius, y_top, y_bottom, material, r, g, b
    spheres (S, 8): x, y, z (centre), radius, material, r, g, b
    markings (K, 5): lateral centre d, half width, dash length (0 = solid), gap, phase
"""

from __future__ import annotations

import colorsys
from dataclasses import dataclass

import numpy as np
from numba import njit

from pipeline.datasets.synthetic import textures as tx
from pipeline.datasets.synthetic.motion import CAMERA_HEIGHT, Trajectory
from pipeline.datasets.synthetic.sensor import Sensor, draw_sensor

PATH_STEP = 0.5  # m between path samples
BACK, AHEAD = 80.0, 260.0  # m of world before the first and after the last pose
GRID_CELL = 1.0  # m, nearest-path-sample lookup grid
GRID_REACH = 16.0  # m from the path where the ground lookup knows the road
SKY_RADIANCE = 1.6  # the sky's brightness against a white surface facing the sun


@dataclass(frozen=True)
class Scene:
    """Everything the renderer needs for one sequence (see module docstring for the tables)."""

    path: np.ndarray  # (M, 2) x, z samples every PATH_STEP metres along the road centre line of the car
    tangent: np.ndarray  # (M, 2) unit tangents
    arclength: np.ndarray  # (M,) s of each sample
    grid: np.ndarray  # (GZ, GX) int32 nearest path sample of each cell, -1 beyond GRID_REACH
    grid_origin: np.ndarray  # (2,) x, z of cell (0, 0)'s corner
    road: np.ndarray  # (4,) d_left, d_right (lateral road edges, + = right), curb width, ground y
    markings: np.ndarray  # (K, 5)
    boxes: np.ndarray  # (B, 14)
    cylinders: np.ndarray  # (C, 9)
    spheres: np.ndarray  # (S, 8)
    light: np.ndarray  # (12,) sun direction (3), ambient, diffuse, sky horizon rgb, sky zenith rgb, fog m
    sensor: Sensor  # the camera's exposure, tone curve and noise (sensor.py)
    atlas: tx.TextureAtlas


def draw_palette(rng: np.random.Generator) -> dict:
    """Per-sequence colours: a base hue for facades, grey levels for road and pavements, and more."""
    hue = rng.random()
    facades = [tx.random_colour(rng, (hue + k * rng.uniform(0.05, 0.3)) % 1.0, (0.1, 0.5), (0.45, 0.9))
               for k in range(tx.N_FACADES)]
    return {
        "asphalt": rng.uniform(0.14, 0.34),
        "sidewalk": tx.random_colour(rng, rng.random(), (0.0, 0.18), (0.45, 0.75)),
        "plaza": tx.random_colour(rng, rng.uniform(0.15, 0.35), (0.15, 0.5), (0.3, 0.55)),
        "curb": tx.random_colour(rng, 0.1, (0.0, 0.08), (0.6, 0.8)),
        "wall": tx.random_colour(rng, rng.random(), (0.05, 0.35), (0.4, 0.75)),
        "pole": tx.random_colour(rng, rng.random(), (0.0, 0.25), (0.3, 0.6)),
        "glass": tx.random_colour(rng, rng.uniform(0.5, 0.65), (0.2, 0.5), (0.15, 0.35)),
        "facades": facades,
    }


def resample_path(path_xz: np.ndarray, back: float = BACK, ahead: float = AHEAD,
                  step: float = PATH_STEP) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Dense vehicle positions (M, 2) -> samples every `step` m, extended straight at both ends.

    Returns (points (K, 2), unit tangents (K, 2), arclength (K,) with s = 0 at the first pose).
    """
    seg = np.linalg.norm(np.diff(path_xz, axis=0), axis=1)
    keep = np.concatenate([[True], seg > 1e-9])
    pts = path_xz[keep]
    s = np.concatenate([[0.0], np.cumsum(seg[seg > 1e-9])])
    s_new = np.arange(0.0, s[-1] + 1e-9, step) if s[-1] > 0 else np.zeros(1)
    mid = np.stack([np.interp(s_new, s, pts[:, 0]), np.interp(s_new, s, pts[:, 1])], -1)
    start_dir = np.array([0.0, 1.0])  # heading 0 at the first pose: +z
    end_dir = _unit(mid[-1] - mid[-2]) if len(mid) > 1 else start_dir
    before = mid[0] - start_dir * np.arange(int(back / step), 0, -1)[:, None] * step
    after = mid[-1] + end_dir * np.arange(1, int(ahead / step) + 1)[:, None] * step
    points = np.concatenate([before, mid, after])
    arclength = np.concatenate([-np.arange(int(back / step), 0, -1) * step, s_new,
                                s_new[-1] + np.arange(1, int(ahead / step) + 1) * step])
    tangent = np.gradient(points, axis=0)
    tangent /= np.linalg.norm(tangent, axis=1, keepdims=True)
    return points, tangent, arclength


def _unit(v: np.ndarray) -> np.ndarray:
    return v / max(float(np.linalg.norm(v)), 1e-12)


def nearest_sample_grid(points: np.ndarray, reach: float = GRID_REACH,
                        cell: float = GRID_CELL) -> tuple[np.ndarray, np.ndarray]:
    """(GZ, GX) int32 index of the nearest path sample for every cell centre within `reach`, else -1.

    Returns (grid, origin): origin (2,) is the x, z of cell (0, 0)'s corner.
    """
    lo = points.min(0) - reach - cell
    nx, nz = (np.ceil((points.max(0) + reach + cell - lo) / cell)).astype(int)
    grid = np.full((nz, nx), -1, np.int32)
    _stamp_nearest(points, lo, cell, reach, grid, np.full((nz, nx), np.inf))
    return grid, lo


@njit(cache=True)
def _stamp_nearest(points, lo, cell, reach, grid, best):
    r = int(np.ceil(reach / cell))
    for i in range(points.shape[0]):
        x, z = points[i, 0], points[i, 1]
        cx, cz = int((x - lo[0]) / cell), int((z - lo[1]) / cell)
        for gz in range(max(cz - r, 0), min(cz + r + 1, grid.shape[0])):
            for gx in range(max(cx - r, 0), min(cx + r + 1, grid.shape[1])):
                d2 = (lo[0] + (gx + 0.5) * cell - x) ** 2 + (lo[1] + (gz + 0.5) * cell - z) ** 2
                if d2 < best[gz, gx] and d2 <= reach * reach:
                    best[gz, gx] = d2
                    grid[gz, gx] = i


class _Layout:
    """Collects boxes, cylinders and spheres, rejecting any that come closer to the path than allowed."""

    def __init__(self, points: np.ndarray, tangent: np.ndarray):
        self.points, self.tangent = points, tangent
        self.boxes: list[list[float]] = []
        self.cylinders: list[list[float]] = []
        self.spheres: list[list[float]] = []

    def frame(self, index: int) -> tuple[np.ndarray, np.ndarray, float]:
        """Position, right vector and yaw of path sample `index`."""
        t = self.tangent[index]
        return self.points[index], np.array([t[1], -t[0]]), float(np.arctan2(t[0], t[1]))

    def clearance(self, centre: np.ndarray, yaw: float, hx: float, hz: float) -> float:
        """Smallest distance from any path sample to the footprint rectangle."""
        c, s = np.cos(yaw), np.sin(yaw)
        rel = self.points - centre
        lx = c * rel[:, 0] - s * rel[:, 1]
        lz = s * rel[:, 0] + c * rel[:, 1]
        return float(np.min(np.hypot(np.maximum(np.abs(lx) - hx, 0), np.maximum(np.abs(lz) - hz, 0))))

    def add_box(self, centre: np.ndarray, yaw: float, half: tuple, bottom: float, material: int,
                tint: tuple, min_clear: float, uv: tuple = (0.0, 0.0)) -> bool:
        hx, hy, hz = half
        if self.clearance(centre, yaw, hx, hz) < min_clear:
            return False
        self.boxes.append([centre[0], bottom - hy, centre[1], np.cos(yaw), np.sin(yaw), hx, hy, hz,
                           material, *tint, *uv])
        return True

    def add_cylinder(self, centre: np.ndarray, radius: float, height: float, material: int, tint: tuple,
                     min_clear: float) -> bool:
        if float(np.min(np.linalg.norm(self.points - centre, axis=1))) - radius < min_clear:
            return False
        self.cylinders.append([centre[0], centre[1], radius, CAMERA_HEIGHT - height, CAMERA_HEIGHT,
                               material, *tint])
        return True

    def add_sphere(self, centre: np.ndarray, height: float, radius: float, material: int, tint: tuple) -> None:
        """A sphere whose centre stands `height` above the road at ground point `centre` (x, z)."""
        self.spheres.append([centre[0], CAMERA_HEIGHT - height, centre[1], radius, material, *tint])


def _buildings(rng, lay: _Layout, side: float, edge: float, arclength: np.ndarray,
               row: str) -> None:
    """One row of buildings on `side` (+1 right, -1 left); `edge` = |road edge| on that side."""
    s, s_end = arclength[0] + 5.0, arclength[-1] - 5.0
    near = row == "front"
    setback = rng.uniform(max(3.0, edge + 1.5), 12.0) if near else rng.uniform(35.0, 60.0)
    while s < s_end:
        kind = rng.choice(["building", "gap", "wall", "lot"], p=[0.62, 0.2, 0.1, 0.08]) if near else "building"
        length = {"building": rng.uniform(7.0, 26.0) if near else rng.uniform(15.0, 45.0),
                  "gap": rng.uniform(2.0, 10.0), "wall": rng.uniform(8.0, 30.0), "lot": rng.uniform(15.0, 40.0)}[kind]
        if near:
            setback = float(np.clip(setback + rng.normal(0, 3.0), max(3.0, edge + 1.5), 25.0))
        else:
            setback = float(np.clip(setback + rng.normal(0, 8.0), 35.0, 80.0))
        if kind in ("building", "wall"):
            index = int(np.searchsorted(arclength, s + length / 2))
            index = min(index, len(arclength) - 1)
            point, right, yaw = lay.frame(index)
            if kind == "building":
                depth = rng.uniform(8.0, 16.0)
                height = rng.uniform(4.0, 20.0) if near else rng.uniform(12.0, 40.0)
                material = tx.FACADE0 + int(rng.integers(tx.N_FACADES))
                tint = tuple(rng.uniform(0.85, 1.15, 3))
                clear = edge + 1.0 if near else 20.0
            else:
                depth, height, material, tint, clear = 0.3, rng.uniform(1.2, 3.0), tx.WALL, (1.0, 1.0, 1.0), edge + 1.0
            centre = point + right * side * (setback + depth / 2)
            uv = tuple(rng.uniform(0, 50, 2))
            half = (depth / 2, height / 2, length / 2)
            if not lay.add_box(centre, yaw, half, CAMERA_HEIGHT, material, tint, clear, uv) and near:
                half = (depth / 2, height / 2, length / 4)  # a shorter one may fit on a bend
                lay.add_box(centre, yaw, half, CAMERA_HEIGHT, material, tint, clear, uv)
        s += length


def _parked_cars(rng, lay: _Layout, side: float, lateral: float, arclength: np.ndarray) -> None:
    """Parked cars in a parking strip centred at |d| = lateral: tyres, body and cabin boxes."""
    s = arclength[0] + rng.uniform(2.0, 10.0)
    while s < arclength[-1] - 5.0:
        length = rng.uniform(3.8, 4.9)
        if rng.random() < 0.65:
            index = min(int(np.searchsorted(arclength, s + length / 2)), len(arclength) - 1)
            point, right, yaw = lay.frame(index)
            centre = point + right * side * lateral
            width = rng.uniform(1.65, 1.9)
            colour = colorsys.hsv_to_rgb(rng.random(), rng.uniform(0.0, 0.8), rng.uniform(0.15, 0.9))
            if lay.add_box(centre, yaw, (width / 2 - 0.08, 0.2, length / 2 - 0.35), CAMERA_HEIGHT,
                           tx.TYRE, (1.0, 1.0, 1.0), 1.2):
                body_h = rng.uniform(0.55, 0.8)
                lay.add_box(centre, yaw, (width / 2, body_h / 2, length / 2), CAMERA_HEIGHT - 0.3,
                            tx.PAINT, colour, 1.2)
                cabin = rng.uniform(0.45, 0.65)
                shift = np.array([-right[1], right[0]]) * rng.uniform(-0.3, 0.1) * length
                lay.add_box(centre + shift, yaw, (width / 2 - 0.12, rng.uniform(0.22, 0.32), cabin * length / 2),
                            CAMERA_HEIGHT - 0.3 - body_h, tx.GLASS, (1.0, 1.0, 1.0), 1.2)
        s += length + rng.uniform(0.6, 3.0)


def _poles(rng, lay: _Layout, side: float, lateral: float, arclength: np.ndarray, colour: tuple) -> None:
    s = arclength[0] + rng.uniform(0.0, 20.0)
    spacing = rng.uniform(12.0, 30.0)
    while s < arclength[-1]:
        index = min(int(np.searchsorted(arclength, s)), len(arclength) - 1)
        point, right, _ = lay.frame(index)
        lay.add_cylinder(point + right * side * lateral, rng.uniform(0.07, 0.16), rng.uniform(3.5, 9.0),
                         tx.POLE, colour, lateral - 0.5)
        s += spacing * rng.uniform(0.7, 1.3)


def _trees(rng, lay: _Layout, side: float, lateral: float, arclength: np.ndarray) -> None:
    """Street trees on the sidewalk at |d| = lateral: a trunk and a crown whose lowest leaves hang 2.6-4 m
    above the road (the car passes beneath any that reach over it)."""
    s = arclength[0] + rng.uniform(0.0, 10.0)
    spacing = rng.uniform(7.0, 16.0)
    while s < arclength[-1]:
        index = min(int(np.searchsorted(arclength, s)), len(arclength) - 1)
        point, right, _ = lay.frame(index)
        foot = point + right * side * (lateral + rng.uniform(-0.3, 0.3))
        crown = rng.uniform(1.6, 3.4)
        height = crown + rng.uniform(2.6, 4.0)
        tint = tuple(rng.uniform(0.8, 1.2, 3))
        if lay.add_cylinder(foot, rng.uniform(0.12, 0.25), height, tx.BARK, (1.0, 1.0, 1.0), lateral - 0.6):
            lay.add_sphere(foot, height, crown, tx.FOLIAGE, tint)
        s += spacing * rng.uniform(0.6, 1.4)


def build_scene(trajectory: Trajectory, rng: np.random.Generator) -> Scene:
    """Lay out road, buildings, walls, parked cars, poles and trees along `trajectory`, and draw its look."""
    points, tangent, arclength = resample_path(trajectory.path_xz)
    lane = rng.uniform(3.0, 3.7)
    lanes_left = int(rng.integers(1, 3))
    parking = [rng.random() < 0.7, lanes_left == 1 and rng.random() < 0.5]  # right, left
    d_right = lane / 2 + 2.2 * parking[0]
    d_left = -(lanes_left * lane + lane / 2 + 2.2 * parking[1])
    curb = rng.uniform(0.15, 0.3)
    phase = rng.uniform(0, 9)
    dash, gap = rng.choice([[3.0, 6.0], [6.0, 12.0], [4.0, 8.0]])
    # Solid edge lines, dashed lane separators, solid lines between the lanes and parking strips.
    markings = [[d_right - 0.25, 0.07, 0.0, 0.0, 0.0], [d_left + 0.25, 0.07, 0.0, 0.0, 0.0]]
    for k in range(lanes_left):
        markings.append([-lane / 2 - k * lane, 0.06, dash, gap, phase + 3.1 * k])
    if parking[0]:
        markings.append([lane / 2, 0.06, 0.0, 0.0, 0.0])
    if parking[1]:
        markings.append([-(lanes_left * lane + lane / 2), 0.06, 0.0, 0.0, 0.0])
    lay = _Layout(points, tangent)
    palette = draw_palette(rng)
    for side, edge in ((1.0, d_right), (-1.0, -d_left)):
        _buildings(rng, lay, side, edge + curb, arclength, "front")
        _buildings(rng, lay, side, edge + curb, arclength, "back")
    if parking[0]:
        _parked_cars(rng, lay, 1.0, lane / 2 + 1.1, arclength)
    if parking[1]:
        _parked_cars(rng, lay, -1.0, -d_left - 1.1, arclength)
    for side, edge in ((1.0, d_right), (-1.0, -d_left)):
        if rng.random() < 0.85:
            _poles(rng, lay, side, edge + curb + rng.uniform(0.4, 1.2), arclength, palette["pole"])
    for side, edge in ((1.0, d_right), (-1.0, -d_left)):
        if rng.random() < 0.6:
            _trees(rng, lay, side, edge + curb + rng.uniform(1.2, 2.2), arclength)
    grid, origin = nearest_sample_grid(points)
    elevation = np.deg2rad(rng.uniform(25.0, 65.0))
    azimuth = rng.uniform(0, 2 * np.pi)
    sun = np.array([np.cos(elevation) * np.sin(azimuth), -np.sin(elevation), np.cos(elevation) * np.cos(azimuth)])
    # The sky is several times brighter than the street the camera exposes for: it clips, as KITTI's does.
    horizon = SKY_RADIANCE * np.array(colorsys.hsv_to_rgb(rng.uniform(0.5, 0.65), rng.uniform(0.05, 0.25),
                                                          rng.uniform(0.75, 0.95)))
    zenith = SKY_RADIANCE * np.array(colorsys.hsv_to_rgb(rng.uniform(0.55, 0.66), rng.uniform(0.3, 0.7),
                                                         rng.uniform(0.55, 0.85)))
    # Sunny (KITTI's usual weather: the shade gets a quarter to a third of the light) or hazy.
    ambient, sun_light = (rng.uniform(0.35, 0.5), rng.uniform(0.4, 0.6)) if rng.random() < 0.2 else \
        (rng.uniform(0.2, 0.3), rng.uniform(0.75, 1.0))
    light = np.concatenate([sun, [ambient, sun_light], horizon, zenith, [rng.uniform(600.0, 2500.0)]])
    sensor = draw_sensor(rng)
    atlas = tx.make_atlas(rng, palette)
    boxes = np.asarray(lay.boxes, np.float64).reshape(-1, 14)
    cylinders = np.asarray(lay.cylinders, np.float64).reshape(-1, 9)
    spheres = np.asarray(lay.spheres, np.float64).reshape(-1, 8)
    return Scene(path=points, tangent=tangent, arclength=arclength, grid=grid, grid_origin=origin,
                 road=np.array([d_left, d_right, curb, CAMERA_HEIGHT]), markings=np.asarray(markings, np.float64),
                 boxes=boxes, cylinders=cylinders, spheres=spheres, light=light, sensor=sensor, atlas=atlas)
