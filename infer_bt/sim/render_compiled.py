"""`CompiledRenderer`: the numpy `Renderer` with its two hot steps compiled (numba), the same images byte for byte.

The nearest hits of every ray (ray–segment intersection and the K nearest, which numpy does with dense ``[R, N]``
arrays and a partition), the per-hit layers (depth, shading, covered rows) and the per-pixel work (painting, z bands,
fog, the floor cast) run as loops. Culling, the in-front test, cylinder hits, the matmuls (BLAS may fuse
multiply-adds) and every transcendental function (``cos``, ``exp``, whose SIMD versions round differently from the
C library's) stay the reference's own numpy code, so each pixel is computed from the same numbers in the same
precision and order. The numpy `Renderer` stays the reference and the fallback;
tests compare the two on every segment kind and style.
"""

from __future__ import annotations

import numba
import numpy as np

from ..compile_cache import cache_for
from .geometry import ray_circle_hits
from .render import LIGHT, CameraRig, Dynamic, Renderer
from .world import FloorMap, World

CACHE = cache_for(__file__)
_EPS = 1e-9  # as geometry.ray_segment_hits


@numba.njit(cache=CACHE, nogil=True)
def _nearest_hits(p: np.ndarray, dirs: np.ndarray, sa: np.ndarray, sb: np.ndarray, front: np.ndarray,
                  t_cyl: np.ndarray, K: int):
    """Per ray the K nearest hits among the segments in ``front`` then the cylinders: index (into all the culled
    segments, then the cylinders), distance, position along the segment (``(K, R)``, nearest first; slots without a
    hit hold distance inf and index 0). Each ``t`` and ``u`` is computed as `geometry.ray_segment_hits` does."""
    R, S, C = dirs.shape[0], sa.shape[0], t_cyl.shape[1]
    idx = np.zeros((K, R), np.int64)
    tk = np.full((K, R), np.inf)
    us = np.zeros((K, R))
    for r in range(R):
        dx, dy = dirs[r, 0], dirs[r, 1]
        for j in range(S + C):
            if j < S:
                if not front[j]:
                    continue
                e0, e1 = sb[j, 0] - sa[j, 0], sb[j, 1] - sa[j, 1]
                w0, w1 = sa[j, 0] - p[0], sa[j, 1] - p[1]
                denom = dx * e1 - dy * e0
                cross_we = w0 * e1 - w1 * e0
                u = w0 * dy - w1 * dx
                if abs(denom) < _EPS:
                    continue
                t = cross_we / denom
                u = u / denom
                if t <= 0.0 or u < 0.0 or u > 1.0:
                    continue
            else:
                t = t_cyl[r, j - S]
                u = 0.0
            if not t < tk[K - 1, r]:
                continue
            k = K - 1
            while k > 0 and t < tk[k - 1, r]:  # strictly nearer moves up: equal distances keep the first index
                tk[k, r], idx[k, r], us[k, r] = tk[k - 1, r], idx[k - 1, r], us[k - 1, r]
                k -= 1
            tk[k, r], idx[k, r], us[k, r] = t, j, u
    return idx, tk, us


@numba.njit(cache=CACHE, nogil=True)
def _layers(p, dirs, idx, tk, us, cos_col, z, slen, sshade, cc, cr, n_seg, H, h, f):
    """Per hit as `Renderer._layers` computes it: valid, depth, the segments' shading, the cylinders' unit normals
    (their shading is numpy's: it takes a matmul) and the rows each hit's primitive covers."""
    K, R = idx.shape
    valid = np.empty((K, R), np.bool_)
    depth = np.empty((K, R))
    shade = np.ones((K, R))
    nrm = np.zeros((K, R, 2))
    top = np.empty((K, R))
    bot = np.empty((K, R))
    half = H / 2.0
    for k in range(K):
        for r in range(R):
            t = tk[k, r]
            v = np.isfinite(t)
            valid[k, r] = v
            d = max(t * cos_col[r], 0.05) if v else 1.0
            depth[k, r] = d
            i = idx[k, r]
            if i < n_seg:
                u_len = us[k, r] * slen[i]
                edge = (u_len < 0.04) or (u_len > slen[i] - 0.04)
                shade[k, r] = sshade[i] * (0.7 if edge else 1.0)
            else:
                ci = i - n_seg
                hx = p[0] + t * dirs[r, 0] if v else 0.0
                hy = p[1] + t * dirs[r, 1] if v else 0.0
                nrm[k, r, 0] = (hx - cc[ci, 0]) / cr[ci]
                nrm[k, r, 1] = (hy - cc[ci, 1]) / cr[ci]
            top[k, r] = half - f * (z[i, 1] - h) / depth[k, r]
            bot[k, r] = half + f * (h - z[i, 0]) / depth[k, r]
    return valid, depth, shade, nrm, top, bot


@numba.njit(cache=CACHE, nogil=True)
def _paint(valid, top, bot, d32, prim, split32, col32, fog32, shade32, yc_abs, yc32, h, f, fog_col,
           sky, bg_depth, floor_cells, ca32, sa32, sx, sy, material, tile, tile_id, noise, floor_table, noise_amp,
           floor_keep, floor_fogc, W):
    """Every pixel, as `Renderer._pixels` and `Renderer._background` compute it, into ``uint8 [C, H, W, 3]`` images
    and ``float32 [C, H, W]`` depth planes."""
    K, R = valid.shape
    H = yc_abs.shape[0]
    hz = sky.shape[0]
    rows, cols = material.shape
    img = np.empty((R // W, H, W, 3), np.uint8)  # one image per camera: R = cameras × W rays
    dep = np.empty((R // W, H, W), np.float32)
    one = np.float32(1.0)
    lo, hi = np.float32(0.0), np.float32(255.0)
    for r in range(R):  # column by column: the column's ray, camera and floor direction stay put
        cam, x = r // W, r % W
        car, sar = ca32[r], sa32[r]
        for y in range(H):
            owner = -1
            for k in range(K):
                if valid[k, r] and yc_abs[y] >= top[k, r] and yc_abs[y] < bot[k, r]:
                    owner = k
                    break
            if owner >= 0:
                d = d32[owner, r]
                zp = h - np.float64(yc32[y] * d) / f
                pi = prim[owner, r]
                band = np.int64(zp >= np.float64(split32[pi, 0])) + np.int64(zp >= np.float64(split32[pi, 1]))
                fog = fog32[owner, r]
                gain = shade32[owner, r] * (one - fog)
                row = pi * 3 + band
                for c in range(3):
                    img[cam, y, x, c] = np.uint8(min(max(col32[row, c] * gain + fog_col[c] * fog, lo), hi))
                dep[cam, y, x] = d
            elif y < hz:
                for c in range(3):
                    img[cam, y, x, c] = np.uint8(min(max(sky[y, r, c], lo), hi))
                dep[cam, y, x] = bg_depth[y, r]
            else:
                yy = y - hz
                gx = np.int32(sx + np.float64(floor_cells[yy, r] * car))
                gy = np.int32(sy + np.float64(floor_cells[yy, r] * sar))
                m = material[min(max(gy, 0), rows - 1), min(max(gx, 0), cols - 1)]
                if ((gx // tile) + (gy // tile)) & 1 and m == tile_id:
                    m = 5
                nz = noise[(gy >> 1) & 255, (gx >> 1) & 255] * noise_amp[m]
                keep = floor_keep[yy, r, 0]
                for c in range(3):
                    img[cam, y, x, c] = np.uint8(min(max((floor_table[m, c] + nz) * keep + floor_fogc[yy, r, c], lo), hi))
                dep[cam, y, x] = bg_depth[y, r]
    return img, dep


class CompiledRenderer(Renderer):
    """`Renderer` with the nearest-hit and per-pixel steps compiled; the same images and depth, byte for byte."""

    def __init__(self, world: World, rig: CameraRig | None = None):
        super().__init__(world, rig)
        self._tables: tuple | None = None  # the culled segments' arrays as the kernels read them
        self._tables_of: tuple | None = None  # ... for this cull (`Renderer._local` makes a new tuple per cull)
        self.sky_c = np.ascontiguousarray(self.sky)

    def _segment_tables(self) -> tuple:
        if self._tables_of is not self._seg:
            sa, sb, sz, scol, ssplit, slen, sshade = self._seg
            self._tables = (np.ascontiguousarray(sa, float), np.ascontiguousarray(sb, float), np.asarray(sz, float),
                            np.asarray(ssplit, np.float32), np.asarray(scol, np.float32).reshape(-1, 3),
                            np.ascontiguousarray(slen, float), np.ascontiguousarray(sshade, float))
            self._tables_of = self._seg
        return self._tables  # type: ignore[return-value]

    def render_with_depth(self, pose: np.ndarray, dynamic: Dynamic | None = None) -> tuple[np.ndarray, np.ndarray]:
        p, ang, dirs, front = self._view(pose)
        sa, sb, sz, split_s, col_s, slen, sshade = self._segment_tables()
        cc, cr, cz, ccol, csplit = self._cylinders(dynamic)
        t_cyl = ray_circle_hits(p, dirs, cc, cr)
        K = min(self.rig.layers, int(front.sum()) + t_cyl.shape[1])  # as the reference counts its layers
        if K == 0:
            return super().render_with_depth(pose, dynamic)
        idx, tk, u_sel = _nearest_hits(p, dirs, sa, sb, front, np.ascontiguousarray(t_cyl, float), K)
        n_seg = len(sa)
        z = np.concatenate([sz, cz])
        col = np.concatenate([col_s, np.asarray(ccol, np.float32).reshape(-1, 3)])
        split = np.concatenate([split_s, np.asarray(csplit, np.float32)])
        cc2 = np.ascontiguousarray(cc, float).reshape(-1, 2)
        valid, depth, shade, nrm, top, bot = _layers(p, dirs, idx, tk, u_sel, self.cos_col, z, slen, sshade, cc2,
                                                     np.ascontiguousarray(cr, float), n_seg, self.rig.height,
                                                     float(self.rig.height_m), float(self.f))
        if len(cc):
            shade = np.where(idx < n_seg, shade, 0.7 + 0.3 * np.clip(nrm @ LIGHT, 0.0, 1.0))
        d32 = depth.astype(np.float32)
        fog32 = 1.0 - np.exp(-d32 / np.float32(self.fog_m))  # the reference's expression, on the hits not the pixels
        fm: FloorMap = self.world.floor  # type: ignore[assignment]
        return _paint(valid, top, bot, d32, idx, split, col, fog32,
                      shade.astype(np.float32), self.yc_abs[:, 0], self.yc32[:, 0], float(self.rig.height_m),
                      float(self.f), self.fog_col, self.sky_c, self.bg_depth, self.floor_cells,
                      dirs[:, 0].astype(np.float32), dirs[:, 1].astype(np.float32),  # = cos / sin of the angles
                      float((p[0] - fm.origin[0]) / fm.res), float((p[1] - fm.origin[1]) / fm.res), fm.material,
                      self.tile_cells, FloorMap.TILE, self.noise, self.floor_table, self.noise_amp,
                      self.floor_keep, self.floor_fogc, self.rig.width)
