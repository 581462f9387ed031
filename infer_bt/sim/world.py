"""World geometry: the primitives the renderer draws and the robot collides with, and the procedural builder.

A world is a closed *tube* around the route centreline — corridor walls, plaza facades, park hedges, joined at
segment changes and capped at both ends — so "no way forward" is a property of the geometry, not of a planner.
Static clutter is placed off the painted path (the expert never has to react to it); the only things on the path
in a nominal world are pedestrians.

Primitives are 2.5D: vertical wall segments and vertical cylinders, each with a bottom and top height and three
colour bands split at two heights (e.g. baseboard / wall / wall, trousers / shirt / head).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import IntEnum

import cv2
import numpy as np

from ..robot import ROBOT_RADIUS_M
from .geometry import box_segments, point_segment_distance, points_segments_distance
from .route import DS, KIND_ID, PATH_HALF_WIDTH, Route, build_route
from .spec import WorldSpec
from .style import RGB, Style, get_style


class Kind(IntEnum):
    """What a primitive is; collisions are reported by kind name."""

    WALL = 0
    DOOR = 1
    FACADE = 2
    HEDGE = 3
    CLUTTER = 4
    BENCH = 5
    PILLAR = 6
    TREE = 7
    BUSH = 8
    BARRIER = 9
    FAILURE_CLUTTER = 10
    PEDESTRIAN = 11


WALL_HEIGHT = {"corridor": 2.6, "plaza": 6.0, "park": 1.2}
WALL_KIND = {"corridor": Kind.WALL, "plaza": Kind.FACADE, "park": Kind.HEDGE}
ROBOT_RADIUS = ROBOT_RADIUS_M
PEDESTRIAN_RADIUS = 0.22
COLLISION_HEIGHT = 0.5  # primitives starting above this are overhead, never hit
INF_SPLIT = 1e6


def _shade(c: RGB, f: float) -> RGB:
    return tuple(int(np.clip(v * f, 0, 255)) for v in c)  # type: ignore[return-value]


@dataclass
class FloorMap:
    """Ground materials rasterised at ``res`` metres per cell; 0 outside the tube (grass)."""

    origin: np.ndarray
    res: float
    material: np.ndarray  # uint8 [rows (y), cols (x)]

    GRASS_OUT, TILE, PAVING, GRASS, PATH = 0, 1, 2, 3, 4

    def lookup(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        ix = ((x - self.origin[0]) / self.res).astype(np.int32)
        iy = ((y - self.origin[1]) / self.res).astype(np.int32)
        inside = (ix >= 0) & (iy >= 0) & (ix < self.material.shape[1]) & (iy < self.material.shape[0])
        out = np.zeros(x.shape, np.uint8)
        out[inside] = self.material[iy[inside], ix[inside]]
        return out


@dataclass
class World:
    """Static primitives of one world (pedestrians are added per frame by the simulator)."""

    spec: WorldSpec
    style: Style
    route: Route
    seg_a: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    seg_b: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    seg_z: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    seg_col: np.ndarray = field(default_factory=lambda: np.zeros((0, 3, 3), np.float32))
    seg_split: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    seg_kind: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int16))
    cyl_c: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    cyl_r: np.ndarray = field(default_factory=lambda: np.zeros(0))
    cyl_z: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    cyl_col: np.ndarray = field(default_factory=lambda: np.zeros((0, 3, 3), np.float32))
    cyl_split: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    cyl_kind: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int16))
    floor: FloorMap | None = None
    sites: list[dict] = field(default_factory=list)  # injected failure sites, for maps and evaluation
    version: int = 0  # bumped on every change so caches (renderer culling) know to refresh

    # --- building -------------------------------------------------------------------------------------------
    def add_segments(self, a, b, z, colours, splits, kind: Kind) -> None:
        a = np.atleast_2d(np.asarray(a, float))
        b = np.atleast_2d(np.asarray(b, float))
        n = len(a)
        self.seg_a = np.concatenate([self.seg_a, a])
        self.seg_b = np.concatenate([self.seg_b, b])
        self.seg_z = np.concatenate([self.seg_z, np.broadcast_to(np.asarray(z, float), (n, 2))])
        self.seg_col = np.concatenate([self.seg_col, np.broadcast_to(np.asarray(colours, np.float32), (n, 3, 3))])
        self.seg_split = np.concatenate([self.seg_split, np.broadcast_to(np.asarray(splits, float), (n, 2))])
        self.seg_kind = np.concatenate([self.seg_kind, np.full(n, int(kind), np.int16)])
        self.version += 1

    def add_box(self, cx, cy, length, width, yaw, height, colour: RGB, kind: Kind = Kind.CLUTTER, colours=None) -> None:
        faces = box_segments(cx, cy, length, width, yaw)
        cols = colours if colours is not None else (colour, colour, _shade(colour, 0.8))
        self.add_segments(faces[:, 0], faces[:, 1], (0.0, height), cols, (0.0, height * 0.85), kind)

    def add_cylinders(self, c, r, z, colours, splits, kind: Kind) -> None:
        c = np.atleast_2d(np.asarray(c, float))
        n = len(c)
        self.cyl_c = np.concatenate([self.cyl_c, c])
        self.cyl_r = np.concatenate([self.cyl_r, np.broadcast_to(np.asarray(r, float), (n,))])
        self.cyl_z = np.concatenate([self.cyl_z, np.broadcast_to(np.asarray(z, float), (n, 2))])
        self.cyl_col = np.concatenate([self.cyl_col, np.broadcast_to(np.asarray(colours, np.float32), (n, 3, 3))])
        self.cyl_split = np.concatenate([self.cyl_split, np.broadcast_to(np.asarray(splits, float), (n, 2))])
        self.cyl_kind = np.concatenate([self.cyl_kind, np.full(n, int(kind), np.int16)])
        self.version += 1

    def mark(self) -> tuple[int, int, int]:
        """A restore point for `restore` (to place temporary geometry, e.g. for evaluation frames)."""
        return len(self.seg_a), len(self.cyl_c), len(self.sites)

    def restore(self, mark: tuple[int, int, int]) -> None:
        s, c, n = mark
        for name in ("seg_a", "seg_b", "seg_z", "seg_col", "seg_split", "seg_kind"):
            setattr(self, name, getattr(self, name)[:s])
        for name in ("cyl_c", "cyl_r", "cyl_z", "cyl_col", "cyl_split", "cyl_kind"):
            setattr(self, name, getattr(self, name)[:c])
        del self.sites[n:]
        self.version += 1

    # --- queries --------------------------------------------------------------------------------------------
    def _near(self, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Ground-level primitives within a few metres of ``p`` (cached; refreshed after 1.5 m or a change)."""
        cache = getattr(self, "_near_cache", None)
        if cache is not None and cache[0] == self.version and np.linalg.norm(p - cache[1]) < 1.5:
            return cache[2], cache[3]
        reach = 2.5
        lo = np.minimum(self.seg_a, self.seg_b) - reach
        hi = np.maximum(self.seg_a, self.seg_b) + reach
        si = np.flatnonzero(np.all((p >= lo) & (p <= hi), axis=1) & (self.seg_z[:, 0] < COLLISION_HEIGHT))
        ci = np.flatnonzero(
            (np.linalg.norm(self.cyl_c - p, axis=1) - self.cyl_r < reach) & (self.cyl_z[:, 0] < COLLISION_HEIGHT)
        )
        self._near_cache = (self.version, p.copy(), si, ci)
        return si, ci

    def collision(self, p: np.ndarray, radius: float = ROBOT_RADIUS) -> Kind | None:
        """The kind of the first static primitive a disc at ``p`` overlaps, or None."""
        si, ci = self._near(p)
        if len(si):
            hit = point_segment_distance(p, self.seg_a[si], self.seg_b[si]) < radius
            if hit.any():
                return Kind(int(self.seg_kind[si[np.argmax(hit)]]))
        if len(ci):
            hit = np.linalg.norm(self.cyl_c[ci] - p, axis=1) - self.cyl_r[ci] < radius
            if hit.any():
                return Kind(int(self.cyl_kind[ci[np.argmax(hit)]]))
        return None

    def clearance(self, p: np.ndarray) -> float:
        """Distance from ``p`` to the nearest static obstacle surface (for tests and planners)."""
        d = [np.inf]
        ground = self.seg_z[:, 0] < COLLISION_HEIGHT
        if ground.any():
            d.append(point_segment_distance(p, self.seg_a[ground], self.seg_b[ground]).min())
        cg = self.cyl_z[:, 0] < COLLISION_HEIGHT
        if cg.any():
            d.append((np.linalg.norm(self.cyl_c[cg] - p, axis=1) - self.cyl_r[cg]).min())
        return float(min(d))


# --- the builder ------------------------------------------------------------------------------------------------


def build_world(spec: WorldSpec, seed: int) -> World:
    """Build a world deterministically from its spec and a seed."""
    style = get_style(spec.style)
    route = build_route(spec.segments, np.random.default_rng([seed, 0]))
    world = World(spec=spec, style=style, route=route)
    rng = np.random.default_rng([seed, 1])
    _build_tube(world, rng)
    _place_clutter(world, rng)
    world.floor = _build_floor(route)
    return world


def _runs(seg: np.ndarray) -> list[tuple[int, int]]:
    cut = np.flatnonzero(np.diff(seg)) + 1
    starts = np.concatenate([[0], cut])
    ends = np.concatenate([cut, [len(seg)]])
    return list(zip(starts.tolist(), ends.tolist()))


def _panel_cuts(n_pts: int, rng: np.random.Generator, lo: float, hi: float) -> list[int]:
    cuts, i = [0], 0
    while True:
        i += max(2, int(rng.uniform(lo, hi) / DS))
        if i >= n_pts - 2:
            break
        cuts.append(i)
    cuts.append(n_pts - 1)
    return cuts


def _simplify(pts: np.ndarray, heading: np.ndarray) -> np.ndarray:
    """Keep the ends, and on bends every other sample; drop collinear interior points."""
    keep = np.zeros(len(pts), bool)
    keep[[0, -1]] = True
    bend = np.abs(np.diff(np.unwrap(heading), prepend=heading[0])) > 1e-6
    keep |= bend & (np.arange(len(pts)) % 2 == 0)
    return pts[keep]


def _wall_colours(style: Style, kind: str, rng: np.random.Generator) -> tuple[tuple, tuple, bool]:
    if kind == "corridor":
        wall = style.walls[rng.integers(len(style.walls))]
        if rng.random() < 0.22:
            return (style.door, style.door, wall), (0.0, 2.05), True
        return (style.baseboard, wall, wall), (0.1, INF_SPLIT), False
    if kind == "plaza":
        wall = style.facades[rng.integers(len(style.facades))]
        return (_shade(wall, 0.85), wall, _shade(wall, 0.7)), (0.4, 3.2), False
    hedge = _shade(style.hedge, rng.uniform(0.85, 1.15))
    return (_shade(hedge, 0.8), hedge, _shade(hedge, 1.1)), (0.3, 0.9), False


def _build_tube(world: World, rng: np.random.Generator) -> None:
    route, style = world.route, world.style
    normals = route.normals
    sides = {+1: route.pts + normals * route.half_width[:, None], -1: route.pts - normals * route.half_width[:, None]}
    runs = _runs(route.seg)
    for boundary in sides.values():
        for k, (i0, i1) in enumerate(runs):
            kind = route.segments[int(route.seg[i0])].kind
            pts = boundary[i0:i1]
            head = route.heading[i0:i1]
            lo, hi = {"corridor": (1.5, 4.0), "plaza": (3.0, 8.0), "park": (4.0, 10.0)}[kind]
            cuts = _panel_cuts(len(pts), rng, lo, hi)
            for c0, c1 in zip(cuts[:-1], cuts[1:]):
                poly = _simplify(pts[c0 : c1 + 1], head[c0 : c1 + 1])
                cols, splits, door = _wall_colours(style, kind, rng)
                world.add_segments(
                    poly[:-1], poly[1:], (0.0, WALL_HEIGHT[kind]), cols, splits, Kind.DOOR if door else WALL_KIND[kind]
                )
            if k + 1 < len(runs):  # connector to the next segment's boundary: keeps the tube closed
                nxt = runs[k + 1][0]
                wider = max((kind, route.segments[int(route.seg[nxt])].kind), key=lambda q: WALL_HEIGHT[q])
                cols, splits, _ = _wall_colours(style, wider, rng)
                world.add_segments(pts[-1], boundary[nxt], (0.0, WALL_HEIGHT[wider]), cols, splits, WALL_KIND[wider])
    for end in (0, -1):  # caps behind the start and beyond the end
        kind = route.segments[int(route.seg[end])].kind
        cols, splits, _ = _wall_colours(style, kind, rng)
        world.add_segments(sides[+1][end], sides[-1][end], (0.0, WALL_HEIGHT[kind]), cols, splits, WALL_KIND[kind])


def _clear_of_path(route: Route, pts: np.ndarray, clearance: float) -> bool:
    """True when every point is at least ``clearance`` from the whole centreline."""
    c = route.pts[::2]
    d = np.linalg.norm(pts[:, None, :] - c[None, :, :], axis=2)
    return bool(d.min() >= clearance)


def _inside_tube(world: World, p: np.ndarray, margin: float) -> bool:
    ground = world.seg_z[:, 0] < COLLISION_HEIGHT
    return bool(points_segments_distance(p[None], world.seg_a[ground], world.seg_b[ground]).min() > margin)


def _place_clutter(world: World, rng: np.random.Generator) -> None:
    """Off-path static objects; every one is checked against the *whole* centreline, not just its own segment."""
    route, style = world.route, world.style
    path_clear = PATH_HALF_WIDTH + ROBOT_RADIUS + 0.45
    outside: list[tuple] = []
    for k, spec in enumerate(route.segments):
        s0, s1 = route.bounds[k]
        n = int(round(spec.clutter_per_10m * (s1 - s0) / 10.0))
        for _ in range(n):
            s = rng.uniform(s0 + 1.0, s1 - 1.0)
            side = rng.choice([-1.0, 1.0])
            w = route.half_width[route.index_at(s)]
            if spec.kind == "corridor":
                depth, length, height = rng.uniform(0.3, 0.5), rng.uniform(0.4, 1.2), rng.uniform(0.4, 1.1)
                x, y, h = route.pose_at(s, side * (w - depth / 2 - 0.03))
                faces = box_segments(x, y, length, depth, h)
                if _clear_of_path(route, faces[:, 0], 1.0):
                    world.add_box(x, y, length, depth, h, height, style.clutter[rng.integers(len(style.clutter))])
                continue
            lateral = side * rng.uniform(2.0, w - 0.8)
            x, y, h = route.pose_at(s, lateral)
            centre = np.array([[x, y]])
            if spec.kind == "plaza":
                what = rng.choice(["table", "chair", "pillar", "planter"], p=[0.35, 0.25, 0.25, 0.15])
            else:
                what = rng.choice(["tree", "bench", "bush"], p=[0.6, 0.2, 0.2])
            if what == "bench":
                lateral = side * rng.uniform(1.75, 2.1)
                x, y, h = route.pose_at(s, lateral)
                faces = box_segments(x, y, 1.4, 0.45, h)
                if _clear_of_path(route, faces[:, 0], path_clear) and _inside_tube(world, np.array([x, y]), 1.0):
                    world.add_box(x, y, 1.4, 0.45, h, 0.5, style.bench, Kind.BENCH)
                continue
            radius = {"table": 0.6, "chair": 0.3, "pillar": 0.3, "planter": 0.45, "tree": 0.25, "bush": 0.45}[what]
            if not (_clear_of_path(route, centre, path_clear + radius + 0.3) and _inside_tube(world, centre[0], radius + 0.5)):
                continue
            if what in ("table", "chair"):
                size = rng.uniform(0.7, 1.0) if what == "table" else 0.4
                height = 0.75 if what == "table" else 0.45
                world.add_box(x, y, size, size, h + rng.uniform(0, np.pi), height, style.clutter[rng.integers(len(style.clutter))])
            elif what == "pillar":
                r = rng.uniform(0.22, 0.35)
                world.add_cylinders(centre, r, (0.0, 6.0), (style.pillar,) * 3, (INF_SPLIT, INF_SPLIT), Kind.PILLAR)
            elif what == "tree":
                r = rng.uniform(0.12, 0.25)
                trunk = _shade(style.trunk, rng.uniform(0.85, 1.15))
                world.add_cylinders(centre, r, (0.0, rng.uniform(3.0, 5.0)), (trunk,) * 3, (INF_SPLIT,) * 2, Kind.TREE)
            else:  # planter / bush
                green = _shade(style.hedge, rng.uniform(1.0, 1.4))
                world.add_cylinders(centre, rng.uniform(0.3, 0.45), (0.0, rng.uniform(0.5, 0.9)), (green,) * 3, (INF_SPLIT,) * 2, Kind.BUSH)
        if spec.kind == "park":  # trees beyond the hedges give the horizon depth
            for _ in range(int((s1 - s0) / 4)):
                s = rng.uniform(s0, s1)
                side = rng.choice([-1.0, 1.0])
                x, y, _ = route.pose_at(s, side * rng.uniform(10.5, 18.0))
                outside.append((x, y, rng.uniform(0.15, 0.35), rng.uniform(3.5, 6.0)))
    for x, y, r, height in outside:
        if _clear_of_path(route, np.array([[x, y]]), 10.0):
            trunk = _shade(style.trunk, rng.uniform(0.85, 1.15))
            world.add_cylinders([x, y], r, (0.0, height), (trunk,) * 3, (INF_SPLIT,) * 2, Kind.TREE)


def _build_floor(route: Route, res: float = 0.05) -> FloorMap:
    margin = 20.0
    lo = route.pts.min(axis=0) - margin
    hi = route.pts.max(axis=0) + margin
    shape = (int(np.ceil((hi[1] - lo[1]) / res)), int(np.ceil((hi[0] - lo[0]) / res)))
    material = np.zeros(shape, np.uint8)
    # cv2 draws with 4 fractional bits of sub-pixel precision
    px = np.round((route.pts - lo) / res * 16).astype(np.int32)
    mat = {0: FloorMap.TILE, 1: FloorMap.PAVING, 2: FloorMap.GRASS}
    for i0, i1 in _runs(route.seg):
        kind = KIND_ID[route.segments[int(route.seg[i0])].kind]
        thick = int(round(2 * route.half_width[i0] / res))
        cv2.polylines(material, [px[i0 : i1 + 1]], False, int(mat[kind]), thickness=thick, lineType=cv2.LINE_8, shift=4)
    cv2.polylines(material, [px], False, FloorMap.PATH, thickness=int(round(2 * PATH_HALF_WIDTH / res)), lineType=cv2.LINE_8, shift=4)
    return FloorMap(origin=lo, res=res, material=material)
