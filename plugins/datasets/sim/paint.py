"""Procedural colours of the simulated world (numba kernels).

Every colour is a deterministic function of the world point (and of the object it belongs to), so
both cameras of the stereo pair see the same texture, and the true top-down ground texture is the
same function sampled on a grid. Detail finer than the footprint of a pixel (or of a grid cell) is
faded out (a cheap mip-map), so distant surfaces do not alias differently in the two views.

Noise is value noise on an integer lattice hashed with a 64-bit mixer; no random generator state.
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange

from pfslam.plugins.datasets.sim.world import (
    BRICK,
    CURTAIN,
    GRASS,
    GROUND,
    LANE_WIDTH,
    P_BAY_W,
    P_FLOOR_H,
    P_GF_H,
    P_HEIGHT,
    P_PATTERN,
    P_SEED,
    P_WIN_HF,
    P_WIN_WF,
    PANELS,
    PARKING,
    PLAZA,
    POLE,
    TREE,
    ROAD_HALF,
    ROOF,
    SIDEWALK,
    VEHICLE,
    WALL_X,
    WALL_Y,
)

# sun direction (unit), ambient and diffuse weights; the ground is lit with factor exactly 1
SUN = np.array([0.40, 0.25, 0.8818163074019441])
AMBIENT, DIFFUSE = 0.62, 0.38
_GROUND_LIGHT = AMBIENT + DIFFUSE * SUN[2]
_SX, _SY, _SZ = float(SUN[0]), float(SUN[1]), float(SUN[2])


@njit(cache=True)
def _hash(ix, iy, seed):
    h = np.uint64(ix) * np.uint64(0x9E3779B97F4A7C15)
    h ^= np.uint64(iy) * np.uint64(0xC2B2AE3D27D4EB4F)
    h ^= np.uint64(seed) * np.uint64(0x165667B19E3779F9)
    h ^= h >> np.uint64(29)
    h *= np.uint64(0xBF58476D1CE4E5B9)
    h ^= h >> np.uint64(32)
    h *= np.uint64(0x94D049BB133111EB)
    h ^= h >> np.uint64(29)
    return np.float64(h >> np.uint64(11)) * (1.0 / 9007199254740992.0)


@njit(cache=True)
def _vnoise(x, y, seed):
    fx = np.floor(x)
    fy = np.floor(y)
    ix = np.int64(fx)
    iy = np.int64(fy)
    tx = x - fx
    ty = y - fy
    sx = tx * tx * (3.0 - 2.0 * tx)
    sy = ty * ty * (3.0 - 2.0 * ty)
    a = _hash(ix, iy, seed)
    b = _hash(ix + 1, iy, seed)
    c = _hash(ix, iy + 1, seed)
    d = _hash(ix + 1, iy + 1, seed)
    return a + (b - a) * sx + (c - a) * sy + (a - b - c + d) * sx * sy


@njit(cache=True)
def _fade(wavelength, fp):
    w = wavelength / (2.0 * fp) - 1.0
    if w <= 0.0:
        return 0.0
    if w >= 1.0:
        return 1.0
    return w


@njit(cache=True)
def _oct(x, y, wl, seed, fp):
    """One octave of noise in [-1, 1] with wavelength ``wl``, faded below the footprint."""
    f = _fade(wl, fp)
    if f == 0.0:
        return 0.0
    return f * (2.0 * _vnoise(x / wl, y / wl, seed) - 1.0)


@njit(cache=True)
def _frac(v):
    return v - np.floor(v)


@njit(cache=True)
def _line(d, half, fp):
    """Coverage in [0, 1] of a line of half width ``half`` at distance ``d`` (anti-aliased)."""
    e = max(fp, 1e-4)
    c = (half - abs(d)) / e + 0.5
    if c <= 0.0:
        return 0.0
    if c >= 1.0:
        return 1.0
    return c


@njit(cache=True)
def _nearest(lines, v):
    """Signed offset of ``v`` from the nearest value in sorted ``lines`` and its index."""
    i = np.searchsorted(lines, v)
    best = 1e18
    bi = 0
    for k in (i - 1, i):
        if 0 <= k < lines.shape[0]:
            d = v - lines[k]
            if abs(d) < abs(best):
                best = d
                bi = k
    return best, bi


# --------------------------------------------------------------------------- ground


@njit(cache=True)
def _asphalt(x, y, fp, seed):
    m = (1.0 + 0.10 * _oct(x, y, 6.0, seed, fp) + 0.07 * _oct(x, y, 1.5, seed + 1, fp)
         + 0.09 * _oct(x, y, 0.35, seed + 2, fp) + 0.13 * _oct(x, y, 0.08, seed + 3, fp)
         + 0.12 * _oct(x, y, 0.025, seed + 4, fp))
    p = _vnoise(x / 11.0, y / 11.0, seed + 5)
    if p > 0.8:
        m *= 0.82  # repair patches
    g = 0.29 * m
    return g, g, g * 1.03


@njit(cache=True)
def _tiles(x, y, size, joint, fp, seed, r, g, b, spread):
    tx = np.floor(x / size)
    ty = np.floor(y / size)
    h = _hash(np.int64(tx), np.int64(ty), seed)
    t = (1.0 - spread / 2) + spread * h
    fx = x / size - tx
    fy = y / size - ty
    dj = min(min(fx, 1.0 - fx), min(fy, 1.0 - fy)) * size
    jc = _line(dj, joint, fp)  # coverage of the joint
    n = 1.0 + 0.08 * _oct(x, y, 0.05, seed + 1, fp) + 0.05 * _oct(x, y, 0.2, seed + 2, fp)
    k = t * n * (1.0 - 0.4 * jc)
    return r * k, g * k, b * k


@njit(cache=True)
def ground_rgb(x, y, fp, xs, ys, block_mat, seed):
    """Colour (0..1 RGB) of the ground at (x, y) seen with footprint ``fp`` (m)."""
    dx, ix = _nearest(xs, x)
    dy, iy = _nearest(ys, y)
    on_v = abs(dx) < ROAD_HALF
    on_h = abs(dy) < ROAD_HALF
    if on_v or on_h:
        r, g, b = _asphalt(x, y, fp, seed)
        seg = _hash(ix, iy, seed + 99)
        r *= 0.94 + 0.12 * seg
        g *= 0.94 + 0.12 * seg
        b *= 0.94 + 0.12 * seg
        if on_v and on_h:
            return r, g, b
        if on_v:  # north-south road: across c = dx, along e = dy
            c, e, vertical = dx, dy, True
        else:
            c, e, vertical = dy, dx, False
        ae = abs(e)
        ac = abs(c)
        white = 0.0
        yellow = 0.0
        if ae < ROAD_HALF + 0.8:
            pass
        elif ae < ROAD_HALF + 3.8:  # zebra crossing
            if ac < ROAD_HALF - 0.4:
                s = _frac((c + 0.25) / 1.0)  # stripes of 0.5 m every 1 m
                white = _line(min(s, 1.0 - s), 0.25, fp)
        elif ae < ROAD_HALF + 4.4:  # stop line of the approaching lanes
            approaching = (c * e < 0.0) if vertical else (c * e > 0.0)
            if approaching and 0.25 < ac < ROAD_HALF - 0.2:
                white = _line(ae - (ROAD_HALF + 4.1), 0.2, fp)
            yellow = max(_line(ac - 0.16, 0.075, fp), 0.0)
        else:
            yellow = _line(ac - 0.16, 0.075, fp)
            dash = _frac(e / 10.0) < 0.35
            if dash:
                white = _line(ac - LANE_WIDTH, 0.075, fp)
            white = max(white, _line(ac - (ROAD_HALF - 0.3), 0.075, fp))
        if white > 0.0:
            w = 0.86 * (1.0 + 0.05 * _oct(x, y, 0.05, seed + 11, fp))
            r = r + (w - r) * white
            g = g + (w - g) * white
            b = b + (w - b) * white
        if yellow > 0.0:
            r = r + (0.88 - r) * yellow
            g = g + (0.70 - g) * yellow
            b = b + (0.12 - b) * yellow
        return r, g, b
    ad = min(abs(dx), abs(dy))
    if ad < ROAD_HALF + SIDEWALK:
        if ad < ROAD_HALF + 0.2:  # curb stone
            k = 0.68 * (1.0 + 0.06 * _oct(x, y, 0.1, seed + 21, fp))
            return k, k, k * 0.98
        return _tiles(x, y, 0.5, 0.015, fp, seed + 30, 0.60, 0.57, 0.53, 0.3)
    bi = np.searchsorted(xs, x)
    bj = np.searchsorted(ys, y)
    mat = block_mat[bi, bj]
    if mat == GRASS:
        k = (1.0 + 0.2 * _oct(x, y, 2.0, seed + 40, fp) + 0.15 * _oct(x, y, 0.4, seed + 41, fp)
             + 0.2 * _oct(x, y, 0.07, seed + 42, fp) + 0.15 * _oct(x, y, 0.02, seed + 43, fp))
        hue = 0.08 * _oct(x, y, 5.0, seed + 44, fp)
        return 0.24 * k * (1.0 + hue), 0.40 * k, 0.17 * k
    if mat == PLAZA:
        return _tiles(x, y, 1.2, 0.02, fp, seed + 50, 0.74, 0.71, 0.66, 0.16)
    if mat == PARKING:
        r, g, b = _asphalt(x, y, fp, seed + 60)
        r *= 1.25
        g *= 1.25
        b *= 1.25
        s = _frac(x / 2.6)
        d = min(s, 1.0 - s) * 2.6
        row = _frac(y / 12.0) * 12.0
        if 1.0 < row < 5.6 or 6.4 < row < 11.0:
            w = _line(d, 0.06, fp)
            r = r + (0.85 - r) * w
            g = g + (0.85 - g) * w
            b = b + (0.85 - b) * w
        return r, g, b
    k = (1.0 + 0.25 * _oct(x, y, 0.05, seed + 70, fp) + 0.15 * _oct(x, y, 0.3, seed + 71, fp)
         + 0.1 * _oct(x, y, 3.0, seed + 72, fp))
    return 0.52 * k, 0.45 * k, 0.36 * k


@njit(cache=True, parallel=True)
def ground_texture(x0, y0, res, rows, cols, xs, ys, block_mat, seed):
    """(3, rows, cols) uint8 RGB: the mean ground colour of each cell (2x2 samples)."""
    out = np.empty((3, rows, cols), dtype=np.uint8)
    fp = res / 2.0
    for r in prange(rows):
        for c in range(cols):
            acc0 = 0.0
            acc1 = 0.0
            acc2 = 0.0
            for sy in range(2):
                for sx in range(2):
                    x = x0 + (c + 0.25 + 0.5 * sx) * res
                    y = y0 + (r + 0.25 + 0.5 * sy) * res
                    cr, cg, cb = ground_rgb(x, y, fp, xs, ys, block_mat, seed)
                    acc0 += cr
                    acc1 += cg
                    acc2 += cb
            out[0, r, c] = np.uint8(min(max(acc0 * 0.25 * 255.0 + 0.5, 0.0), 255.0))
            out[1, r, c] = np.uint8(min(max(acc1 * 0.25 * 255.0 + 0.5, 0.0), 255.0))
            out[2, r, c] = np.uint8(min(max(acc2 * 0.25 * 255.0 + 0.5, 0.0), 255.0))
    return out


# --------------------------------------------------------------------------- objects


@njit(cache=True)
def _wall_noise(u, z, fp, seed):
    k = (1.0 + 0.06 * _oct(u, z, 4.0, seed, fp) + 0.05 * _oct(u, z, 0.8, seed + 1, fp)
         + 0.07 * _oct(u, z, 0.15, seed + 2, fp) + 0.06 * _oct(u, z, 0.04, seed + 3, fp))
    if z < 1.0:
        k *= 0.85 + 0.15 * z
    return k


@njit(cache=True)
def building_rgb(u, z, fp, rgb, rgb2, par, face):
    seed = np.int64(par[P_SEED]) * 4 + face
    pattern = np.int64(par[P_PATTERN])
    fh = par[P_FLOOR_H]
    bw = par[P_BAY_W]
    wf = par[P_WIN_WF]
    hf = par[P_WIN_HF]
    gf = par[P_GF_H]
    r, g, b = rgb[0], rgb[1], rgb[2]
    k = _wall_noise(u, z, fp, seed)
    if pattern == BRICK:
        bh, bl = 0.075, 0.24
        row = np.floor(z / bh)
        off = 0.5 * bl if (np.int64(row) % 2) == 1 else 0.0
        col = np.floor((u + off) / bl)
        k *= 0.85 + 0.3 * _hash(np.int64(col), np.int64(row), seed + 5)
        fz = z / bh - row
        fu = (u + off) / bl - col
        dj = min(min(fz, 1.0 - fz) * bh, min(fu, 1.0 - fu) * bl)
        m = _line(dj, 0.006, fp)
        r = r + (0.70 - r) * m
        g = g + (0.68 - g) * m
        b = b + (0.64 - b) * m
    elif pattern == PANELS:
        pw = 1.2
        ph = fh * 0.5
        fu = _frac(u / pw)
        fz = _frac(z / ph)
        dj = min(min(fu, 1.0 - fu) * pw, min(fz, 1.0 - fz) * ph)
        k *= 0.95 + 0.1 * _hash(np.int64(np.floor(u / pw)), np.int64(np.floor(z / ph)), seed + 6)
        k *= 1.0 - 0.35 * _line(dj, 0.012, fp)
    if z < gf:  # ground floor: shop fronts with a sign band
        bay2 = 2.0 * bw
        cu = np.floor(u / bay2)
        fu = u / bay2 - cu
        if 0.08 < fu < 0.92:
            if gf - 0.6 < z < gf - 0.15:
                hs = _hash(np.int64(cu), 7, seed + 8)
                sr = 0.2 + 0.75 * _hash(np.int64(cu), 1, seed + 9)
                sg = 0.2 + 0.75 * _hash(np.int64(cu), 2, seed + 9)
                sb = 0.2 + 0.75 * _hash(np.int64(cu), 3, seed + 9)
                if hs < 0.7:
                    return sr, sg, sb
            elif 0.3 < z < gf - 0.75:
                t = 0.7 + 0.6 * _hash(np.int64(cu), 0, seed + 10)
                gl = 1.0 + 0.15 * _oct(u, z, 0.3, seed + 11, fp)
                return rgb2[0] * 1.4 * t * gl, rgb2[1] * 1.4 * t * gl, rgb2[2] * 1.3 * t * gl
        return r * k * 0.9, g * k * 0.9, b * k * 0.9
    zf = (z - gf) / fh
    fl = np.floor(zf)
    fz = zf - fl
    bay = np.floor(u / bw)
    fu = u / bw - bay
    if pattern == CURTAIN:
        du = min(fu, 1.0 - fu) * bw
        mull = max(_line(du, 0.05, fp), 1.0 if fz < 0.12 else 0.0)
        t = 0.8 + 0.4 * _hash(np.int64(bay), np.int64(fl), seed + 12)
        refl = 1.0 + 0.25 * _oct(u, z, 6.0, seed + 13, fp)
        gr, gg, gb = rgb2[0] * t * refl, rgb2[1] * t * refl, rgb2[2] * t * refl
        return (gr + (0.72 - gr) * mull, gg + (0.73 - gg) * mull, gb + (0.75 - gb) * mull)
    if pattern == PANELS:
        in_win = abs(fu - 0.5) < 0.46 and 0.35 < fz < 0.35 + hf
    else:
        in_win = abs(fu - 0.5) < 0.5 * wf and 0.3 < fz < 0.3 + hf
    if in_win:
        # frame: within 6 cm of the window's edge
        du = (0.5 * wf - abs(fu - 0.5)) * bw if pattern != PANELS else (0.46 - abs(fu - 0.5)) * bw
        z0 = 0.3 if pattern != PANELS else 0.35
        dz = min(fz - z0, z0 + hf - fz) * fh
        fr = _line(min(du, dz), 0.06, fp) if min(du, dz) < 0.12 else 0.0
        t = 0.55 + 0.9 * _hash(np.int64(bay), np.int64(fl), seed + 14)
        gr, gg, gb = rgb2[0] * t, rgb2[1] * t, rgb2[2] * t
        return (gr + (0.85 - gr) * fr, gg + (0.85 - gg) * fr, gb + (0.83 - gb) * fr)
    return r * k, g * k, b * k


@njit(cache=True)
def object_rgb(cls, kind, u, z, fp, rgb, rgb2, par, face):
    if cls == VEHICLE:
        h = par[P_HEIGHT]
        seed = np.int64(par[P_SEED])
        k = 1.0 + 0.04 * _oct(u, z, 0.3, seed, fp)
        if kind == ROOF:
            return rgb[0] * k, rgb[1] * k, rgb[2] * k
        if z < 0.32 * h:
            return 0.07 * k, 0.07 * k, 0.08 * k
        if 0.58 * h < z < 0.94 * h and _frac(u / 1.4) > 0.12:
            return rgb2[0] * k, rgb2[1] * k, rgb2[2] * k
        return rgb[0] * k, rgb[1] * k, rgb[2] * k
    if cls == TREE:
        seed = np.int64(par[P_SEED])
        if kind != ROOF and z < par[P_GF_H]:  # trunk (for tops / bottoms z is y)
            k = 1.0 + 0.15 * _oct(u, z, 0.1, seed, fp) + 0.1 * _oct(u, z, 0.03, seed + 1, fp)
            return rgb2[0] * k, rgb2[1] * k, rgb2[2] * k
        k = (1.0 + 0.25 * _oct(u, z, 0.6, seed + 2, fp) + 0.3 * _oct(u, z, 0.15, seed + 3, fp)
             + 0.25 * _oct(u, z, 0.04, seed + 4, fp))
        return rgb[0] * k, rgb[1] * k * (1.0 + 0.1 * _oct(u, z, 1.0, seed + 5, fp)), rgb[2] * k
    if cls == POLE:
        seed = np.int64(par[P_SEED])
        k = 1.0 + 0.1 * _oct(u, z, 0.2, seed, fp) + 0.08 * _oct(u, z, 0.03, seed + 1, fp)
        if _frac(z / 2.5) < 0.06:
            k *= 0.6
        return rgb[0] * k, rgb[1] * k, rgb[2] * k
    if kind == ROOF:
        seed = np.int64(par[P_SEED])
        k = 0.55 + 0.1 * _oct(u, z, 1.0, seed, fp) + 0.08 * _oct(u, z, 0.1, seed + 1, fp)
        return k * 0.8, k * 0.8, k * 0.82
    return building_rgb(u, z, fp, rgb, rgb2, par, face)


@njit(cache=True)
def _sky(dz):
    t = min(max(dz * 2.5, 0.0), 1.0)
    return 0.78 + (0.42 - 0.78) * t, 0.84 + (0.60 - 0.84) * t, 0.92 + (0.85 - 0.92) * t


@njit(cache=True, parallel=True)
def shade_rays(ox, oy, oz, dirs, t_hit, prim, pix_angle, tri_kind, tri_obj, obj_class, obj_rgb,
               obj_rgb2, obj_par, xs, ys, block_mat, seed, out):
    """Colour of each ray's hit (``out`` (N, 3) float32, 0..1), lit by a fixed sun; sky if no hit.

    ``dirs`` (N, 3) float32 need not be unit; ``t_hit`` is in units of ``dirs``; ``pix_angle``
    (N,) is the angular size of the pixel of each ray (rad), for the footprint of the hit.
    """
    n = dirs.shape[0]
    for i in prange(n):
        dx = np.float64(dirs[i, 0])
        dy = np.float64(dirs[i, 1])
        dz = np.float64(dirs[i, 2])
        nrm = np.sqrt(dx * dx + dy * dy + dz * dz)
        t = np.float64(t_hit[i])
        if not np.isfinite(t):
            r, g, b = _sky(dz / nrm)
            out[i, 0] = r
            out[i, 1] = g
            out[i, 2] = b
            continue
        x = ox + t * dx
        y = oy + t * dy
        z = oz + t * dz
        p = prim[i]
        kind = tri_kind[p]
        dist = t * nrm
        if kind == GROUND:
            cosi = abs(dz) / nrm
            fp = dist * pix_angle[i] / max(cosi, 0.08)
            r, g, b = ground_rgb(x, y, fp, xs, ys, block_mat, seed)
            light = 1.0
        else:
            o = tri_obj[p]
            if kind == WALL_X:
                sgn = -1.0 if dx > 0 else 1.0
                cosi = abs(dx) / nrm
                u = y * sgn
                face = 0 if sgn > 0 else 1
                ndots = sgn * _SX
                uu = u
                vv = z
            elif kind == WALL_Y:
                sgn = -1.0 if dy > 0 else 1.0
                cosi = abs(dy) / nrm
                u = -x * sgn
                face = 2 if sgn > 0 else 3
                ndots = sgn * _SY
                uu = u
                vv = z
            else:
                cosi = abs(dz) / nrm
                face = 0
                ndots = _SZ if dz < 0 else -_SZ  # a top seen from above, or a bottom from below
                uu = x
                vv = y
            fp = dist * pix_angle[i] / max(cosi, 0.08)
            r, g, b = object_rgb(obj_class[o], kind, uu, vv, fp, obj_rgb[o], obj_rgb2[o],
                                 obj_par[o], face)
            light = (AMBIENT + DIFFUSE * max(ndots, 0.0)) / _GROUND_LIGHT
        out[i, 0] = r * light
        out[i, 1] = g * light
        out[i, 2] = b * light


@njit(cache=True, parallel=True)
def bayer_bg(rgb, frame_seed, noise_dn):
    """(H, W, 3) float 0..1 RGB -> (H, W) uint8 Bayer mosaic with the layout OpenCV's
    ``COLOR_BAYER_BG2BGR`` demosaics: R at (even, even), G at (even, odd) and (odd, even),
    B at (odd, odd); plus sensor noise of ``noise_dn`` grey levels (std)."""
    h, w = rgb.shape[0], rgb.shape[1]
    out = np.empty((h, w), dtype=np.uint8)
    for r in prange(h):
        for c in range(w):
            if (r & 1) == 0 and (c & 1) == 0:
                ch = 0
            elif (r & 1) == 1 and (c & 1) == 1:
                ch = 2
            else:
                ch = 1
            v = rgb[r, c, ch] * 255.0
            if noise_dn > 0.0:
                k = np.int64(r) * 4096 + c
                nz = (_hash(k, 1, frame_seed) + _hash(k, 2, frame_seed) + _hash(k, 3, frame_seed)
                      - 1.5) * 2.0
                v += noise_dn * nz
            v = min(max(v + 0.5, 0.0), 255.0)
            out[r, c] = np.uint8(v)
    return out
