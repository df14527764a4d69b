"""The world along a trajectory: terrain, static structures and moving agents, as triangle meshes.

The static part (ground, buildings, poles, trees, parked cars, fences, guard rails) is built once
per sequence as one triangle soup with a label (SemanticKITTI ids; falling snow uses WADS's 110)
and a reflectance per triangle, and goes into one open3d ``RaycastingScene``. Moving vehicles
and pedestrians follow their own paths (lanes and sidewalks offset from the ego road) and are
put into a small second scene every frame: building that one costs ~1 ms, against ~10 ms for
rebuilding the whole world (measured, docs/synth.md).

Object placement follows the road: along the part of the ego path that the scanned frames can
see, each side gets the structures of the scene type (urban: building frontage, poles, street
trees, parked cars; suburban: set-back houses, hedges, many trees; open: banks with gaps,
a ditch, guard rails on posts, delineators, utility poles, signs, field fences, tree clusters,
hedgerows, now and then a farm). Nothing is placed on the road corridor of *any* pass of the
trajectory near the region (KITTI drives revisit places).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.spatial import cKDTree

from activelo_dist.data.synth.presets import SceneSpec, TrafficSpec
from activelo_dist.data.synth.trajectory import ArcPath

# SemanticKITTI label ids (and WADS's 110 for active falling snow).
LABELS = {
    "unlabeled": 0, "car": 10, "truck": 18, "person": 30, "road": 40, "sidewalk": 48, "building": 50, "fence": 51,
    "vegetation": 70, "trunk": 71, "terrain": 72, "pole": 80, "moving-car": 252, "moving-person": 254,
    "moving-truck": 258, "snow": 110,
}
DYNAMIC_LABELS = (252, 254, 258)

LANE_HALF_WIDTH = 5.25  # three 3.5 m lanes: ego at 0, same direction at -3.5, oncoming at +3.5
PARKING_LATERAL = 6.6
SIDEWALK_LATERAL = (7.6, 8.1)


# ---------------------------------------------------------------------------------------------
# mesh templates
# ---------------------------------------------------------------------------------------------
def _templates() -> dict[str, tuple[np.ndarray, np.ndarray]]:
    import open3d as o3d

    out = {}
    box = o3d.geometry.TriangleMesh.create_box(1.0, 1.0, 1.0)
    box.translate((-0.5, -0.5, 0.0))  # unit box, base centred on the origin
    cyl = o3d.geometry.TriangleMesh.create_cylinder(radius=1.0, height=1.0, resolution=8, split=1)
    cyl.translate((0.0, 0.0, 0.5))  # base at z = 0
    cone = o3d.geometry.TriangleMesh.create_cone(radius=1.0, height=1.0, resolution=8, split=1)
    sphere = o3d.geometry.TriangleMesh.create_icosahedron(radius=1.0).subdivide_midpoint(1)
    for name, m in (("box", box), ("cylinder", cyl), ("cone", cone), ("sphere", sphere)):
        v = np.asarray(m.vertices, dtype=np.float64)
        if name == "sphere":
            v = v / np.linalg.norm(v, axis=1, keepdims=True)
        out[name] = (v, np.asarray(m.triangles, dtype=np.int64))
    return out


_TEMPLATES: dict | None = None


def templates() -> dict[str, tuple[np.ndarray, np.ndarray]]:
    global _TEMPLATES
    if _TEMPLATES is None:
        _TEMPLATES = _templates()
    return _TEMPLATES


def _rotz(yaw: float) -> np.ndarray:
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


@dataclass
class MeshSoup:
    """Triangles with a label and a reflectance each; appended to, then frozen to arrays."""

    vertices: list[np.ndarray] = field(default_factory=list)
    triangles: list[np.ndarray] = field(default_factory=list)
    labels: list[np.ndarray] = field(default_factory=list)
    albedo: list[np.ndarray] = field(default_factory=list)
    n_vertices: int = 0

    def add(self, V: np.ndarray, F: np.ndarray, label: int, albedo: float | np.ndarray) -> None:
        self.vertices.append(np.asarray(V, dtype=np.float64))
        self.triangles.append(np.asarray(F, dtype=np.int64) + self.n_vertices)
        self.labels.append(np.full(len(F), label, dtype=np.uint32))
        self.albedo.append(np.broadcast_to(np.asarray(albedo, dtype=np.float32), (len(F),)).copy())
        self.n_vertices += len(V)

    def add_template(self, name: str, scale, yaw: float, origin, label: int, albedo: float) -> None:
        V, F = templates()[name]
        V = (V * np.asarray(scale, dtype=np.float64)) @ _rotz(yaw).T + np.asarray(origin, dtype=np.float64)
        self.add(V, F, label, albedo)

    def arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        if not self.vertices:
            return (np.zeros((0, 3)), np.zeros((0, 3), dtype=np.int64), np.zeros(0, dtype=np.uint32),
                    np.zeros(0, dtype=np.float32))
        return (np.concatenate(self.vertices), np.concatenate(self.triangles), np.concatenate(self.labels),
                np.concatenate(self.albedo))


# ---------------------------------------------------------------------------------------------
# terrain
# ---------------------------------------------------------------------------------------------
class Terrain:
    """Smooth ground h(x, y): a sum of 4 long plane waves whose grades add up to <= max_grade.

    Defined everywhere (a KITTI replay spans kilometres); the mesh adds vertex roughness.
    """

    def __init__(self, rng: np.random.Generator, max_grade: float, roughness_m: float, n_waves: int = 4):
        lam = np.exp(rng.uniform(np.log(80.0), np.log(800.0), n_waves))  # wavelengths (m)
        theta = rng.uniform(0.0, 2 * np.pi, n_waves)
        grade = max_grade / n_waves * rng.uniform(0.5, 1.0, n_waves)
        self.amp = grade * lam / (2 * np.pi)  # peak grade of A sin(2 pi x / lam) is 2 pi A / lam
        self.k = (2 * np.pi / lam)[:, None] * np.stack([np.cos(theta), np.sin(theta)], axis=1)  # [K, 2]
        self.phase = rng.uniform(0.0, 2 * np.pi, n_waves)
        self.roughness_m = float(roughness_m)

    def height(self, xy: np.ndarray) -> np.ndarray:
        arg = np.asarray(xy)[..., :2] @ self.k.T + self.phase
        return np.sin(arg) @ self.amp

    def gradient(self, xy: np.ndarray) -> np.ndarray:
        arg = np.asarray(xy)[..., :2] @ self.k.T + self.phase
        return (np.cos(arg) * self.amp) @ self.k

    def mesh(self, bounds: tuple[float, float, float, float], spacing: float, road_dist_fn,
             rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Grid mesh over ``bounds = (x0, y0, x1, y1)``. ``-> V [n,3], F [m,3], road distance per triangle``."""
        x0, y0, x1, y1 = bounds
        xs = np.arange(x0, x1 + spacing, spacing)
        ys = np.arange(y0, y1 + spacing, spacing)
        X, Y = np.meshgrid(xs, ys, indexing="ij")
        xy = np.stack([X.ravel(), Y.ravel()], axis=1)
        dist = road_dist_fn(xy)
        sigma = np.where(dist < LANE_HALF_WIDTH, 0.5, 2.0) * self.roughness_m
        Z = self.height(xy) + rng.normal(0.0, 1.0, len(xy)) * sigma
        V = np.column_stack([xy, Z])
        nx, ny = len(xs), len(ys)
        idx = np.arange(nx * ny).reshape(nx, ny)
        a, b = idx[:-1, :-1].ravel(), idx[1:, :-1].ravel()
        c, d = idx[1:, 1:].ravel(), idx[:-1, 1:].ravel()
        F = np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)])
        centroid = V[F].mean(axis=1)
        return V, F, road_dist_fn(centroid[:, :2])


# ---------------------------------------------------------------------------------------------
# the static world
# ---------------------------------------------------------------------------------------------
@dataclass
class StaticWorld:
    vertices: np.ndarray  # [n, 3] float64
    triangles: np.ndarray  # [m, 3] int64
    labels: np.ndarray  # [m] uint32
    albedo: np.ndarray  # [m] float32
    n_objects: int


def _along(rng: np.random.Generator, s0: float, s1: float, gap: tuple[float, float], p: float):
    """Arc lengths of candidate objects: gaps uniform in ``gap``, each kept with probability p."""
    s = s0 + rng.uniform(0.0, gap[1])
    while s < s1:
        if rng.uniform() < p:
            yield s
        s += rng.uniform(*gap)


class _Placer:
    """Puts objects beside the road, refusing any footprint that reaches into a road corridor."""

    def __init__(self, path: ArcPath, corridor: cKDTree, terrain: Terrain, soup: MeshSoup, bounds, drop=None):
        self.path, self.corridor, self.terrain, self.soup = path, corridor, terrain, soup
        self.bounds = bounds
        self.drop = drop  # xy -> how far the ground mesh lies below the smooth terrain (a ditch)
        self.n = 0

    def ground(self, xy: np.ndarray) -> np.ndarray:
        h = self.terrain.height(xy)
        return h - self.drop(xy) if self.drop is not None else h

    def _frame(self, s: float, lateral: float):
        xy = self.path.offset(np.array([s]), np.array([lateral]))[0]
        return xy, float(self.path.heading(np.array([s]))[0])

    def _clear(self, pts: np.ndarray, clearance: float) -> bool:
        x0, y0, x1, y1 = self.bounds
        c = pts.mean(axis=0)
        if not (x0 <= c[0] <= x1 and y0 <= c[1] <= y1):
            return False
        d, _ = self.corridor.query(pts)
        return bool(np.min(d) >= clearance)

    def box(self, s, lateral, size, label, albedo, clearance, yaw_jitter=0.0, rng=None, sink=0.5, lift=None) -> bool:
        """A box of ``size = (along, across, height)`` whose near face is ``lateral`` from the path.

        ``lift``: the box floats this high above the ground (a rail, a sign plate, a cross-arm)
        instead of standing on it sunk by ``sink``."""
        L, W, H = size
        side = np.sign(lateral) if lateral != 0 else 1.0
        xy, yaw = self._frame(s, lateral + side * W / 2)
        if rng is not None and yaw_jitter:
            yaw += rng.uniform(-yaw_jitter, yaw_jitter)
        R = _rotz(yaw)[:2, :2]
        corners = np.array([[u * L / 2, v * W / 2] for u in (-1, 0, 1) for v in (-1, 0, 1)]) @ R.T + xy
        if not self._clear(corners, clearance):
            return False
        if lift is not None:
            z0, sink = float(self.ground(xy[None])[0]) + lift, 0.0
        else:
            z0 = float(self.ground(corners).min()) - sink
        self.soup.add_template("box", (L, W, H + sink), yaw, (xy[0], xy[1], z0), label, albedo)
        self.n += 1
        return True

    def pole(self, s, lateral, radius, height, albedo, clearance) -> bool:
        xy, _ = self._frame(s, lateral)
        if not self._clear(xy[None], clearance):
            return False
        z0 = float(self.ground(xy[None])[0]) - 0.3
        self.soup.add_template("cylinder", (radius, radius, height + 0.3), 0.0, (xy[0], xy[1], z0), LABELS["pole"], albedo)
        self.n += 1
        return True

    def tree(self, s, lateral, rng, clearance) -> bool:
        xy, _ = self._frame(s, lateral)
        if not self._clear(xy[None], clearance):
            return False
        z0 = float(self.ground(xy[None])[0]) - 0.3
        trunk_r, trunk_h = rng.uniform(0.12, 0.3), rng.uniform(1.8, 3.5)
        self.soup.add_template("cylinder", (trunk_r, trunk_r, trunk_h + 0.3), 0.0, (xy[0], xy[1], z0),
                               LABELS["trunk"], rng.uniform(0.25, 0.4))
        top = z0 + 0.3 + trunk_h
        if rng.uniform() < 0.7:  # broadleaf: a sphere crown
            r = rng.uniform(1.4, 3.0)
            self.soup.add_template("sphere", (r, r, r * rng.uniform(0.8, 1.2)), rng.uniform(0, 2 * np.pi),
                                   (xy[0], xy[1], top + 0.6 * r), LABELS["vegetation"], rng.uniform(0.45, 0.7))
        else:  # conifer: a cone
            r, h = rng.uniform(1.2, 2.5), rng.uniform(4.0, 9.0)
            self.soup.add_template("cone", (r, r, h), rng.uniform(0, 2 * np.pi), (xy[0], xy[1], top - 1.0),
                                   LABELS["vegetation"], rng.uniform(0.45, 0.7))
        self.n += 1
        return True

    def parked_car(self, s, lateral, rng, clearance) -> bool:
        xy, yaw = self._frame(s, lateral)
        R = _rotz(yaw)[:2, :2]
        corners = np.array([[u * 2.3, v * 0.95] for u in (-1, 1) for v in (-1, 1)]) @ R.T + xy
        if not self._clear(corners, clearance):
            return False
        z0 = float(self.ground(xy[None])[0])
        for V, F in vehicle_parts(rng.uniform() < 0.15, rng):
            self.soup.add((V @ _rotz(yaw).T) + [xy[0], xy[1], z0], F, LABELS["car"], rng.uniform(0.2, 0.8))
        self.n += 1
        return True


def vehicle_parts(van: bool, rng: np.random.Generator) -> list[tuple[np.ndarray, np.ndarray]]:
    """Local meshes (x forward, base at z = 0) of a car (body + cabin) or a van."""
    Vb, Fb = templates()["box"]
    if van:
        L, W, H = rng.uniform(5.0, 6.5), rng.uniform(1.9, 2.2), rng.uniform(2.0, 2.6)
        return [(Vb * [L, W, H - 0.3] + [0, 0, 0.3], Fb)]
    L, W = rng.uniform(4.0, 4.9), rng.uniform(1.7, 1.9)
    body = (Vb * [L, W, 0.8] + [0, 0, 0.25], Fb)
    cabin = (Vb * [L * 0.55, W * 0.9, 0.55] + [-0.05 * L, 0, 1.05], Fb)
    return [body, cabin]


def build_static_world(scene: SceneSpec, path: ArcPath, s_range: tuple[float, float], bounds, corridor: cKDTree,
                       terrain: Terrain, rng: np.random.Generator, snowy: bool = False) -> StaticWorld:
    """Ground mesh over ``bounds`` plus the scene type's structures along ``s_range`` of the path.

    ``snowy``: the banks beside an open road are ploughed snow (bright) rather than earth berms.
    """
    soup = MeshSoup()

    def road_dist(xy):
        return corridor.query(xy)[0]

    # Ground: road, sidewalk and terrain triangles with their own reflectance (905 nm).
    V, F, dist = terrain.mesh(bounds, scene.ground_spacing_m, road_dist, rng)
    drop = None
    if scene.scene_type == "open":  # a ditch behind the road edge (shoulder, then a drainage ditch)
        depth, centre, half = rng.uniform(0.4, 0.9), rng.uniform(10.0, 12.0), rng.uniform(1.8, 3.0)

        def drop(xy):
            u = (road_dist(np.asarray(xy)[:, :2]) - centre) / half
            return depth * np.where(np.abs(u) < 1.0, 0.5 * (1.0 + np.cos(np.pi * u)), 0.0)

        V = V.copy()
        V[:, 2] -= drop(V)
    has_sidewalk = scene.scene_type != "open"
    label = np.where(dist < LANE_HALF_WIDTH, LABELS["road"],
                     np.where(has_sidewalk & (dist < 9.0), LABELS["sidewalk"], LABELS["terrain"])).astype(np.uint32)
    albedo = np.where(label == LABELS["road"], rng.uniform(0.08, 0.14),
                      np.where(label == LABELS["sidewalk"], rng.uniform(0.18, 0.25), 0.0))
    albedo = np.where(label == LABELS["terrain"], rng.uniform(0.2, 0.35, len(F)), albedo).astype(np.float32)
    soup.vertices.append(V)
    soup.triangles.append(F)
    soup.labels.append(label)
    soup.albedo.append(albedo)
    soup.n_vertices = len(V)

    place = _Placer(path, corridor, terrain, soup, bounds, drop)
    s0, s1 = s_range
    dens = scene.density
    utility_side = float(rng.choice([-1.0, 1.0]))
    for side in (-1.0, 1.0):
        if scene.scene_type == "urban":
            s = s0 + rng.uniform(0, 10)
            while s < s1:  # building frontage, sometimes a second row behind
                L = rng.uniform(8.0, 25.0)
                if rng.uniform() < min(1.0, 0.85 * dens):
                    setback = rng.uniform(10.0, 13.0)
                    depth = rng.uniform(8.0, 20.0)
                    place.box(s + L / 2, side * setback, (L, depth, rng.uniform(6.0, 25.0)), LABELS["building"],
                              rng.uniform(0.25, 0.6), clearance=9.0)
                    if rng.uniform() < 0.4:
                        place.box(s + L / 2, side * (setback + depth + rng.uniform(5, 15)),
                                  (rng.uniform(10, 30), rng.uniform(10, 20), rng.uniform(8, 30)), LABELS["building"],
                                  rng.uniform(0.25, 0.6), clearance=9.0)
                s += L + rng.uniform(0.0, 4.0)
            for s in _along(rng, s0, s1, (15.0, 30.0), min(1.0, 0.9 * dens)):
                place.pole(s, side * 8.6, rng.uniform(0.1, 0.18), rng.uniform(5.0, 8.0), rng.uniform(0.3, 0.5), 8.0)
            for s in _along(rng, s0, s1, (8.0, 20.0), min(1.0, 0.35 * dens)):
                place.tree(s, side * 9.0, rng, 8.3)
            for s in _along(rng, s0, s1, (5.5, 8.0), min(1.0, 0.5 * dens)):
                place.parked_car(s, side * PARKING_LATERAL, rng, 5.6)
        elif scene.scene_type == "suburban":
            s = s0 + rng.uniform(0, 15)
            while s < s1:
                L = rng.uniform(8.0, 14.0)
                if rng.uniform() < min(1.0, 0.7 * dens):
                    place.box(s + L / 2, side * rng.uniform(14.0, 24.0), (L, rng.uniform(8.0, 12.0), rng.uniform(4.0, 9.0)),
                              LABELS["building"], rng.uniform(0.25, 0.6), clearance=12.0, yaw_jitter=0.15, rng=rng)
                s += L + rng.uniform(6.0, 25.0)
            for s in _along(rng, s0, s1, (20.0, 20.0), min(1.0, 0.4 * dens)):  # hedges and fences, 20 m pieces
                hedge = rng.uniform() < 0.5
                place.box(s + 10.0, side * 11.5, (20.0, rng.uniform(0.3, 1.0), rng.uniform(1.0, 1.8)),
                          LABELS["vegetation"] if hedge else LABELS["fence"], 0.55 if hedge else 0.4, clearance=10.5,
                          sink=0.2)
            for s in _along(rng, s0, s1, (5.0, 15.0), min(1.0, 0.7 * dens)):
                place.tree(s, side * rng.uniform(9.0, 20.0), rng, 8.3)
            for s in _along(rng, s0, s1, (25.0, 40.0), min(1.0, 0.9 * dens)):
                place.pole(s, side * 8.6, rng.uniform(0.1, 0.16), rng.uniform(5.0, 8.0), rng.uniform(0.3, 0.5), 8.0)
            for s in _along(rng, s0, s1, (6.0, 12.0), min(1.0, 0.25 * dens)):
                place.parked_car(s, side * PARKING_LATERAL, rng, 5.6)
        else:  # open road: sparse, but real open roads have edges, banks, posts and field boundaries
            _open_side(place, rng, s0, s1, side, dens, snowy, utility=(side == utility_side))
    V, F, labels, A = soup.arrays()
    return StaticWorld(V, F, labels, A, place.n)


def _open_side(place: _Placer, rng: np.random.Generator, s0: float, s1: float, side: float, dens: float,
               snowy: bool, utility: bool) -> None:
    """One side of an open road: guard rails on posts, snow banks or earth berms with gaps, delineator
    posts, utility poles, signs, fences on posts, tree clusters, hedgerows and now and then a farm.

    The banks vary in height and offset along the road and stop at driveways and junctions, and
    hedgerows, signs and field fences run across the road too, so that a scan constrains motion
    along the road and not only across it (a bare open road is degenerate for registration)."""
    # A sparse (hard) sequence thins these only half as much as its density says: a road edge
    # without posts, banks or boundaries is not a harder road but a degenerate one.
    dens = dens if dens >= 1.0 else 0.5 * (1.0 + dens)
    p = lambda base: min(1.0, base * dens)  # noqa: E731
    # Guard rails: 40-120 m runs, a 0.3 m beam at 0.45-0.8 m on posts every 2 m.
    rails: list[tuple[float, float]] = []
    for s in _along(rng, s0, s1, (80.0, 200.0), p(0.45)):
        n = int(rng.integers(4, 13))
        for k in range(n):
            place.box(s + 10.0 * k + 5.0, side * 6.3, (10.0, 0.12, 0.32), LABELS["fence"], 0.55, clearance=6.0, lift=0.45)
        for k in range(5 * n + 1):
            place.pole(s + 2.0 * k, side * 6.45, 0.06, 0.8, 0.4, 6.0)
        rails.append((s - 3.0, s + 10.0 * n + 3.0))
    # Banks (ploughed snow, or earth berms on a clear day): 2-6 m pieces whose height and offset
    # wander along the road; gaps of 5-15 m every 25-90 m (driveways, field entrances, junctions).
    lat0, h0 = rng.uniform(6.2, 7.2), rng.uniform(0.5, 1.2)
    albedo_lo, albedo_hi = (0.6, 0.85) if snowy else (0.22, 0.38)
    s, next_gap = s0, s0 + rng.uniform(25.0, 90.0)
    while s < s1:
        if s >= next_gap:
            s += rng.uniform(5.0, 15.0)
            next_gap = s + rng.uniform(25.0, 90.0)
            continue
        L = rng.uniform(2.0, 6.0)
        if not any(a <= s + L / 2 <= b for a, b in rails):
            lat = lat0 + 0.6 * np.sin(s / 37.0 + side) + rng.uniform(-0.3, 0.3)
            h = max(0.25, h0 * rng.uniform(0.4, 1.6))
            place.box(s + L / 2, side * lat, (L, rng.uniform(0.8, 2.2), h), LABELS["terrain"],
                      rng.uniform(albedo_lo, albedo_hi), clearance=lat - 0.3, sink=0.3)
        s += L
    # Delineator posts (reflector posts at the edge): every 20-50 m, 1.0-1.2 m.
    for s in _along(rng, s0, s1, (20.0, 50.0), 0.9):
        place.pole(s, side * 5.9, 0.07, rng.uniform(1.0, 1.2), 0.8, 5.6)
    # Utility poles with a cross-arm every 30-60 m on one side; street-light-like posts elsewhere.
    if utility:
        lat = rng.uniform(12.5, 15.0)
        for s in _along(rng, s0, s1, (30.0, 60.0), 0.95):
            h = rng.uniform(8.0, 11.0)
            if place.pole(s, side * lat, rng.uniform(0.12, 0.16), h, rng.uniform(0.3, 0.5), 12.0):
                place.box(s, side * (lat - 1.0), (0.15, 2.0, 0.15), LABELS["pole"], 0.4, clearance=10.0,
                          lift=h - 0.6)
    else:
        for s in _along(rng, s0, s1, (60.0, 120.0), p(0.5)):
            place.pole(s, side * 8.0, rng.uniform(0.08, 0.15), rng.uniform(2.0, 6.0), rng.uniform(0.3, 0.6), 7.5)
    # Signs: a post and a plate facing the traffic, every 60-200 m.
    for s in _along(rng, s0, s1, (60.0, 200.0), p(0.6)):
        lat = rng.uniform(7.0, 8.5)
        if place.pole(s, side * lat, 0.05, 2.6, 0.4, 6.5):
            w = rng.uniform(0.6, 1.2)
            place.box(s, side * (lat - w / 2), (0.05, w, rng.uniform(0.5, 1.0)), LABELS["pole"], 0.8, clearance=6.5,
                      lift=1.8)
    # Field fences on posts: 30-120 m runs 14-22 m out, posts every 3-4 m, one rail; some turn away.
    for s in _along(rng, s0, s1, (60.0, 160.0), p(0.5)):
        lat, n = rng.uniform(14.0, 22.0), int(rng.integers(10, 35))
        step = rng.uniform(3.0, 4.0)
        for k in range(n):
            place.pole(s + step * k, side * lat, 0.07, 1.3, 0.35, 12.0)
        place.box(s + step * (n - 1) / 2, side * lat, (step * (n - 1), 0.05, 0.12), LABELS["fence"], 0.4,
                  clearance=12.0, lift=1.0)
        if rng.uniform() < 0.5:  # field boundary running away from the road
            for k in range(1, int(rng.integers(5, 12))):
                place.pole(s, side * (lat + step * k), 0.07, 1.3, 0.35, 12.0)
    # Tree clusters (3-8 trees) and hedgerows along or across the road.
    for s in _along(rng, s0, s1, (30.0, 90.0), p(0.6)):
        lat = rng.uniform(12.0, 35.0)
        for _ in range(int(rng.integers(3, 9))):
            place.tree(s + rng.uniform(-8.0, 8.0), side * (lat + rng.uniform(-4.0, 4.0)), rng, 10.0)
    for s in _along(rng, s0, s1, (70.0, 180.0), p(0.5)):
        if rng.uniform() < 0.5:  # along the road
            place.box(s + 15.0, side * rng.uniform(16.0, 28.0), (rng.uniform(15.0, 50.0), rng.uniform(1.5, 3.0),
                      rng.uniform(1.5, 3.5)), LABELS["vegetation"], rng.uniform(0.45, 0.65), clearance=14.0, sink=0.3)
        else:  # across, a field boundary
            place.box(s, side * rng.uniform(14.0, 20.0), (rng.uniform(1.5, 3.0), rng.uniform(15.0, 40.0),
                      rng.uniform(1.5, 3.5)), LABELS["vegetation"], rng.uniform(0.45, 0.65), clearance=12.0, sink=0.3)
    # Now and then a farm: a barn and a shed.
    for s in _along(rng, s0, s1, (80.0, 200.0), p(0.4)):
        lat = rng.uniform(22.0, 50.0)
        place.box(s, side * lat, (rng.uniform(12, 30), rng.uniform(8, 20), rng.uniform(4, 10)), LABELS["building"],
                  rng.uniform(0.25, 0.6), clearance=15.0, yaw_jitter=0.4, rng=rng)
        place.box(s + rng.uniform(15.0, 30.0), side * (lat + rng.uniform(-5.0, 10.0)),
                  (rng.uniform(5, 10), rng.uniform(4, 8), rng.uniform(2.5, 4.5)), LABELS["building"],
                  rng.uniform(0.25, 0.6), clearance=15.0, yaw_jitter=0.4, rng=rng)


# ---------------------------------------------------------------------------------------------
# moving agents
# ---------------------------------------------------------------------------------------------
@dataclass
class Agent:
    kind: str  # oncoming | adjacent | follower | pedestrian
    label: int
    albedo: float
    lateral: float
    direction: float  # +1 along the path, -1 against
    s0: float
    speed: float  # m/s (follower: gap oscillation amplitude in m)
    omega: float
    phi: float
    V: np.ndarray  # local vertices [n, 3]
    F: np.ndarray  # [m, 3]


class Traffic:
    """Vehicles and pedestrians moving along lanes/sidewalks of the ego road, each on its own schedule."""

    def __init__(self, spec: TrafficSpec, path: ArcPath, terrain: Terrain, s_ego: np.ndarray, rate_hz: float,
                 s_range: tuple[float, float], highway: bool, rng: np.random.Generator):
        self.path, self.terrain, self.s_ego, self.rate_hz = path, terrain, np.asarray(s_ego), rate_hz
        self.agents: list[Agent] = []
        s0, s1 = s_range
        ego_speed = max(1.0, float((s_ego[-1] - s_ego[0]) / max(len(s_ego) - 1, 1) * rate_hz))
        for _ in range(spec.n_vehicles):
            kind = rng.choice(["oncoming", "adjacent", "follower"], p=[0.45, 0.35, 0.2])
            van = rng.uniform() < 0.2
            parts = vehicle_parts(van, rng)
            V = np.concatenate([p[0] for p in parts])
            F = np.concatenate([parts[0][1]] + [p[1] + sum(len(q[0]) for q in parts[:i]) for i, p in enumerate(parts) if i])
            v_lo, v_hi = (20.0, 32.0) if highway else (5.0, 14.0)
            if kind == "oncoming":
                a = Agent(kind, LABELS["moving-car"], rng.uniform(0.2, 0.8), 3.5, -1.0, rng.uniform(s0 - 20, s1 + 100),
                          rng.uniform(v_lo, v_hi), 0.0, 0.0, V, F)
            elif kind == "adjacent":
                a = Agent(kind, LABELS["moving-car"], rng.uniform(0.2, 0.8), -3.5, 1.0, rng.uniform(s0 - 40, s1 + 40),
                          max(1.0, ego_speed * rng.uniform(0.6, 1.5) + rng.uniform(-2, 2)), 0.0, 0.0, V, F)
            else:  # follower: same lane, keeps a varying gap ahead or behind
                gap = rng.choice([-1.0, 1.0]) * rng.uniform(12.0, 35.0)
                a = Agent(kind, LABELS["moving-car"], rng.uniform(0.2, 0.8), 0.0, 1.0, gap, rng.uniform(0.0, 3.0),
                          rng.uniform(0.2, 0.6), rng.uniform(0, 2 * np.pi), V, F)
            self.agents.append(a)
        Vc, Fc = templates()["cylinder"]
        for _ in range(spec.n_pedestrians):
            h, r = rng.uniform(1.55, 1.9), rng.uniform(0.2, 0.3)
            side = rng.choice([-1.0, 1.0])
            self.agents.append(Agent("pedestrian", LABELS["moving-person"], rng.uniform(0.2, 0.5),
                                     side * rng.uniform(*SIDEWALK_LATERAL), rng.choice([-1.0, 1.0]),
                                     rng.uniform(s0 - 20, s1 + 20), rng.uniform(1.0, 1.6), 0.0, 0.0,
                                     Vc * [r, r, h], Fc))

    def __len__(self) -> int:
        return len(self.agents)

    def states(self, frame: int) -> tuple[np.ndarray, np.ndarray]:
        """Arc length and heading offset (0 or pi) of every agent at ``frame``."""
        t = frame / self.rate_hz
        s = np.empty(len(self.agents))
        flip = np.zeros(len(self.agents))
        ego = float(np.interp(frame, np.arange(len(self.s_ego)), self.s_ego))
        for i, a in enumerate(self.agents):
            if a.kind == "follower":
                s[i] = ego + a.s0 + a.speed * np.sin(a.omega * t + a.phi)
            else:
                s[i] = a.s0 + a.direction * a.speed * t
            flip[i] = np.pi if a.direction < 0 else 0.0
        return s, flip

    def positions(self, frame: int) -> np.ndarray:
        """World xy of every agent at ``frame``. ``-> [n_agents, 2]``."""
        s, _ = self.states(frame)
        return self.path.offset(s, np.array([a.lateral for a in self.agents]))

    def mesh(self, frame: int, near_xy: np.ndarray | None = None, radius: float = np.inf):
        """World triangles of the agents at ``frame`` (only those within ``radius`` of ``near_xy``).

        ``-> (V, F, labels, albedo, first vertex of each agent)`` or None when no agent is near.
        """
        if not self.agents:
            return None
        s, flip = self.states(frame)
        lat = np.array([a.lateral for a in self.agents])
        xy = self.path.offset(s, lat)
        yaw = self.path.heading(s) + flip
        z = self.terrain.height(xy) - 0.05
        Vs, Fs, Ls, As, starts = [], [], [], [], []
        nv = 0
        for i, a in enumerate(self.agents):
            if near_xy is not None and np.hypot(*(xy[i] - near_xy)) > radius:
                continue
            Vs.append(a.V @ _rotz(yaw[i]).T + [xy[i, 0], xy[i, 1], z[i]])
            starts.append(nv)
            Fs.append(a.F + nv)
            Ls.append(np.full(len(a.F), a.label, dtype=np.uint32))
            As.append(np.full(len(a.F), a.albedo, dtype=np.float32))
            nv += len(a.V)
        if not Vs:
            return None
        return np.concatenate(Vs), np.concatenate(Fs), np.concatenate(Ls), np.concatenate(As), np.asarray(starts)
