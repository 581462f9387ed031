"""A 2.5D raycaster for forward pinhole cameras side by side (three, or one).

Per frame: one ray per image column (C·W rays for C cameras), intersected with the nearby wall segments and cylinders; the
``layers`` nearest hits per column are kept, and each pixel takes the colour of the nearest hit whose vertical
extent covers it (so a low box in front of a wall shows the wall above it). Pixels no object covers are floor
(cast through a rasterised material map, with tile / grass textures) or sky. Exponential distance fog on both.
Pure numpy and deterministic to the byte; `render_compiled.CompiledRenderer` draws the same bytes faster.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from .geometry import ray_circle_hits, ray_segment_hits
from .world import FloorMap, World

LIGHT = np.array([np.cos(0.6), np.sin(0.6)])


SKY_DEPTH_M = 50.0  # the depth reported for sky pixels (beyond every fog distance)


@dataclass(frozen=True)
class CameraRig:
    """Forward cameras side by side (three, or one), together covering ``fov_deg`` horizontally.

    Attributes:
        width, height: pixels per camera.
        fov_deg: total horizontal field of view; each camera covers ``1 / cameras`` of it.
        height_m: camera height above the floor.
        view_m: primitives farther than this are not drawn (fog has hidden them).
        layers: hits kept per column (nearest first).
        cameras: 3 (left, middle, right) or 1 (one forward camera, as the paper's authors' robot has). The heatmap
            bins are the left, middle and right thirds of the cameras' columns side by side either way.
    """

    width: int = 64
    height: int = 48
    fov_deg: float = 140.0
    height_m: float = 0.5
    view_m: float = 26.0
    layers: int = 4
    cameras: int = 3

    def __post_init__(self):
        if self.cameras not in CAMERA_COUNTS:
            raise ValueError(f"a camera rig has {' or '.join(map(str, CAMERA_COUNTS))} cameras, not {self.cameras}")

    @property
    def focal(self) -> float:
        return (self.width / 2.0) / np.tan(np.deg2rad(self.fov_deg / self.cameras) / 2.0)

    def camera_yaws(self) -> np.ndarray:
        """Each camera's heading relative to the robot's (rad, left positive), left camera first."""
        return np.deg2rad(self.fov_deg / self.cameras) * ((self.cameras - 1) / 2.0 - np.arange(self.cameras))

    def column_angles(self) -> np.ndarray:
        """Bearing of every column's ray relative to the robot heading (left positive), left camera first."""
        x = np.arange(self.width) + 0.5 - self.width / 2.0
        within = np.arctan(-x / self.focal)
        return np.concatenate([within + yaw for yaw in self.camera_yaws()])

    def bearing_camera(self, bearing: float) -> int | None:
        """Which camera (0 the leftmost) sees a point at this bearing (rad), None if outside."""
        half = np.deg2rad(self.fov_deg / 2.0)
        if abs(bearing) > half:
            return None
        return int(np.clip((half - bearing) // (2 * half / self.cameras), 0, self.cameras - 1))

    def bearing_bin(self, bearing: float) -> int | None:
        """Which heatmap bin (0 left, 1 middle, 2 right: the thirds of the cameras' columns side by side) sees a
        point at this bearing (rad), None if outside: a three-camera rig's camera, a one-camera rig's column third."""
        if self.cameras == 3:
            return self.bearing_camera(bearing)
        half = np.deg2rad(self.fov_deg / 2.0)
        if abs(bearing) > half:
            return None
        col = self.width / 2.0 - self.focal * np.tan(bearing)  # the pixel column it projects to
        return int(np.clip(col // (self.width / 3.0), 0, 2))

    def to_dict(self) -> dict:
        """The rig as a manifest and a checkpoint store it (``cameras`` only when it is not 3: a three-camera rig's
        record is what it was before one-camera rigs)."""
        d = asdict(self)
        if self.cameras == 3:
            del d["cameras"]
        return d


CAMERA_COUNTS = (1, 3)


@dataclass
class Dynamic:
    """Per-frame cylinders (pedestrians): centres, radii, z ranges, colour bands and splits."""

    c: np.ndarray
    r: np.ndarray
    z: np.ndarray
    col: np.ndarray
    split: np.ndarray

    @staticmethod
    def empty() -> "Dynamic":
        return Dynamic(np.zeros((0, 2)), np.zeros(0), np.zeros((0, 2)), np.zeros((0, 3, 3), np.float32), np.zeros((0, 2)))


class Renderer:
    """Renders ``[C, H, W, 3]`` uint8 camera images of a `World` from a robot pose."""

    def __init__(self, world: World, rig: CameraRig | None = None):
        self.world = world
        self.rig = rig = rig or CameraRig()
        H, W = rig.height, rig.width
        self.f = rig.focal
        self.col_ang = rig.column_angles()
        cam_yaw = np.repeat(rig.camera_yaws(), W)
        C = rig.cameras
        self.cos_col = np.cos(self.col_ang - cam_yaw)  # ray length -> depth along each camera's axis
        self.yc = (np.arange(H) + 0.5 - H / 2.0)[:, None]  # pixel-centre row offsets from the horizon
        style = world.style
        self.fog_col = np.array(style.fog, np.float32)
        self.fog_m = style.fog_m
        # sky gradient (rows above the horizon) and floor casting distances (rows below)
        hz = H // 2
        tsky = np.linspace(0.0, 1.0, hz)[:, None]
        sky = (1 - tsky) * np.array(style.sky_top) + tsky * np.array(style.sky_horizon)
        self.sky = np.broadcast_to(sky[:, None, :], (hz, C * W, 3)).astype(np.float32)
        depth_row = rig.height_m * self.f / self.yc[hz:, 0]
        self.floor_dist = (depth_row[:, None] / self.cos_col[None, :]).astype(np.float32)
        self.bg_depth = np.concatenate([np.full((hz, C * W), SKY_DEPTH_M, np.float32),
                                        np.broadcast_to(depth_row[:, None], (H - hz, C * W)).astype(np.float32)])
        fog = 1.0 - np.exp(-self.floor_dist / self.fog_m)
        self.floor_keep = (1.0 - fog)[..., None].astype(np.float32)
        self.floor_fogc = (fog[..., None] * self.fog_col).astype(np.float32)
        res = world.floor.res  # type: ignore[union-attr]
        self.floor_cells = (self.floor_dist / res).astype(np.float32)
        self.tile_cells = max(1, int(round(style.tile_m / res)))
        # material id -> colour; id 5 is the second tile of the indoor checker
        self.floor_table = np.array(
            [style.grass, style.tile_a, style.paving, style.grass, style.path, style.tile_b], np.float32
        )
        self.noise_amp = np.array([style.grass_noise, 4.0, 10.0, style.grass_noise, 8.0, 4.0], np.float32)
        self.noise = np.random.default_rng(12345).uniform(-1.0, 1.0, (256, 256)).astype(np.float32)
        self.yc32 = self.yc.astype(np.float32)
        self.yc_abs = self.yc + H / 2.0
        self.cidx = np.arange(C * W)[None, :]
        self._cull_key: tuple | None = None

    # --- culling --------------------------------------------------------------------------------------------
    def _local(self, p: np.ndarray) -> None:
        """Cache the primitives within view range; refreshed after 2 m of travel or a world change."""
        key = (self.world.version,)
        if self._cull_key is not None and self._cull_key[0] == key and np.linalg.norm(p - self._cull_key[1]) < 2.0:
            return
        w, r = self.world, self.rig.view_m + 2.0
        lo = np.minimum(w.seg_a, w.seg_b)
        hi = np.maximum(w.seg_a, w.seg_b)
        gap = np.maximum(np.maximum(lo - p, p - hi), 0.0)
        si = np.flatnonzero(np.einsum("ij,ij->i", gap, gap) < r * r)
        ci = np.flatnonzero(np.linalg.norm(w.cyl_c - p, axis=1) < r + w.cyl_r)
        e = w.seg_b[si] - w.seg_a[si]
        length = np.linalg.norm(e, axis=1)
        normal = np.stack([-e[:, 1], e[:, 0]], axis=1) / np.maximum(length, 1e-9)[:, None]
        self._seg = (w.seg_a[si], w.seg_b[si], w.seg_z[si], w.seg_col[si], w.seg_split[si], length,
                     0.72 + 0.28 * np.abs(normal @ LIGHT))
        self._cyl = (w.cyl_c[ci], w.cyl_r[ci], w.cyl_z[ci], w.cyl_col[ci], w.cyl_split[ci])
        self._cull_key = (key, p.copy())

    # --- rendering ------------------------------------------------------------------------------------------
    def render(self, pose: np.ndarray, dynamic: Dynamic | None = None) -> np.ndarray:
        """Render the cameras at ``pose = (x, y, yaw)``; returns ``uint8 [C, H, W, 3]``."""
        return self.render_with_depth(pose, dynamic)[0]

    def render_with_depth(self, pose: np.ndarray, dynamic: Dynamic | None = None) -> tuple[np.ndarray, np.ndarray]:
        """`render`, plus each pixel's depth along its camera's axis (m; ``SKY_DEPTH_M`` for sky): ``float32 [3, H, W]``."""
        rig = self.rig
        H, W = rig.height, rig.width
        p, ang, dirs, prims = self._visible(pose, dynamic)
        sa, sb = prims[0], prims[1]
        t_cyl = ray_circle_hits(p, dirs, prims[7], prims[8])
        K = min(rig.layers, len(sa) + t_cyl.shape[1])
        if K == 0:
            img = self._background(p, ang).astype(np.uint8).reshape(H, rig.cameras, W, 3).transpose(1, 0, 2, 3).copy()
            return img, self._per_camera(self.bg_depth)
        idx, tk, u_sel = self._nearest(p, dirs, sa, sb, t_cyl, K)
        layers = self._layers(p, dirs, prims, idx, tk, u_sel)
        return self._pixels(p, ang, layers)

    def _visible(self, pose: np.ndarray, dynamic: Dynamic | None):
        """The robot's position, each column's ray angle and direction, and the primitives in front of it:
        ``(seg_a, seg_b, seg_z, seg_col, seg_split, seg_len, seg_shade, cyl_c, cyl_r, cyl_z, cyl_col, cyl_split)``."""
        p, ang, dirs, front = self._view(pose)
        sa, sb, sz, scol, ssplit, slen, sshade = (x[front] for x in self._seg)
        return p, ang, dirs, (sa, sb, sz, scol, ssplit, slen, sshade, *self._cylinders(dynamic))

    def _view(self, pose: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """The position, each column's ray angle and direction, and which culled segments are in front."""
        p = np.asarray(pose[:2], float)
        yaw = float(pose[2])
        self._local(p)
        ang = yaw + self.col_ang
        dirs = np.stack([np.cos(ang), np.sin(ang)], axis=1)
        fwd = np.array([np.cos(yaw), np.sin(yaw)])
        sa, sb = self._seg[0], self._seg[1]
        front = ((sa - p) @ fwd > 0.0) | ((sb - p) @ fwd > 0.0)  # segments wholly behind are outside a 140° view
        return p, ang, dirs, front

    def _cylinders(self, dynamic: Dynamic | None) -> tuple:
        """The culled cylinders and this frame's pedestrians: centres, radii, z ranges, colours, splits."""
        cc, cr, cz, ccol, csplit = self._cyl
        if dynamic is not None and len(dynamic.c):
            cc = np.concatenate([cc, dynamic.c])
            cr = np.concatenate([cr, dynamic.r])
            cz = np.concatenate([cz, dynamic.z])
            ccol = np.concatenate([ccol, dynamic.col])
            csplit = np.concatenate([csplit, dynamic.split])
        return cc, cr, cz, ccol, csplit

    def _nearest(self, p: np.ndarray, dirs: np.ndarray, sa: np.ndarray, sb: np.ndarray, t_cyl: np.ndarray,
                 K: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The ``K`` nearest hits of every ray, nearest first: primitive index (segments first, then cylinders),
        distance, and the hit's position along a segment (``(K, R)`` each)."""
        t_seg, u_seg = ray_segment_hits(p, dirs, sa, sb)
        t = np.concatenate([t_seg, t_cyl], axis=1)
        R = t.shape[0]
        rows = np.arange(R)[:, None]
        if t.shape[1] > K:
            idx = np.argpartition(t, K - 1, axis=1)[:, :K]
        else:
            idx = np.broadcast_to(np.arange(K), (R, K))
        tk = t[rows, idx]
        order = np.argsort(tk, axis=1)
        idx = idx[rows, order].T  # (K, R) nearest first
        tk = tk[rows, order].T
        u_sel = u_seg[np.broadcast_to(np.arange(R), idx.shape), np.where(idx < len(sa), idx, 0)] if len(sa) else \
            np.zeros(idx.shape)
        return idx, tk, u_sel

    def _layers(self, p: np.ndarray, dirs: np.ndarray, prims: tuple, idx: np.ndarray, tk: np.ndarray,
                u_sel: np.ndarray) -> tuple:
        """Per hit (``(K, R)``): valid, depth along the camera axis, shading, the rows its primitive covers (top,
        bottom), and the tables the pixels read: primitive index, z bands' splits and colours."""
        rig = self.rig
        sa, sb, sz, scol, ssplit, slen, sshade, cc, cr, cz, ccol, csplit = prims
        n_seg = len(sa)
        z = np.concatenate([sz, cz])
        col = np.concatenate([scol, ccol]).reshape(-1, 3)  # (N*3, 3): band rows per primitive
        split = np.concatenate([ssplit, csplit])
        valid = np.isfinite(tk)
        depth = np.where(valid, np.maximum(tk * self.cos_col[None, :], 0.05), 1.0)

        # per-hit shading: face orientation and panel edges for segments, the normal for cylinders
        is_seg = idx < n_seg
        seg_i = np.where(is_seg, idx, 0)
        shade = np.ones(idx.shape)
        if n_seg:
            u_len = u_sel * slen[seg_i]
            edge = (u_len < 0.04) | (u_len > slen[seg_i] - 0.04)
            shade = np.where(is_seg, sshade[seg_i] * np.where(edge, 0.7, 1.0), shade)
        if len(cc):
            ci = np.where(is_seg, 0, idx - n_seg)
            hit = p + tk[..., None] * dirs[None, :, :]
            nrm = (np.where(valid[..., None], hit, 0.0) - cc[ci]) / cr[ci][..., None]
            shade = np.where(is_seg, shade, 0.7 + 0.3 * np.clip(nrm @ LIGHT, 0.0, 1.0))

        zk = z[idx]  # (K, R, 2)
        h, f, H = rig.height_m, self.f, rig.height
        top = H / 2.0 - f * (zk[..., 1] - h) / depth
        bot = H / 2.0 + f * (h - zk[..., 0]) / depth
        return valid, depth, shade, top, bot, idx, split, col

    def _pixels(self, p: np.ndarray, ang: np.ndarray, layers: tuple) -> tuple[np.ndarray, np.ndarray]:
        """Each pixel takes its nearest covering hit's colour (its z band's, shaded and fogged), else the floor or
        sky; returns the images ``uint8 [C, H, W, 3]`` and the depth planes ``float32 [C, H, W]``."""
        valid, depth, shade, top, bot, idx, split, col = layers
        rig = self.rig
        H, W = rig.height, rig.width
        K, R = idx.shape
        h, f = rig.height_m, self.f
        yc = self.yc_abs
        owner = np.full((H, R), -1, np.int64)
        for k in range(K - 1, -1, -1):  # paint far to near: each pixel ends up owned by its nearest cover
            cover = valid[k] & (yc >= top[k]) & (yc < bot[k])
            owner = np.where(cover, k, owner)
        covered = owner >= 0
        flat = np.maximum(owner, 0) * R + self.cidx  # index into (K, R) arrays
        d_pix = depth.ravel().take(flat).astype(np.float32)
        prim = idx.ravel().take(flat)
        z_pix = h - self.yc32 * d_pix / f
        sp = split.astype(np.float32).take(prim, axis=0)  # take: a third of fancy indexing's time on these maps
        band = (z_pix >= sp[..., 0]).astype(np.int64) + (z_pix >= sp[..., 1])
        colour = col.astype(np.float32).take(prim * 3 + band, axis=0)  # (H, R, 3)
        fog = 1.0 - np.exp(-d_pix / np.float32(self.fog_m))
        gain = shade.astype(np.float32).ravel().take(flat) * (1.0 - fog)
        colour *= gain[..., None]
        colour += self.fog_col * fog[..., None]

        img = self._background(p, ang)  # a fresh array: covered pixels are written into it
        np.copyto(img, colour, where=covered[..., None])
        img = np.clip(img, 0, 255).astype(np.uint8)
        return img.reshape(H, rig.cameras, W, 3).transpose(1, 0, 2, 3).copy(), self._per_camera(np.where(covered, d_pix, self.bg_depth))

    def _per_camera(self, plane: np.ndarray) -> np.ndarray:
        H, W = self.rig.height, self.rig.width
        return np.ascontiguousarray(plane.reshape(H, self.rig.cameras, W).transpose(1, 0, 2), dtype=np.float32)

    def _background(self, p: np.ndarray, ang: np.ndarray) -> np.ndarray:
        """Sky above the horizon; below it, the floor material map cast through each pixel, fogged."""
        fm: FloorMap = self.world.floor  # type: ignore[assignment]
        ca = np.cos(ang).astype(np.float32)
        sa = np.sin(ang).astype(np.float32)
        gx = ((p[0] - fm.origin[0]) / fm.res + self.floor_cells * ca).astype(np.int32)
        gy = ((p[1] - fm.origin[1]) / fm.res + self.floor_cells * sa).astype(np.int32)
        rows, cols = fm.material.shape
        # flat `take`s, not 2-D fancy indexing: the same elements in half the time
        mat = fm.material.take(np.clip(gy, 0, rows - 1).astype(np.intp) * cols + np.clip(gx, 0, cols - 1))
        checker = (((gx // self.tile_cells) + (gy // self.tile_cells)) & 1).astype(bool) & (mat == FloorMap.TILE)
        mat = np.where(checker, 5, mat)
        noise = self.noise.take(((gy >> 1) & 255) * 256 + ((gx >> 1) & 255))
        floor = self.floor_table.take(mat, axis=0) + (noise * self.noise_amp.take(mat))[..., None]
        floor = floor * self.floor_keep + self.floor_fogc
        return np.concatenate([self.sky, floor], axis=0)
