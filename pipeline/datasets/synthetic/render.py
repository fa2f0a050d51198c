"""Numba ray caster for the synthetic world: exact z-depth per pixel centre, anti-aliased radiance.

Per frame, a geometry pass casts one ray per pixel centre against the road plane, then rasterises
each box, cylinder and sphere over its projected screen rectangle (near-plane clipped), keeping the
nearest hit: that depth is the ground truth, so the GT flow from depth + poses is the pinhole
projection of every pixel centre. Pixels on a silhouette (a neighbour sees another surface) are
supersampled ss x ss; the shading pass looks up mip-mapped textures with an anisotropic footprint (up
to MAX_ANISO taps), applies a static sun with cast shadows (shadows.py), ambient light and haze, and
averages the subsamples of edge pixels (textures are prefiltered, so interior pixels need one
sample). The result is linear radiance; the camera (sensor.py) makes the 8-bit image.

Rays are `d = R @ ((u - cx) / fx, (v - cy) / fy, 1)`: the ray parameter of a hit is its z-depth.
Pixel centres are at integer coordinates (OpenCV's convention); subsample (a, b) of an ss-times
finer grid is at native coordinates ((a + 0.5) / ss - 0.5, (b + 0.5) / ss - 0.5).
"""

from __future__ import annotations

import math

import numpy as np

from pipeline.datasets.synthetic import textures as tx
from pipeline.datasets.synthetic.primitives import NEAR, fast, hit, object_corners
from pipeline.datasets.synthetic.scene import GRID_CELL, GRID_REACH, Scene
from pipeline.datasets.synthetic.sensor import capture, metered_gain
from pipeline.datasets.synthetic.shadows import SunShadow, sun_shadow, sunlit

SKY, GROUND = -2, -1
FAR_GROUND = 1000.0  # m, the road plane beyond this is drawn as sky (depth inf)
MAX_ANISO = 2
PAINT = 0.82  # albedo of lane markings
PLAZA_D = GRID_REACH - 2.0  # |d| beyond which the ground is plaza instead of sidewalk


@fast
def _ray(R, fx, fy, cx, cy, u, v):
    xc = (u - cx) / fx
    yc = (v - cy) / fy
    return (R[0, 0] * xc + R[0, 1] * yc + R[0, 2],
            R[1, 0] * xc + R[1, 1] * yc + R[1, 2],
            R[2, 0] * xc + R[2, 1] * yc + R[2, 2])


@fast
def _screen_rect(corners, cam, R, o, fx, fy, cx, cy, width, height):
    """Pixel rectangle (x0, x1, y0, y1) covering 8 box corners (8, 3), clipped at z = NEAR; x1 < x0 if none.

    cam: (8, 3) scratch for the corners in camera coordinates.
    """
    for i in range(8):
        rx, ry, rz = corners[i, 0] - o[0], corners[i, 1] - o[1], corners[i, 2] - o[2]
        for k in range(3):
            cam[i, k] = R[0, k] * rx + R[1, k] * ry + R[2, k] * rz
    umin, umax, vmin, vmax = np.inf, -np.inf, np.inf, -np.inf
    count = 0
    for i in range(8):
        for bit in (0, 1, 2, 3):
            # bit 3 stands for the corner itself; bits 0..2 for the edge to the neighbour along that axis.
            if bit == 3:
                if cam[i, 2] < NEAR:
                    continue
                x, y, z = cam[i, 0], cam[i, 1], cam[i, 2]
            else:
                j = i | (1 << bit)
                if j == i:
                    continue
                zi, zj = cam[i, 2], cam[j, 2]
                if (zi < NEAR) == (zj < NEAR):
                    continue
                w = (NEAR - zi) / (zj - zi)
                x = cam[i, 0] + w * (cam[j, 0] - cam[i, 0])
                y = cam[i, 1] + w * (cam[j, 1] - cam[i, 1])
                z = NEAR
            u = fx * x / z + cx
            v = fy * y / z + cy
            umin, umax, vmin, vmax = min(umin, u), max(umax, u), min(vmin, v), max(vmax, v)
            count += 1
    if count == 0:
        return 0, -1, 0, -1
    x0 = max(int(math.floor(umin)) - 1, 0)
    x1 = min(int(math.ceil(umax)) + 1, width - 1)
    y0 = max(int(math.floor(vmin)) - 1, 0)
    y1 = min(int(math.ceil(vmax)) + 1, height - 1)
    return x0, x1, y0, y1


@fast
def _ground_hit(o, dx, dy, dz, ground_y):
    """(depth, id) of the ray against the road plane: GROUND within FAR_GROUND, else (inf, SKY)."""
    if dy > 1e-12:
        t = (ground_y - o[1]) / dy
        if t * math.sqrt(dx * dx + dy * dy + dz * dz) < FAR_GROUND:
            return t, GROUND
    return np.inf, SKY


@fast
def trace(R, o, fx, fy, cx, cy, width, height, boxes, cylinders, spheres, ground_y, t_buf, id_buf, face_buf, rects,
          scratch):
    """Geometry pass through the pixel centres: nearest hit depth, object id and box face per pixel.

    id: SKY, GROUND, box index, or len(boxes) + cylinder index. t_buf (height, width) is the z-depth.
    rects (objects, 4) receives each object's pixel rectangle x0, x1, y0, y1 (empty when x1 < x0).
    scratch: (2, 8, 3) float64 work space.
    """
    for b in range(height):
        for a in range(width):
            dx, dy, dz = _ray(R, fx, fy, cx, cy, float(a), float(b))
            t_buf[b, a], id_buf[b, a] = _ground_hit(o, dx, dy, dz, ground_y)
            face_buf[b, a] = 0
    for i in range(rects.shape[0]):
        object_corners(scratch[0], i, boxes, cylinders, spheres)
        x0, x1, y0, y1 = _screen_rect(scratch[0], scratch[1], R, o, fx, fy, cx, cy, width, height)
        rects[i, 0], rects[i, 1], rects[i, 2], rects[i, 3] = x0, x1, y0, y1
        for b in range(y0, y1 + 1):
            for a in range(x0, x1 + 1):
                dx, dy, dz = _ray(R, fx, fy, cx, cy, float(a), float(b))
                t, face = hit(i, o[0], o[1], o[2], dx, dy, dz, boxes, cylinders, spheres)
                if t < t_buf[b, a]:
                    t_buf[b, a], id_buf[b, a], face_buf[b, a] = t, i, face


@fast
def trace_edges(R, o, fx, fy, cx, cy, ss, width, height, boxes, cylinders, spheres, ground_y, id_px, face_px, rects,
                edge, t_sub, id_sub, face_sub, candidates):
    """Supersample the pixels on a silhouette: those whose 8-neighbourhood sees another surface.

    Marks them in `edge` (height, width) and fills their ss x ss subsamples of t_sub, id_sub,
    face_sub (height * ss, width * ss); other subsamples are left untouched. candidates: (objects,)
    int64 work space.
    """
    visible = 0  # objects seen at all, compacted at the end of `candidates`
    for k in range(rects.shape[0]):
        if rects[k, 1] >= rects[k, 0]:
            candidates[rects.shape[0] - 1 - visible] = k
            visible += 1
    for j in range(height):
        for i in range(width):
            ident, face, differs = id_px[j, i], face_px[j, i], False
            for nj in range(max(j - 1, 0), min(j + 2, height)):
                for ni in range(max(i - 1, 0), min(i + 2, width)):
                    if id_px[nj, ni] != ident or face_px[nj, ni] != face:
                        differs = True
            edge[j, i] = differs
            if not differs:
                continue
            count = 0
            for slot in range(rects.shape[0] - visible, rects.shape[0]):
                k = candidates[slot]
                if rects[k, 0] <= i <= rects[k, 1] and rects[k, 2] <= j <= rects[k, 3]:
                    candidates[count] = k
                    count += 1
            for b in range(j * ss, (j + 1) * ss):
                v = (b + 0.5) / ss - 0.5
                for a in range(i * ss, (i + 1) * ss):
                    dx, dy, dz = _ray(R, fx, fy, cx, cy, (a + 0.5) / ss - 0.5, v)
                    t_best, id_best = _ground_hit(o, dx, dy, dz, ground_y)
                    face_best = 0
                    for c in range(count):
                        t, f = hit(candidates[c], o[0], o[1], o[2], dx, dy, dz, boxes, cylinders, spheres)
                        if t < t_best:
                            t_best, id_best, face_best = t, candidates[c], f
                    t_sub[b, a], id_sub[b, a], face_sub[b, a] = t_best, id_best, face_best


@fast
def _bilinear(data, base, size, x, y):
    """Wrapped bilinear lookup in one mip level; (x, y) in that level's texels. Returns (r, g, b)."""
    xs, ys = x - 0.5, y - 0.5
    fx, fy = math.floor(xs), math.floor(ys)
    wx, wy = xs - fx, ys - fy
    m = size - 1
    x0, y0 = int(fx) & m, int(fy) & m
    x1, y1 = (x0 + 1) & m, (y0 + 1) & m
    i00, i01 = base + (y0 * size + x0) * 3, base + (y0 * size + x1) * 3
    i10, i11 = base + (y1 * size + x0) * 3, base + (y1 * size + x1) * 3
    w00, w01, w10, w11 = (1 - wx) * (1 - wy), wx * (1 - wy), (1 - wx) * wy, wx * wy
    return (data[i00] * w00 + data[i01] * w01 + data[i10] * w10 + data[i11] * w11,
            data[i00 + 1] * w00 + data[i01 + 1] * w01 + data[i10 + 1] * w10 + data[i11 + 1] * w11,
            data[i00 + 2] * w00 + data[i01 + 2] * w01 + data[i10 + 2] * w10 + data[i11 + 2] * w11)


@fast
def _trilinear(data, offsets, material, level, x, y):
    """Mip-mapped lookup at fractional `level`; (x, y) in level-0 texels."""
    level = min(max(level, 0.0), offsets.shape[1] - 1.0)
    l0 = int(level)
    frac = level - l0
    size0 = tx.TILE >> l0
    r, g, b = _bilinear(data, offsets[material, l0], size0, x / (1 << l0), y / (1 << l0))
    if frac > 1e-6 and l0 + 1 < offsets.shape[1]:
        r1, g1, b1 = _bilinear(data, offsets[material, l0 + 1], size0 >> 1, x / (2 << l0), y / (2 << l0))
        r, g, b = r + frac * (r1 - r), g + frac * (g1 - g), b + frac * (b1 - b)
    return r, g, b


@fast
def _sample(data, offsets, material, x, y, ax, ay, minor, major):
    """Anisotropic lookup: footprint `minor` x `major` texels, major axis along unit (ax, ay)."""
    n = 1
    if major > 1.5 * minor:
        n = min(int(math.ceil(major / minor)), MAX_ANISO)
    width = max(minor, major / n)
    level = math.log2(max(width, 1.0))
    r, g, b = 0.0, 0.0, 0.0
    for k in range(n):
        step = ((k + 0.5) / n - 0.5) * major
        tr, tg, tb = _trilinear(data, offsets, material, level, x + step * ax, y + step * ay)
        r, g, b = r + tr, g + tg, b + tb
    return r / n, g / n, b / n


@fast
def _interval(x, width, lo, hi):
    """Fraction of the box [x - width/2, x + width/2] inside [lo, hi]."""
    h = 0.5 * max(width, 1e-6)
    return max(min(x + h, hi) - max(x - h, lo), 0.0) / (2 * h)


@fast
def _dashes(s, width, dash, gap, phase):
    """Fraction of [s - width/2, s + width/2] on dashes of length `dash` repeating every dash + gap."""
    if dash <= 0.0:
        return 1.0
    h = 0.5 * max(width, 1e-6)
    return (_dash_length(s + h + phase, dash, gap) - _dash_length(s - h + phase, dash, gap)) / (2 * h)


@fast
def _dash_length(x, dash, gap):
    """Total dash length in [0, x] of a pattern starting with a dash at 0 (negative below 0)."""
    period = dash + gap
    cycles = math.floor(x / period)
    return cycles * dash + min(x - cycles * period, dash)


@fast
def _segment_dist2(x, z, path, i):
    """Squared distance of (x, z) to path segment i -> i + 1 and the projection's fraction along it."""
    ax, az = path[i, 0], path[i, 1]
    ex, ez = path[i + 1, 0] - ax, path[i + 1, 1] - az
    w = min(max(((x - ax) * ex + (z - az) * ez) / (ex * ex + ez * ez), 0.0), 1.0)
    return (x - ax - w * ex) ** 2 + (z - az - w * ez) ** 2, w


@fast
def _road_coords(x, z, path, arclength, grid, grid_origin):
    """(s, d, tangent x, tangent z, found): arclength and signed lateral offset of ground point (x, z).

    Starts at the grid's nearest sample and walks along the path while the distance decreases.
    """
    gx = int(math.floor((x - grid_origin[0]) / GRID_CELL))
    gz = int(math.floor((z - grid_origin[1]) / GRID_CELL))
    if gx < 0 or gz < 0 or gz >= grid.shape[0] or gx >= grid.shape[1] or grid[gz, gx] < 0:
        return 0.0, 0.0, 0.0, 1.0, False
    i = min(grid[gz, gx], path.shape[0] - 2)
    best, w = _segment_dist2(x, z, path, i)
    for step in (-1, 1):
        while 0 <= i + step <= path.shape[0] - 2:
            d2, w2 = _segment_dist2(x, z, path, i + step)
            if d2 >= best:
                break
            i, best, w = i + step, d2, w2
    ex, ez = path[i + 1, 0] - path[i, 0], path[i + 1, 1] - path[i, 1]
    length = math.sqrt(ex * ex + ez * ez)
    qx, qz = path[i, 0] + w * ex, path[i, 1] + w * ez
    d = ((x - qx) * ez - (z - qz) * ex) / length
    return arclength[i] + w * length, d, ex / length, ez / length, True


@fast
def _mix(col, weight, material, data, offsets, u, v, hx, hz, minor_t, major_t):
    """col + weight * texture(material): skips the lookup when the weight is zero."""
    if weight <= 0.0:
        return col
    r, g, b = _sample(data, offsets, material, u, v, hx, hz, minor_t, major_t)
    return col[0] + weight * r, col[1] + weight * g, col[2] + weight * b


@fast
def _ground(data, offsets, x, z, hx, hz, minor, major, road, markings, path, arclength, grid, grid_origin):
    """Albedo of the road plane at (x, z); (hx, hz) unit horizontal ray direction, footprints in metres."""
    minor_t, major_t = minor / tx.TEXEL, major / tx.TEXEL
    u, v = x / tx.TEXEL, z / tx.TEXEL
    s, d, tx_, tz_, found = _road_coords(x, z, path, arclength, grid, grid_origin)
    if not found:
        return _sample(data, offsets, tx.PLAZA, u, v, hx, hz, minor_t, major_t)
    # Footprint extents along the lateral (right = (tz, -tx)) and longitudinal axes.
    along_r = hx * tz_ - hz * tx_
    along_t = hx * tx_ + hz * tz_
    ext_d = math.sqrt((major * along_r) ** 2 + (minor * along_t) ** 2)
    ext_s = math.sqrt((major * along_t) ** 2 + (minor * along_r) ** 2)
    d_left, d_right, curb = road[0], road[1], road[2]
    road_w = _interval(d, ext_d, d_left, d_right)
    curb_w = _interval(d, ext_d, d_right, d_right + curb) + _interval(d, ext_d, d_left - curb, d_left)
    plaza_w = _interval(abs(d), ext_d, PLAZA_D, np.inf)
    side_w = max(1.0 - road_w - curb_w - plaza_w, 0.0)
    col = (0.0, 0.0, 0.0)
    col = _mix(col, plaza_w, tx.PLAZA, data, offsets, u, v, hx, hz, minor_t, major_t)
    col = _mix(col, road_w, tx.ASPHALT, data, offsets, u, v, hx, hz, minor_t, major_t)
    col = _mix(col, curb_w, tx.CURB, data, offsets, u, v, hx, hz, minor_t, major_t)
    col = _mix(col, side_w, tx.SIDEWALK, data, offsets, u, v, hx, hz, minor_t, major_t)
    r, g, b = col
    for k in range(markings.shape[0]):
        cov = _interval(d, ext_d, markings[k, 0] - markings[k, 1], markings[k, 0] + markings[k, 1])
        if cov > 0:
            cov *= _dashes(s, ext_s, markings[k, 2], markings[k, 3], markings[k, 4])
            r, g, b = r + cov * (PAINT - r), g + cov * (PAINT - g), b + cov * (PAINT - b)
    return r, g, b


@fast
def _sky(dx, dy, dz, light):
    """Sky colour by direction (at infinity): a smooth horizon-to-zenith gradient, as a bright KITTI sky."""
    g = math.sqrt(max(-dy / math.sqrt(dx * dx + dy * dy + dz * dz), 0.0))
    return (light[5] + g * (light[8] - light[5]), light[6] + g * (light[9] - light[6]),
            light[7] + g * (light[10] - light[7]))


@fast
def _shade_ray(R, o, fx, fy, cx, cy, u, v, t, ident, face, pixel, boxes, cylinders, spheres, road, markings,
               path, arclength, grid, grid_origin, light, data, offsets, sun, shadow):
    """Colour (r, g, b) of the ray through native pixel coordinates (u, v) with hit (t, ident, face).

    pixel: the ray's angular footprint (radians), which sets the texture prefilter; sun, shadow: the
    shadow map's frame and texels (shadows.py).
    """
    dx, dy, dz = _ray(R, fx, fy, cx, cy, u, v)
    if ident == SKY:
        return _sky(dx, dy, dz, light)
    nb = boxes.shape[0]
    ground_y = road[3]
    norm = math.sqrt(dx * dx + dy * dy + dz * dz)
    dist = t * norm
    px, py, pz = o[0] + t * dx, o[1] + t * dy, o[2] + t * dz
    minor = dist * pixel
    minor_t = minor / tx.TEXEL
    if ident == GROUND:
        hn = max(math.sqrt(dx * dx + dz * dz), 1e-12)
        cos_t = abs(dy) / norm
        r, g, b = _ground(data, offsets, px, pz, dx / hn, dz / hn, minor, minor / max(cos_t, 0.01),
                          road, markings, path, arclength, grid, grid_origin)
        nx, ny, nz = 0.0, -1.0, 0.0
    elif ident < nb:
        bx = boxes[ident]
        c, s = bx[3], bx[4]
        rx, rz = px - bx[0], pz - bx[2]
        lx, lz = c * rx - s * rz, s * rx + c * rz
        ldx, ldz = c * dx - s * dz, s * dx + c * dz
        axis, sign = face // 2, 1.0 if face % 2 else -1.0
        height_above = ground_y - py
        if axis == 0:
            uu, vv, du, dv, dn = lz, height_above, ldz, -dy, ldx
        elif axis == 2:
            uu, vv, du, dv, dn = lx, height_above, ldx, -dy, ldz
        else:
            uu, vv, du, dv, dn = lx, lz, ldx, ldz, dy
        cos_t = abs(dn) / norm
        dl = max(math.sqrt(du * du + dv * dv), 1e-12)
        r, g, b = _sample(data, offsets, int(bx[8]), (uu + bx[12]) / tx.TEXEL, -(vv + bx[13]) / tx.TEXEL,
                          du / dl, -dv / dl, minor_t, minor_t / max(cos_t, 0.02))
        r, g, b = r * bx[9], g * bx[10], b * bx[11]
        lnx = sign if axis == 0 else 0.0
        lnz = sign if axis == 2 else 0.0
        nx, ny, nz = c * lnx + s * lnz, sign if axis == 1 else 0.0, -s * lnx + c * lnz
    elif ident < nb + cylinders.shape[0]:
        cyl = cylinders[ident - nb]
        radius = cyl[2]
        nx, ny, nz = (px - cyl[0]) / radius, 0.0, (pz - cyl[1]) / radius
        cos_t = abs(dx * nx + dz * nz) / norm
        r, g, b = _sample(data, offsets, int(cyl[5]), math.atan2(nz, nx) * radius / tx.TEXEL,
                          -(ground_y - py) / tx.TEXEL, 1.0, 0.0, minor_t, minor_t / max(cos_t, 0.02))
        r, g, b = r * cyl[6], g * cyl[7], b * cyl[8]
    else:
        sph = spheres[ident - nb - cylinders.shape[0]]
        radius = sph[3]
        nx, ny, nz = (px - sph[0]) / radius, (py - sph[1]) / radius, (pz - sph[2]) / radius
        cos_t = abs(dx * nx + dy * ny + dz * nz) / norm
        horizontal = math.sqrt(nx * nx + nz * nz)
        r, g, b = _sample(data, offsets, int(sph[4]), math.atan2(nz, nx) * radius / tx.TEXEL,
                          math.atan2(ny, horizontal) * radius / tx.TEXEL, 1.0, 0.0, minor_t, minor_t / max(cos_t, 0.02))
        r, g, b = r * sph[5], g * sph[6], b * sph[7]
    facing = nx * light[0] + ny * light[1] + nz * light[2]
    lit = light[3]
    if facing > 0.0:
        lit += light[4] * facing * sunlit(sun, shadow, px, py, pz)
    fog = math.exp(-dist / light[11])
    return (r * lit * fog + light[5] * (1 - fog), g * lit * fog + light[6] * (1 - fog),
            b * lit * fog + light[7] * (1 - fog))


@fast
def shade(R, o, fx, fy, cx, cy, ss, width, height, t_px, id_px, face_px, edge, t_sub, id_sub, face_sub, boxes,
          cylinders, spheres, road, markings, path, arclength, grid, grid_origin, light, data, offsets, sun, shadow,
          out):
    """Shading pass into (height, width, 3) float64 `out`, multisample style.

    A pixel inside one surface is shaded once at its centre, prefiltered over the whole pixel; an
    edge pixel (see trace_edges) is the mean of its ss x ss subsamples.
    """
    for j in range(height):
        for i in range(width):
            ident, face = id_px[j, i], face_px[j, i]
            if not edge[j, i]:
                r, g, bl = _shade_ray(R, o, fx, fy, cx, cy, float(i), float(j), t_px[j, i], ident, face,
                                      1.0 / fx, boxes, cylinders, spheres, road, markings, path, arclength, grid,
                                      grid_origin, light, data, offsets, sun, shadow)
            else:
                r, g, bl = 0.0, 0.0, 0.0
                for b in range(j * ss, (j + 1) * ss):
                    for a in range(i * ss, (i + 1) * ss):
                        sr, sg, sb = _shade_ray(R, o, fx, fy, cx, cy, (a + 0.5) / ss - 0.5, (b + 0.5) / ss - 0.5,
                                                t_sub[b, a], id_sub[b, a], face_sub[b, a], 1.0 / (fx * ss),
                                                boxes, cylinders, spheres, road, markings, path, arclength, grid,
                                                grid_origin, light, data, offsets, sun, shadow)
                        r, g, bl = r + sr, g + sg, bl + sb
                n = ss * ss
                r, g, bl = r / n, g / n, bl / n
            out[j, i, 0], out[j, i, 1], out[j, i, 2] = r, g, bl


def camera_matrix(width: int, height: int) -> np.ndarray:
    """KITTI-like intrinsics (3, 3): f = 0.58 x width, principal point at the image centre."""
    f = 0.58 * width
    return np.array([[f, 0.0, (width - 1) / 2.0], [0.0, f, (height - 1) / 2.0], [0.0, 0.0, 1.0]])


def render_linear(scene: Scene, pose: np.ndarray, K: np.ndarray, width: int, height: int, supersample: int = 2,
                  shadow: SunShadow | None = None) -> tuple[np.ndarray, np.ndarray, SunShadow]:
    """Render one view: (radiance (height, width, 3) float64, depth (height, width) float32 z in m, inf = sky,
    the shadow map used).

    pose: (4, 4) camera-to-world; K: (3, 3) intrinsics at (width, height). `shadow`: the previous frame's
    map, used again while it serves this camera (shadows.py). The camera (sensor.py) turns the radiance
    into an image.
    """
    R = np.ascontiguousarray(pose[:3, :3], dtype=np.float64)
    o = np.ascontiguousarray(pose[:3, 3], dtype=np.float64)
    fx, fy, cx, cy = float(K[0, 0]), float(K[1, 1]), float(K[0, 2]), float(K[1, 2])
    ss = int(supersample)
    camera = (R, o, fx, fy, cx, cy)
    objects = (scene.boxes, scene.cylinders, scene.spheres, scene.road[3])
    centre = (np.empty((height, width)), np.empty((height, width), np.int32), np.empty((height, width), np.int8))
    rects = np.empty((len(scene.boxes) + len(scene.cylinders) + len(scene.spheres), 4), np.int64)
    trace(*camera, width, height, *objects, *centre, rects, np.empty((2, 8, 3)))
    edge = np.empty((height, width), np.bool_)
    sub = (np.empty((height * ss, width * ss)), np.empty((height * ss, width * ss), np.int32),
           np.empty((height * ss, width * ss), np.int8))
    trace_edges(*camera, ss, width, height, *objects, centre[1], centre[2], rects, edge, *sub,
                np.empty(len(rects), np.int64))
    if shadow is None or not shadow.serves(o, R[:, 2]):
        shadow = sun_shadow(scene.light[:3], o, R[:, 2], scene.boxes, scene.cylinders, scene.spheres)
    linear = np.empty((height, width, 3))
    shade(*camera, ss, width, height, *centre, edge, *sub, scene.boxes, scene.cylinders, scene.spheres, scene.road,
          scene.markings,
          scene.path, scene.arclength, scene.grid, scene.grid_origin, scene.light, scene.atlas.data,
          scene.atlas.offsets, shadow.frame, shadow.texels, linear)
    return linear, centre[0].astype(np.float32), shadow


def render_frame(scene: Scene, pose: np.ndarray, K: np.ndarray, width: int, height: int, supersample: int = 2,
                 grey: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """One noiseless still, exposed by its own metering: (image (height, width, 3) RGB or (height, width)
    grey uint8, depth as render_linear). A drive's frames come from render_sequence (auto-exposure, noise)."""
    linear, depth, _ = render_linear(scene, pose, K, width, height, supersample)
    return capture(linear, scene.sensor, metered_gain(linear, scene.sensor), grey, None), depth
