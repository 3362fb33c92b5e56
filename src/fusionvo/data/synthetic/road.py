"""The road: a smooth centre-line curve with lanes, kerbs and a gently sloping terrain.

World frame (the scene's): KITTI-like, x right, y down, z forward at the start; heading psi turns
the forward direction (sin psi, 0, cos psi) towards +x (right) for psi > 0. Terrain height above the
reference plane is H(x, z); the road surface is y = -H(x, z), the raised sidewalk is ``kerb_height``
above it. Lateral coordinate d is positive to the right of the centre line.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np

F32 = np.float32
TABLE_STEP = 0.25  # metres between centre-line samples
GRID_CELL = 1.0  # metres per cell of the nearest-arc-length lookup grid
GRID_REACH = 40.0  # metres either side of the centre line the lookup grid covers
TILE_BITS = 5
TILE = 1 << TILE_BITS  # cells per side of a lookup-grid tile
DENSE_GRID_CELLS = 1 << 22  # up to this many cells (16 MB) the renderer reads a dense copy of the grid


@dataclass
class Terrain:
    """Terrain height H(x, z) = sum_k a_k sin(kx_k x + kz_k z + phi_k) (metres up), gentle slopes."""

    amplitude: np.ndarray  # (K,)
    kx: np.ndarray  # (K,) rad/m
    kz: np.ndarray  # (K,)
    phase: np.ndarray  # (K,)

    @cached_property
    def _terms(self) -> list[tuple[float, float, float, float]]:
        # Python floats keep float32 inputs float32 (NumPy scalars would promote to float64).
        return [tuple(float(v) for v in term) for term in zip(self.amplitude, self.kx, self.kz, self.phase)]

    def height(self, x: np.ndarray, z: np.ndarray) -> np.ndarray:
        h = np.zeros(np.broadcast(x, z).shape, dtype=np.result_type(x, z))
        for a, kx, kz, p in self._terms:
            h += a * np.sin(kx * x + kz * z + p)
        return h

    def height_and_gradient(self, x: np.ndarray, z: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """H, dH/dx, dH/dz at (x, z)."""
        shape = np.broadcast(x, z).shape
        dtype = np.result_type(x, z)
        h, hx, hz = (np.zeros(shape, dtype=dtype) for _ in range(3))
        for a, kx, kz, p in self._terms:
            arg = kx * x + kz * z + p
            h += a * np.sin(arg)
            c = a * np.cos(arg)
            hx += kx * c
            hz += kz * c
        return h, hx, hz


def random_terrain(rng: np.random.Generator, max_slope: float = 0.035) -> Terrain:
    """A few long-wavelength undulations whose summed slope stays below ``max_slope``."""
    k = 3
    wavelength = rng.uniform(180.0, 450.0, k)
    direction = rng.uniform(0, 2 * np.pi, k)
    slope_share = rng.dirichlet(np.ones(k)) * max_slope * rng.uniform(0.3, 1.0)
    wavenumber = 2 * np.pi / wavelength
    amplitude = slope_share / wavenumber
    return Terrain(
        amplitude=amplitude,
        kx=wavenumber * np.sin(direction),
        kz=wavenumber * np.cos(direction),
        phase=rng.uniform(0, 2 * np.pi, k),
    )


@dataclass
class Road:
    """Centre line tabulated every TABLE_STEP metres of arc length s from ``s0``, plus cross-section."""

    s0: float
    x: np.ndarray  # (N,) centre-line x
    z: np.ndarray  # (N,) centre-line z
    heading: np.ndarray  # (N,) psi, radians
    curvature: np.ndarray  # (N,) dpsi/ds, 1/m (positive = turning right)
    half_width: float  # kerb at |d| = half_width
    lane_width: float
    sidewalk_width: float
    kerb_height: float
    terrain: Terrain
    # Nearest-arc-length lookup grid over the road's surroundings (NaN far from the road), stored
    # sparsely as TILE x TILE cell tiles: ``tile_of[tx, tz]`` indexes ``tiles`` (-1 = no road nearby).
    grid_origin: tuple[float, float] = (0.0, 0.0)
    tile_of: np.ndarray | None = None
    tiles: np.ndarray | None = None

    def __post_init__(self) -> None:
        # float32 copies for the per-pixel queries of the renderer, one row per table (x, z, heading,
        # curvature) so that one gather serves all four.
        self._table32 = np.stack([a.astype(F32) for a in (self.x, self.z, self.heading, self.curvature)])

    @property
    def length(self) -> float:
        return (len(self.x) - 1) * TABLE_STEP

    @property
    def s_end(self) -> float:
        return self.s0 + self.length

    def _lookup(self, table: np.ndarray, s: np.ndarray) -> np.ndarray:
        return self._lookup_many((table,), s)[0]

    def _lookup_many(self, tables: tuple[np.ndarray, ...], s: np.ndarray) -> list[np.ndarray]:
        """Linear interpolation of several tables at arc lengths s (index computed once)."""
        pos = np.clip((s - self.s0) * (1.0 / TABLE_STEP), 0.0, len(tables[0]) - 1.001)
        i = pos.astype(np.int32)
        i1 = i + 1
        f = (pos - i).astype(tables[0].dtype)
        g = 1 - f
        return [np.take(t, i) * g + np.take(t, i1) * f for t in tables]

    def _lookup32(self, s: np.ndarray, rows: int) -> np.ndarray:
        """``_lookup_many`` of the first ``rows`` float32 tables at float32 ``s`` (n,): (rows, n), same bits.

        The fraction is formed in float32: ``pos - i`` is exact in either precision.
        """
        pos = np.clip((s - self.s0) * (1.0 / TABLE_STEP), 0.0, self._table32.shape[1] - 1.001)
        i = pos.astype(np.intp)  # native index type: np.take converts nothing; in range by the clip
        f = pos - i.astype(F32)
        table = self._table32[:rows]
        return np.take(table, i, axis=1, mode="clip") * (1 - f) + np.take(table, i + 1, axis=1, mode="clip") * f

    def frame_at(self, s: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Centre point (x, z), heading and curvature at arc length s (any shape)."""
        cx, cz, psi, kappa = self._lookup_many((self.x, self.z, self.heading, self.curvature), s)
        return cx, cz, psi, kappa

    def point(self, s: np.ndarray, d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """World (x, z) of road coordinates (s, d)."""
        cx, cz, psi, _ = self.frame_at(s)
        return cx + d * np.cos(psi), cz - d * np.sin(psi)

    def road_coords(self, x: np.ndarray, z: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Arc length s and signed lateral offset d of world points; ``near`` is False far from the road.

        A pure function of (x, z): the start value comes from a fixed world grid, then two Newton
        steps on the closest-point condition (p - C(s)) . T(s) = 0.
        """
        s = self._grid_lookup(x, z)
        near = np.isfinite(s)
        s = np.where(near, s, F32(self.s0))
        for _ in range(2):
            cx, cz, psi, kappa = self._lookup32(s, 4)
            sin, cos = np.sin(psi), np.cos(psi)
            dx, dz = x - cx, z - cz
            along = dx * sin + dz * cos
            d = dx * cos - dz * sin
            s = s + along / np.maximum(1 - kappa * d, F32(0.2))
        s = np.clip(s, F32(self.s0), F32(self.s_end))
        cx, cz, psi = self._lookup32(s, 3)
        d = (x - cx) * np.cos(psi) - (z - cz) * np.sin(psi)
        return s.astype(F32, copy=False), d.astype(F32, copy=False), near

    @cached_property
    def _dense_grid(self) -> np.ndarray | None:
        """The tiled grid as one (NX + 2, NZ + 2) float32 array with a NaN border (cell (gx, gz) at
        [gx + 1, gz + 1]), built on first use; None where that would be large (very long roads)."""
        ntx, ntz = self.tile_of.shape
        if ntx * ntz * TILE * TILE > DENSE_GRID_CELLS:
            return None
        cells = np.where((self.tile_of >= 0)[:, :, None, None], self.tiles[np.maximum(self.tile_of, 0)],
                         np.float32(np.nan))  # (ntx, ntz, TILE, TILE)
        dense = np.full((ntx * TILE + 2, ntz * TILE + 2), np.nan, dtype=np.float32)
        dense[1:-1, 1:-1] = cells.transpose(0, 2, 1, 3).reshape(ntx * TILE, ntz * TILE)
        return dense

    def _grid_lookup(self, x: np.ndarray, z: np.ndarray) -> np.ndarray:
        """Start arc length for (x, z) from the tiled grid; NaN far from the road."""
        assert self.tile_of is not None and self.tiles is not None, "build_lookup_grid() first"
        ntx, ntz = self.tile_of.shape
        # Clipping to the grid's margin cells (which are NaN: far from the road) keeps indices valid.
        gx = np.clip(np.floor((x - self.grid_origin[0]) * (1.0 / GRID_CELL)), -1, ntx * TILE)
        gz = np.clip(np.floor((z - self.grid_origin[1]) * (1.0 / GRID_CELL)), -1, ntz * TILE)
        dense = self._dense_grid
        if dense is not None:
            # The same cells read from the dense copy: the margin cells are its NaN border. The integer
            # clip only catches NaN coordinates (whose cast is out of range); they read the border too.
            ix = np.clip((gx + 1).astype(np.intp), 0, ntx * TILE + 1)
            iz = np.clip((gz + 1).astype(np.intp), 0, ntz * TILE + 1)
            return np.take(dense.reshape(-1), ix * (ntz * TILE + 2) + iz, mode="clip")
        gx, gz = gx.astype(np.int32), gz.astype(np.int32)
        inside = (gx >= 0) & (gz >= 0) & (gx < ntx * TILE) & (gz < ntz * TILE)
        np.clip(gx, 0, ntx * TILE - 1, out=gx)
        np.clip(gz, 0, ntz * TILE - 1, out=gz)
        tile = np.take(self.tile_of, (gx >> TILE_BITS) * ntz + (gz >> TILE_BITS))
        found = inside & (tile >= 0)
        flat = np.maximum(tile, 0) * (TILE * TILE) + (gx & (TILE - 1)) * TILE + (gz & (TILE - 1))
        return np.where(found, np.take(self.tiles.reshape(-1), flat), np.float32(np.nan)).astype(np.float32)

    def build_lookup_grid(self) -> None:
        """Rasterise, for each world cell near the road, the arc length of the nearest centre-line sample."""
        step = 2  # every 0.5 m of arc length
        sx, sz, psi = self.x[::step], self.z[::step], self.heading[::step]
        s_samples = self.s0 + np.arange(len(sx)) * TABLE_STEP * step
        offsets = np.arange(-GRID_REACH, GRID_REACH + 1e-6, GRID_CELL * 0.5)
        px = sx[:, None] + offsets[None, :] * np.cos(psi)[:, None]
        pz = sz[:, None] - offsets[None, :] * np.sin(psi)[:, None]
        ox, oz = px.min() - 2 * GRID_CELL, pz.min() - 2 * GRID_CELL
        gx = np.floor((px - ox) / GRID_CELL).astype(np.int64).ravel()
        gz = np.floor((pz - oz) / GRID_CELL).astype(np.int64).ravel()
        nz = int(gz.max()) + 1
        cell = gx * nz + gz
        # Distance from the cell centre to each sample's foot point: keep the nearest sample per cell.
        ccx = (gx + 0.5) * GRID_CELL + ox
        ccz = (gz + 0.5) * GRID_CELL + oz
        s_rep = np.repeat(s_samples, len(offsets))
        dist = np.hypot(ccx - np.repeat(sx, len(offsets)), ccz - np.repeat(sz, len(offsets)))
        order = np.lexsort((s_rep, dist, cell))
        cell_sorted = cell[order]
        first = np.ones(len(order), dtype=bool)
        first[1:] = cell_sorted[1:] != cell_sorted[:-1]
        best_cell, best_s = cell_sorted[first], s_rep[order][first]
        bx, bz = best_cell // nz, best_cell % nz
        tile_key = (bx // TILE) * (nz // TILE + 1) + bz // TILE
        used, tile_index = np.unique(tile_key, return_inverse=True)
        ntx, ntz = int(bx.max()) // TILE + 1, nz // TILE + 1
        tile_of = np.full((ntx, ntz), -1, dtype=np.int32)
        tile_of[used // ntz, used % ntz] = np.arange(len(used))
        tiles = np.full((len(used), TILE, TILE), np.nan, dtype=np.float32)
        tiles[tile_index, bx % TILE, bz % TILE] = best_s
        self.grid_origin = (float(ox), float(oz))
        self.tile_of, self.tiles = tile_of, tiles
        self.__dict__.pop("_dense_grid", None)  # rebuilt from these on next use

    def surface_height(self, x: np.ndarray, z: np.ndarray) -> np.ndarray:
        """Road-surface height (metres up) under (x, z)."""
        return self.terrain.height(x, z)


@dataclass
class TurnPlan:
    """A turn: starts at arc length ``start``, spans ``length`` metres, turns by ``angle`` radians."""

    start: float
    length: float
    angle: float


def plan_road(rng: np.random.Generator, length: float, lead_in: float = 60.0) -> tuple[Road, list[TurnPlan]]:
    """A road of ``length`` metres (plus ``lead_in`` behind the start) alternating straights and turns.

    Turns are 30-90 deg left or right with smooth (raised-cosine) curvature, peak radius 15-45 m, and the
    heading stays within +-90 deg of the start heading so the road never folds back onto itself.
    Mild bends (5-20 deg, large radius) break up the straights.
    """
    total = length + lead_in
    n = int(np.ceil(total / TABLE_STEP)) + 1
    s = -lead_in + np.arange(n) * TABLE_STEP
    kappa = np.zeros(n)
    turns: list[TurnPlan] = []
    heading = 0.0
    pos = rng.uniform(15.0, 60.0)
    while pos < length:
        if rng.uniform() < 0.3:
            angle = np.deg2rad(rng.uniform(5.0, 20.0)) * rng.choice([-1.0, 1.0])
            if abs(heading + angle) > np.pi / 2:
                angle = -angle
            radius = rng.uniform(80.0, 200.0)
        else:
            angle = np.deg2rad(rng.uniform(30.0, 90.0))
            sign = rng.choice([-1.0, 1.0])
            # Keep |heading| <= 90 deg: turn back towards the start heading when needed.
            if abs(heading + sign * angle) > np.pi / 2 + 1e-9:
                sign = -sign
            if abs(heading + sign * angle) > np.pi / 2 + 1e-9:
                angle = np.pi / 2 - abs(heading)
            angle *= sign
            radius = rng.uniform(15.0, 45.0)
        seg = max(2.0 * abs(angle) * radius, 8.0)  # raised cosine: peak curvature = 2 angle / seg
        if abs(angle) > 1e-3:
            mask = (s >= pos) & (s < pos + seg)
            phase = (s[mask] - pos) / seg
            kappa[mask] += angle / seg * (1 - np.cos(2 * np.pi * phase))
            turns.append(TurnPlan(start=float(pos), length=float(seg), angle=float(angle)))
            heading += angle
        pos += seg + rng.uniform(30.0, 140.0)
    psi = np.concatenate([[0.0], np.cumsum(0.5 * (kappa[1:] + kappa[:-1]) * TABLE_STEP)])
    # Re-zero heading at s = 0 (the lead-in is straight, so this is a no-op kept for clarity).
    psi -= np.interp(0.0, s, psi)
    dx = np.sin(psi)
    dz = np.cos(psi)
    x = np.concatenate([[0.0], np.cumsum(0.5 * (dx[1:] + dx[:-1]) * TABLE_STEP)])
    z = np.concatenate([[0.0], np.cumsum(0.5 * (dz[1:] + dz[:-1]) * TABLE_STEP)])
    x -= np.interp(0.0, s, x)
    z -= np.interp(0.0, s, z)
    lane = float(rng.uniform(3.0, 3.6))
    parking = float(rng.uniform(1.8, 2.5))
    road = Road(
        s0=float(s[0]),
        x=x,
        z=z,
        heading=psi,
        curvature=kappa,
        half_width=lane + parking,
        lane_width=lane,
        sidewalk_width=float(rng.uniform(2.5, 4.5)),
        kerb_height=float(rng.uniform(0.12, 0.18)),
        terrain=random_terrain(rng),
    )
    road.build_lookup_grid()
    return road, turns
