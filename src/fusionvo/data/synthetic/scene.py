"""Procedural street scene along the road: buildings, parked cars, poles, trees, signs.

Primitives (scene frame, y down): yaw-oriented boxes, vertical cylinders, spheres. Each primitive has a
material ``kind`` and per-object texture parameters stored as arrays, so the shader can gather them per
pixel. Boxes' local frame is Ry(yaw): local x across the road, local z along it.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .road import Road

# Material kinds.
BUILDING, CAR_BODY, CAR_CABIN, POLE, TRUNK, CROWN, SIGN = range(7)
# Facade styles.
BRICK, PLASTER, PANELS, STRIPES = range(4)


@dataclass
class Boxes:
    center: np.ndarray  # (N, 3)
    yaw: np.ndarray  # (N,)
    half: np.ndarray  # (N, 3) half extents in local (x across, y, z along)
    kind: np.ndarray  # (N,) int
    base_y: np.ndarray  # (N,) world y of the ground at the object (facade v = base_y - y)
    colour: np.ndarray  # (N, 3) albedo
    colour2: np.ndarray  # (N, 3) secondary albedo (mortar, trim, window glass tint)
    seed: np.ndarray  # (N,) int texture seed
    style: np.ndarray  # (N,) int facade style
    floor_height: np.ndarray  # (N,)
    window_spacing: np.ndarray  # (N,)
    window_size: np.ndarray  # (N, 2) width, height
    brick_size: np.ndarray  # (N, 2) length, height
    road_side: np.ndarray  # (N,) +1: the road is on the box's local -x side, -1: on +x


@dataclass
class Cylinders:
    center: np.ndarray  # (M, 2) x, z
    radius: np.ndarray  # (M,)
    y_top: np.ndarray  # (M,) (y is down: y_top < y_bottom)
    y_bottom: np.ndarray  # (M,)
    kind: np.ndarray
    colour: np.ndarray  # (M, 3)
    seed: np.ndarray


@dataclass
class Spheres:
    center: np.ndarray  # (K, 3)
    radius: np.ndarray  # (K,)
    kind: np.ndarray
    colour: np.ndarray  # (K, 3)
    seed: np.ndarray


@dataclass
class Scene:
    road: Road
    boxes: Boxes
    cylinders: Cylinders
    spheres: Spheres
    sun: np.ndarray  # (3,) unit vector towards the sun (scene frame, y down)
    sky_seed: int
    ground_seed: int
    repetitive_ranges: list[tuple[float, float]] = field(default_factory=list)

    def in_repetitive(self, s: np.ndarray) -> np.ndarray:
        out = np.zeros(np.shape(s), dtype=bool)
        for a, b in self.repetitive_ranges:
            out |= (s >= a) & (s < b)
        return out


class _Collector:
    """Accumulates primitives as lists of dicts, then stacks them into arrays."""

    def __init__(self) -> None:
        self.boxes: list[dict] = []
        self.cylinders: list[dict] = []
        self.spheres: list[dict] = []

    def box(self, **kw) -> None:
        defaults = dict(
            colour2=(0.5, 0.5, 0.5), seed=0, style=0, floor_height=3.0, window_spacing=3.0,
            window_size=(1.2, 1.5), brick_size=(0.25, 0.08), road_side=1.0,
        )
        self.boxes.append({**defaults, **kw})

    def stack(self) -> tuple[Boxes, Cylinders, Spheres]:
        def arr(items: list[dict], key: str, dtype=np.float64, width: int | None = None) -> np.ndarray:
            if not items:
                return np.zeros((0,) if width is None else (0, width), dtype=dtype)
            return np.array([it[key] for it in items], dtype=dtype)

        b, c, s = self.boxes, self.cylinders, self.spheres
        boxes = Boxes(
            center=arr(b, "center", width=3), yaw=arr(b, "yaw"), half=arr(b, "half", width=3),
            kind=arr(b, "kind", np.int64), base_y=arr(b, "base_y"), colour=arr(b, "colour", width=3),
            colour2=arr(b, "colour2", width=3), seed=arr(b, "seed", np.int64), style=arr(b, "style", np.int64),
            floor_height=arr(b, "floor_height"), window_spacing=arr(b, "window_spacing"),
            window_size=arr(b, "window_size", width=2), brick_size=arr(b, "brick_size", width=2),
            road_side=arr(b, "road_side"),
        )
        cyl = Cylinders(
            center=arr(c, "center", width=2), radius=arr(c, "radius"), y_top=arr(c, "y_top"),
            y_bottom=arr(c, "y_bottom"), kind=arr(c, "kind", np.int64), colour=arr(c, "colour", width=3),
            seed=arr(c, "seed", np.int64),
        )
        sph = Spheres(
            center=arr(s, "center", width=3), radius=arr(s, "radius"), kind=arr(s, "kind", np.int64),
            colour=arr(s, "colour", width=3), seed=arr(s, "seed", np.int64),
        )
        return boxes, cyl, sph


WALL_COLOURS = np.array(
    [
        [0.55, 0.25, 0.18], [0.62, 0.36, 0.24], [0.70, 0.62, 0.50], [0.80, 0.76, 0.66], [0.45, 0.45, 0.47],
        [0.66, 0.55, 0.40], [0.38, 0.30, 0.26], [0.75, 0.70, 0.60], [0.52, 0.56, 0.58], [0.72, 0.48, 0.32],
    ]
)
CAR_COLOURS = np.array(
    [[0.6, 0.05, 0.04], [0.08, 0.12, 0.45], [0.75, 0.75, 0.74], [0.08, 0.08, 0.09], [0.85, 0.85, 0.82],
     [0.12, 0.35, 0.15], [0.45, 0.45, 0.48], [0.7, 0.55, 0.1]]
)


def _building_params(rng: np.random.Generator, repetitive: bool = False) -> dict:
    """Random facade parameters; ``repetitive`` ones are strongly periodic (dense window grid, regular wall)."""
    if repetitive:
        style = int(rng.choice([BRICK, PANELS, STRIPES]))
    else:
        style = int(rng.choice([BRICK, PLASTER, PANELS, STRIPES], p=[0.4, 0.35, 0.15, 0.1]))
    colour = WALL_COLOURS[rng.integers(len(WALL_COLOURS))] * rng.uniform(0.85, 1.15, 3)
    floor_h = rng.uniform(2.8, 3.6)
    return dict(
        style=style,
        colour=np.clip(colour, 0.05, 0.95),
        colour2=np.clip(rng.uniform(0.55, 0.85) * np.ones(3) + rng.normal(0, 0.04, 3), 0, 1),
        seed=int(rng.integers(1, 2**30)),
        floor_height=floor_h,
        window_spacing=rng.uniform(2.0, 2.6) if repetitive else rng.uniform(2.2, 4.0),
        window_size=(rng.uniform(0.8, 1.5), rng.uniform(1.1, min(1.9, floor_h - 0.9))),
        brick_size=(rng.uniform(0.22, 0.30), rng.uniform(0.065, 0.09)),
        floors=int(rng.integers(2, 8)),
    )


def _ground_y(road: Road, x: float, z: float) -> float:
    return -float(road.terrain.height(np.array(x), np.array(z)))


def _clear_of_road(road: Road, xs: np.ndarray, zs: np.ndarray, min_offset: float) -> bool:
    """Whether every point lies at least ``min_offset`` from the centre line (points far away count as clear)."""
    _, d, near = road.road_coords(xs.astype(np.float32), zs.astype(np.float32))
    return bool(np.all(~near | (np.abs(d) >= min_offset)))


def _owns_spot(road: Road, x: float, z: float, s_expected: float, tolerance: float = 3.0) -> bool:
    """Whether the road part nearest to (x, z) is the one at ``s_expected`` (not another stretch nearby)."""
    s, _, near = road.road_coords(np.array([x], dtype=np.float32), np.array([z], dtype=np.float32))
    return bool(near[0] and abs(float(s[0]) - s_expected) < tolerance)


def _place_buildings(col: _Collector, rng: np.random.Generator, road: Road, s_from: float, s_to: float,
                     repetitive_ranges: list[tuple[float, float]]) -> None:
    min_clear = road.half_width + 0.6 * road.sidewalk_width
    for side in (1.0, -1.0):
        repeat_template = {r: _building_params(rng, repetitive=True) for r in repetitive_ranges}
        repeat_geometry = {r: (rng.uniform(8.0, 14.0), rng.uniform(0.0, 2.0)) for r in repetitive_ranges}
        s = s_from + rng.uniform(0, 5)
        while s < s_to:
            in_rep = [r for r in repetitive_ranges if r[0] <= s < r[1]]
            if in_rep:
                params = dict(repeat_template[in_rep[0]])
                width, setback = repeat_geometry[in_rep[0]]
                gap, depth = 0.0, 10.0
            else:
                params = _building_params(rng)
                if rng.uniform() < 0.15:  # an empty lot: the ground and whatever is behind show through
                    s += rng.uniform(6.0, 20.0)
                    continue
                width = rng.uniform(7.0, 22.0)
                setback = rng.uniform(0.0, 1.0) if rng.uniform() < 0.5 else rng.uniform(1.0, 7.0)
                gap = 0.0 if rng.uniform() < 0.5 else rng.uniform(1.0, 6.0)
                depth = rng.uniform(8.0, 16.0)
            placed = False
            for w in (width, width * 0.5):
                s_mid = s + 0.5 * w
                cx, cz, psi, _ = (float(v) for v in road.frame_at(np.array(s_mid)))
                front = road.half_width + road.sidewalk_width + setback
                nx, nz = np.cos(psi), -np.sin(psi)
                tx, tz = np.sin(psi), np.cos(psi)
                mid_d = side * (front + 0.5 * depth)
                bx, bz = cx + mid_d * nx, cz + mid_d * nz
                # A 3 x 5 grid over the footprint must stay off every stretch of road.
                grid_d, grid_t = np.meshgrid(front + depth * np.linspace(0, 1, 3), w * np.linspace(-0.5, 0.5, 5))
                xs = cx + side * grid_d.ravel() * nx + grid_t.ravel() * tx
                zs = cz + side * grid_d.ravel() * nz + grid_t.ravel() * tz
                if not _clear_of_road(road, xs, zs, min_clear):
                    continue
                height = params["floors"] * params["floor_height"] + rng.uniform(0.3, 1.2)
                gy = _ground_y(road, cx + side * front * nx, cz + side * front * nz)
                below = 3.0  # boxes reach below the (sloping) ground so no gap shows at the base
                col.box(
                    center=(bx, gy + 0.5 * (below - height), bz), yaw=psi,
                    half=(0.5 * depth, 0.5 * (height + below), 0.5 * w), kind=BUILDING, base_y=gy,
                    road_side=side,
                    **{k: v for k, v in params.items() if k != "floors"},
                )
                s += w + gap
                placed = True
                break
            if not placed:
                s += 0.5 * width


def _place_street_furniture(col: _Collector, rng: np.random.Generator, road: Road, s_from: float, s_to: float) -> None:
    for side in (1.0, -1.0):
        # Parked cars in the parking lane, not in tight curves.
        s = s_from + rng.uniform(0, 10)
        while s < s_to:
            length = rng.uniform(3.8, 4.8)
            s_mid = s + 0.5 * length
            cx, cz, psi, kappa = (float(v) for v in road.frame_at(np.array(s_mid)))
            d = side * (road.half_width - rng.uniform(0.95, 1.25))
            x, z = cx + d * np.cos(psi), cz - d * np.sin(psi)
            if abs(kappa) < 1 / 70 and rng.uniform() < 0.7 and _owns_spot(road, x, z, s_mid):
                gy = _ground_y(road, x, z)
                yaw = psi + rng.normal(0, 0.02)
                colour = np.clip(CAR_COLOURS[rng.integers(len(CAR_COLOURS))] * rng.uniform(0.85, 1.1), 0, 1)
                seed = int(rng.integers(1, 2**30))
                width = rng.uniform(1.7, 1.9)
                body_h = rng.uniform(0.85, 1.0)
                col.box(center=(x, gy - 0.5 * body_h + 0.05, z), yaw=yaw, half=(0.5 * width, 0.5 * body_h, 0.5 * length),
                        kind=CAR_BODY, base_y=gy, colour=colour, seed=seed, road_side=side)
                cabin = length * rng.uniform(0.45, 0.55)
                offset = rng.uniform(-0.12, 0.02) * length
                cabin_h = rng.uniform(0.42, 0.52)
                col.box(center=(x + offset * np.sin(yaw), gy - body_h + 0.05 - 0.5 * cabin_h, z + offset * np.cos(yaw)),
                        yaw=yaw, half=(0.42 * width, 0.5 * cabin_h, 0.5 * cabin), kind=CAR_CABIN, base_y=gy,
                        colour=colour, colour2=(0.07, 0.09, 0.12), seed=seed, road_side=side)
            s += length + rng.uniform(0.8, 4.0) + (rng.uniform(5, 25) if rng.uniform() < 0.25 else 0.0)
        # Poles (street lights) with an occasional sign, trees between them.
        s = s_from + rng.uniform(0, 15)
        while s < s_to:
            cx, cz, psi, _ = (float(v) for v in road.frame_at(np.array(s)))
            d = side * (road.half_width + 0.45)
            x, z = cx + d * np.cos(psi), cz - d * np.sin(psi)
            gy = _ground_y(road, x, z) - road.kerb_height
            height = rng.uniform(4.0, 8.0)
            if not _owns_spot(road, x, z, s):
                s += rng.uniform(15.0, 35.0)
                continue
            col.cylinders.append(dict(center=(x, z), radius=rng.uniform(0.07, 0.12), y_top=gy - height,
                                      y_bottom=gy + 0.5, kind=POLE, colour=np.full(3, rng.uniform(0.3, 0.6)),
                                      seed=int(rng.integers(1, 2**30))))
            if rng.uniform() < 0.35:
                plate = rng.uniform(0.5, 0.8)
                col.box(center=(x - side * 0.02 * np.cos(psi), gy - rng.uniform(2.2, 2.8), z), yaw=psi,
                        half=(0.5 * plate, 0.5 * plate, 0.025), kind=SIGN, base_y=gy,
                        colour=[(0.8, 0.1, 0.1), (0.1, 0.25, 0.7), (0.85, 0.7, 0.1)][rng.integers(3)],
                        colour2=(0.92, 0.92, 0.9), seed=int(rng.integers(1, 2**30)), road_side=side)
            s += rng.uniform(15.0, 35.0)
        s = s_from + rng.uniform(0, 10)
        while s < s_to:
            cx, cz, psi, _ = (float(v) for v in road.frame_at(np.array(s)))
            d = side * (road.half_width + rng.uniform(0.55, 0.8) * road.sidewalk_width)
            x, z = cx + d * np.cos(psi), cz - d * np.sin(psi)
            gy = _ground_y(road, x, z) - road.kerb_height
            trunk_h = rng.uniform(2.0, 3.2)
            crown = rng.uniform(1.3, 2.4)
            if rng.uniform() < 0.6 and _owns_spot(road, x, z, s):
                col.cylinders.append(dict(center=(x, z), radius=rng.uniform(0.12, 0.22), y_top=gy - trunk_h - crown,
                                          y_bottom=gy + 0.5, kind=TRUNK,
                                          colour=np.array([0.30, 0.22, 0.15]) * rng.uniform(0.8, 1.2),
                                          seed=int(rng.integers(1, 2**30))))
                col.spheres.append(dict(center=(x, gy - trunk_h - 0.8 * crown, z), radius=crown, kind=CROWN,
                                        colour=np.array([0.18, 0.35, 0.12]) * rng.uniform(0.7, 1.3, 3),
                                        seed=int(rng.integers(1, 2**30))))
            s += rng.uniform(7.0, 18.0)


def build_scene(rng: np.random.Generator, road: Road, s_from: float, s_to: float,
                repetitive_ranges: list[tuple[float, float]] | None = None) -> Scene:
    """Populate the road between arc lengths ``s_from`` and ``s_to`` (metres)."""
    repetitive_ranges = list(repetitive_ranges or [])
    col = _Collector()
    _place_buildings(col, rng, road, s_from, s_to, repetitive_ranges)
    _place_street_furniture(col, rng, road, s_from, s_to)
    boxes, cylinders, spheres = col.stack()
    elevation = np.deg2rad(rng.uniform(30.0, 60.0))
    azimuth = rng.uniform(0, 2 * np.pi)
    sun = np.array([np.cos(elevation) * np.sin(azimuth), -np.sin(elevation), np.cos(elevation) * np.cos(azimuth)])
    return Scene(
        road=road, boxes=boxes, cylinders=cylinders, spheres=spheres, sun=sun,
        sky_seed=int(rng.integers(1, 2**30)), ground_seed=int(rng.integers(1, 2**30)),
        repetitive_ranges=repetitive_ranges,
    )
