"""Ray intersections with the world's primitives (oriented boxes, vertical cylinders, spheres), shared by the
camera's ray caster (render.py) and the sun's shadow map (shadows.py).

A ray is origin (ox, oy, oz) + t (dx, dy, dz); a hit returns its parameter t (the z-depth for camera rays
whose direction has z = 1 in the camera frame, the distance for unit directions).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

NEAR = 0.05  # m, the smallest ray parameter counted as a hit (the camera's near clipping distance in z)
# No NRT: the kernels allocate nothing, and without reference counting every helper call is cheap
# (array arguments otherwise cost atomic increments per call, which dominated the shading time).
fast = njit(cache=True, error_model="numpy", _nrt=False)


@fast
def box_corners(corners, cx_, cy_, cz_, c, s, hx, hy, hz):
    """Fill corners (8, 3) of a box; corner i takes +h along x, y, z where bits 0, 1, 2 of i are set."""
    for i in range(8):
        lx = hx if i & 1 else -hx
        ly = hy if i & 2 else -hy
        lz = hz if i & 4 else -hz
        corners[i, 0] = cx_ + c * lx + s * lz
        corners[i, 1] = cy_ + ly
        corners[i, 2] = cz_ - s * lx + c * lz


@fast
def ray_box(ox, oy, oz, dx, dy, dz, boxes, i):
    """Entry depth and face (axis * 2 + (1 if the normal is +axis)) of a ray and box i, inf if missed."""
    c, s = boxes[i, 3], boxes[i, 4]
    rx, ry, rz = ox - boxes[i, 0], oy - boxes[i, 1], oz - boxes[i, 2]
    lo = (c * rx - s * rz, ry, s * rx + c * rz)
    ld = (c * dx - s * dz, dy, s * dx + c * dz)
    half = (boxes[i, 5], boxes[i, 6], boxes[i, 7])
    t_near, t_far, face = -np.inf, np.inf, -1
    for k in range(3):
        if abs(ld[k]) < 1e-12:
            if abs(lo[k]) > half[k]:
                return np.inf, -1
            continue
        t0 = (-half[k] - lo[k]) / ld[k]
        t1 = (half[k] - lo[k]) / ld[k]
        f = 2 * k
        if t0 > t1:
            t0, t1 = t1, t0
            f = 2 * k + 1
        if t0 > t_near:
            t_near, face = t0, f
        t_far = min(t_far, t1)
    if t_near <= NEAR or t_near > t_far:
        return np.inf, -1
    return t_near, face


@fast
def ray_cylinder(ox, oy, oz, dx, dy, dz, cylinders, i):
    """Depth of a ray's entry into the side of vertical cylinder i, inf if missed."""
    px, pz = ox - cylinders[i, 0], oz - cylinders[i, 1]
    a = dx * dx + dz * dz
    b = 2.0 * (px * dx + pz * dz)
    cc = px * px + pz * pz - cylinders[i, 2] ** 2
    disc = b * b - 4.0 * a * cc
    if a < 1e-12 or disc < 0.0:
        return np.inf
    t = (-b - math.sqrt(disc)) / (2.0 * a)
    if t <= NEAR:
        return np.inf
    y = oy + t * dy
    if y < cylinders[i, 3] or y > cylinders[i, 4]:
        return np.inf
    return t


@fast
def ray_sphere(ox, oy, oz, dx, dy, dz, spheres, i):
    """Ray parameter of the entry into sphere i, inf if missed."""
    px, py, pz = ox - spheres[i, 0], oy - spheres[i, 1], oz - spheres[i, 2]
    a = dx * dx + dy * dy + dz * dz
    b = 2.0 * (px * dx + py * dy + pz * dz)
    cc = px * px + py * py + pz * pz - spheres[i, 3] ** 2
    disc = b * b - 4.0 * a * cc
    if disc < 0.0:
        return np.inf
    t = (-b - math.sqrt(disc)) / (2.0 * a)
    return t if t > NEAR else np.inf


@fast
def object_corners(corners, i, boxes, cylinders, spheres):
    """Fill corners (8, 3) of object i's bounding box (boxes first, then cylinders, then spheres)."""
    nb, nc = boxes.shape[0], cylinders.shape[0]
    if i < nb:
        box_corners(corners, boxes[i, 0], boxes[i, 1], boxes[i, 2], boxes[i, 3], boxes[i, 4], boxes[i, 5],
                    boxes[i, 6], boxes[i, 7])
    elif i < nb + nc:
        k = i - nb
        r, top, bottom = cylinders[k, 2], cylinders[k, 3], cylinders[k, 4]
        box_corners(corners, cylinders[k, 0], 0.5 * (top + bottom), cylinders[k, 1], 1.0, 0.0, r,
                    0.5 * (bottom - top), r)
    else:
        k = i - nb - nc
        r = spheres[k, 3]
        box_corners(corners, spheres[k, 0], spheres[k, 1], spheres[k, 2], 1.0, 0.0, r, r, r)


@fast
def hit(i, ox, oy, oz, dx, dy, dz, boxes, cylinders, spheres):
    """(depth, face) of the ray's hit with object i, (inf, -1) if missed."""
    nb, nc = boxes.shape[0], cylinders.shape[0]
    if i < nb:
        return ray_box(ox, oy, oz, dx, dy, dz, boxes, i)
    if i < nb + nc:
        return ray_cylinder(ox, oy, oz, dx, dy, dz, cylinders, i - nb), 0
    return ray_sphere(ox, oy, oz, dx, dy, dz, spheres, i - nb - nc), 0
