"""Ray casting of the street scene: per-pixel nearest hit (z-depth, object, face) for one camera pose.

Rays are cast for every sub-sample of a ``supersample x supersample`` grid per pixel. A ray's direction
in camera coordinates is (x, y, 1), so the ray parameter t of a hit *is* its z-depth. Objects are culled
to the screen rectangle of their (near-plane clipped) bounding box, so a ray is only tested against the
few objects that can cover it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .scene import Scene

F32 = np.float32
NEAR = 0.05
NO_HIT = -1
# Hit surfaces (``surface`` map): ground parts, then primitive types.
SKY, ROAD_SURFACE, SIDEWALK, KERB, BOX, CYLINDER, SPHERE = range(7)

# Edges of a box given as corner indices (corners enumerated as bits x, y, z).
_EDGES = np.array([(a, b) for a in range(8) for b in range(8) if a < b and bin(a ^ b).count("1") == 1])


@dataclass
class HitBuffer:
    """Per-sample ray-cast result; all arrays (Hs, Ws)."""

    t: np.ndarray  # float32 z-depth (inf = sky)
    surface: np.ndarray  # int8, one of SKY .. SPHERE
    index: np.ndarray  # int32 primitive index within its type (-1 for ground/sky)
    face: np.ndarray  # int8 box face: axis * 2 + (outward normal positive)

    def surface_id(self) -> np.ndarray:
        """One int64 per sample naming the surface hit (type, primitive, face): equal ids = one smooth surface."""
        return (self.surface.astype(np.int64) << 40) | (self.index.astype(np.int64) + 1) << 8 | self.face


@dataclass
class Rays:
    """World-space rays of one frame: origin (3,) float64 and direction components (Hs, Ws) float32."""

    origin: np.ndarray
    dx: np.ndarray
    dy: np.ndarray
    dz: np.ndarray


def camera_ray_grid(height: int, width: int, K: np.ndarray, supersample: int) -> np.ndarray:
    """Camera-frame ray directions (x, y, 1) of all sub-samples, (height*ss, width*ss, 3) float64.

    Pixel (i, j) covers [j - 0.5, j + 0.5] x [i - 0.5, i + 0.5] (pixel centres on integer coordinates).
    """
    ss = supersample
    u = (np.arange(width * ss) + 0.5) / ss - 0.5
    v = (np.arange(height * ss) + 0.5) / ss - 0.5
    uu, vv = np.meshgrid(u, v)
    x = (uu - K[0, 2]) / K[0, 0]
    y = (vv - K[1, 2]) / K[1, 1]
    return np.stack([x, y, np.ones_like(x)], -1)


def world_rays(camera_dirs: np.ndarray | tuple[np.ndarray, np.ndarray], pose: np.ndarray) -> Rays:
    """Rotate camera-frame directions (Hs, Ws, 3) by the camera-to-world ``pose`` (4, 4).

    ``camera_dirs`` may also be their (x, y) components already as float32 (Hs, Ws) arrays.
    """
    R = pose[:3, :3].astype(F32)
    if isinstance(camera_dirs, tuple):
        x, y = camera_dirs
    else:
        x, y = camera_dirs[..., 0].astype(F32), camera_dirs[..., 1].astype(F32)
    # Explicit sums rather than a BLAS matmul: no thread-count dependence (camera z is 1).
    d = [R[r, 0] * x + R[r, 1] * y + R[r, 2] for r in range(3)]
    return Rays(origin=pose[:3, 3].copy(), dx=d[0], dy=d[1], dz=d[2])


def _safe_inverse(v: np.ndarray) -> np.ndarray:
    return F32(1.0) / np.where(np.abs(v) < 1e-9, F32(1e-9), v)


GROUND_TOLERANCE = 1e-4  # metres of height residual accepted as a ground hit
GROUND_CHUNK = 32768  # rays solved at a time
RECT_CHUNK = 32768  # rays tested against an object at a time


def _solve_far_ground(terrain, origin: tuple, dx: np.ndarray, dy: np.ndarray, dz: np.ndarray, t: np.ndarray,
                      max_distance: float, offset: float = 0.0) -> np.ndarray:
    """First crossing of rays (n,) with the surface y = -H(x, z) - offset, where plain Newton is slow.

    More Newton steps first; rays still unconverged are bracketed by marching geometric steps out to
    ``max_distance`` (the camera is above the ground, so f < 0 at t = 0) and refined by regula falsi.
    Rays that never cross get t = max_distance (a miss).
    """
    ox, oy, oz = origin

    def f_and_df(tt: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        h, hx, hz = terrain.height_and_gradient(ox + tt * dx, oz + tt * dz)
        return oy + tt * dy + h + F32(offset), dy + hx * dx + hz * dz

    def f_only(tt: np.ndarray, sel: np.ndarray) -> np.ndarray:
        return oy + tt * dy[sel] + terrain.height(ox + tt * dx[sel], oz + tt * dz[sel]) + F32(offset)  # any shape

    for _ in range(3):
        f, df = f_and_df(t)
        t = np.clip(t - f / np.where(np.abs(df) < 1e-4, F32(1e-4), df), NEAR, max_distance).astype(F32, copy=False)
    f, _ = f_and_df(t)
    bad = np.flatnonzero(np.abs(f) > GROUND_TOLERANCE)
    if bad.size == 0:
        return t
    steps = np.geomspace(2.0, max_distance, 14).astype(F32)
    f_start = np.full(bad.size, F32(oy) + terrain.height(np.array(float(ox)), np.array(float(oz))) + offset,
                      dtype=F32)
    # The bracket: the first step where f >= 0 (hi) and the step before it (lo; t = 0 before the first),
    # f at every step at once (a ray's f at a step does not depend on the other rays or steps).
    f_steps = f_only(steps[None, :], bad[:, None])  # (n_bad, steps)
    crossed = f_steps >= 0
    found = crossed.any(1)
    first = crossed.argmax(1)
    rows = np.arange(bad.size)
    before = np.where(found, first - 1, steps.size - 1)  # never crossed: lo is the last step
    lo = np.where(before >= 0, steps[np.maximum(before, 0)], F32(0.0))
    f_lo = np.where(before >= 0, f_steps[rows, np.maximum(before, 0)], f_start)
    hi = np.where(found, steps[first], F32(max_distance))
    f_hi = np.where(found, f_steps[rows, first], F32(0.0))
    for _ in range(10):
        mid = lo - f_lo * (hi - lo) / np.where(f_hi - f_lo > 1e-9, f_hi - f_lo, F32(1e-9))
        mid = np.clip(mid, lo + 0.01 * (hi - lo), hi - 0.01 * (hi - lo)).astype(F32, copy=False)
        fm = f_only(mid, bad)
        above = fm < 0
        lo, f_lo = np.where(above, mid, lo), np.where(above, fm, f_lo)
        hi, f_hi = np.where(above, hi, mid), np.where(above, f_hi, fm)
    t_bad = np.where(np.abs(f_lo) < np.abs(f_hi), lo, hi)
    t[bad] = np.where(found, t_bad, F32(max_distance))
    return t


def ground_depth_bound(scene: Scene, rays: Rays) -> np.ndarray:
    """A lower bound (Hs, Ws) float32 on the z-depth of any ground hit ``intersect_ground`` returns.

    Every returned hit lies at or beyond the ray's sidewalk-level solution, where the ray has come down
    to within 1 mm of the sidewalk surface. The terrain rises at most ``slope`` metres per horizontal
    metre (the sum of its terms' |a| |k|) from its height under the camera, so a ray descending
    ``dy`` per unit depth and travelling ``r`` horizontally cannot get there before depth
    (camera height above the sidewalk) / (dy + slope r). Margins: 5 cm of height (the residual
    tolerance and float32 heights) and 0.1 % of depth (this float32 evaluation).
    """
    terrain = scene.road.terrain
    ox, oy, oz = (float(c) for c in rays.origin)
    slope = 1.01 * float(np.sum(np.abs(terrain.amplitude) * np.hypot(terrain.kx, terrain.kz))) + 1e-6
    clearance = -(oy + float(terrain.height(np.array(ox), np.array(oz))) + scene.road.kerb_height) - 0.05
    if clearance <= 0:
        return np.zeros(rays.dx.shape, dtype=F32)
    descent = rays.dy + F32(slope) * np.sqrt(rays.dx * rays.dx + rays.dz * rays.dz)
    bound = F32(clearance * 0.999) / np.maximum(descent, F32(1e-30))
    return np.where(descent > 0, bound, F32(np.inf))


def intersect_ground(scene: Scene, rays: Rays, max_distance: float,
                     occluder_t: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Nearest hit with the terrain (road level, raised sidewalk, kerb faces).

    ``occluder_t`` (Hs, Ws): z-depth of a hit already found per ray (inf = none); rays whose ground hit
    cannot be nearer than that are not finished and come back as misses (see ``ground_hits``).

    Returns:
        t: (Hs, Ws) float32 z-depth, inf where the ray misses within ``max_distance``.
        surface: (Hs, Ws) int8 in {SKY, ROAD_SURFACE, SIDEWALK, KERB}.
    """
    idx, t_hit, kind = ground_hits(scene, rays, max_distance, occluder_t)
    t_out = np.full(rays.dx.shape, np.inf, dtype=F32)
    surface = np.full(rays.dx.shape, SKY, dtype=np.int8)
    t_out.ravel()[idx] = t_hit
    surface.ravel()[idx] = kind
    return t_out, surface


def ground_hits(scene: Scene, rays: Rays, max_distance: float,
                occluder_t: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``intersect_ground`` as (flat ray indices, z-depths float32, surfaces int8) of the hits only.

    Each ray is solved on its own, so leaving some out changes no other ray's result: with
    ``occluder_t``, rays are left out where ``occluder_t`` is below ``ground_depth_bound`` and, once
    their sidewalk-level depth (a lower bound on their hit) is known, below that.
    """
    terrain = scene.road.terrain
    oy = F32(rays.origin[1])
    # A ray can meet the ground only if somewhere within max_distance it gets below the highest terrain
    # (y = -sum|a_k|; y is down): a conservative cut that drops the sky rays.
    highest = -float(np.abs(terrain.amplitude).sum())
    lowest_reach = F32(oy) + np.maximum(rays.dy, F32(0.0)) * F32(max_distance)
    solve = lowest_reach >= highest - 1e-3
    if occluder_t is not None:
        solve &= ~(occluder_t < ground_depth_bound(scene, rays))
    cand = np.flatnonzero(solve)
    if cand.size <= GROUND_CHUNK:
        return _solve_ground(scene, rays, max_distance, occluder_t, cand)
    # Blocks of rays (whose temporaries stay in the CPU cache): the same hits, as rays are solved alone.
    parts = [_solve_ground(scene, rays, max_distance, occluder_t, cand[i : i + GROUND_CHUNK])
             for i in range(0, cand.size, GROUND_CHUNK)]
    return tuple(np.concatenate(column) for column in zip(*parts))


def _solve_ground(scene: Scene, rays: Rays, max_distance: float, occluder_t: np.ndarray | None,
                  cand: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``ground_hits`` of the candidate rays ``cand`` (flat indices)."""
    road, terrain = scene.road, scene.road.terrain
    ox, oy, oz = (F32(c) for c in rays.origin)
    h0, gx0, gz0 = (F32(v) for v in terrain.height_and_gradient(np.array(float(ox)), np.array(float(oz))))
    kerb = F32(road.kerb_height)
    no_hits = (np.zeros(0, dtype=np.int64), np.zeros(0, dtype=F32), np.zeros(0, dtype=np.int8))
    if cand.size == 0:
        return no_hits
    dxf, dyf, dzf = rays.dx.ravel()[cand], rays.dy.ravel()[cand], rays.dz.ravel()[cand]
    descent = dyf + gx0 * dxf + gz0 * dzf

    def residual(t: np.ndarray, offset: F32) -> tuple[np.ndarray, np.ndarray]:
        h, hx, hz = terrain.height_and_gradient(ox + t * dxf, oz + t * dzf)
        return oy + t * dyf + h + offset, dyf + hx * dxf + hz * dzf

    def residual_at(t: np.ndarray, offset: F32, sel: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``residual`` of the rays ``sel`` only (t: theirs): the same numbers, element for element."""
        kx, ky, kz = dxf[sel], dyf[sel], dzf[sel]
        h, hx, hz = terrain.height_and_gradient(ox + t * kx, oz + t * kz)
        return oy + t * ky + h + offset, ky + hx * kx + hz * kz

    def height_residual(t: np.ndarray, offset: F32) -> np.ndarray:
        """``residual``'s first part without the gradient (``height`` sums the same terms)."""
        return oy + t * dyf + terrain.height(ox + t * dxf, oz + t * dzf) + offset

    def newton_step(t: np.ndarray, f: np.ndarray, df: np.ndarray) -> np.ndarray:
        return t - f / np.where(np.abs(df) < 1e-4, F32(1e-4), df)

    # Start on the tangent plane, then Newton steps on the height field: two suffice within ~30 m.
    t = np.where(descent > 1e-4, -(oy + h0) / np.maximum(descent, F32(1e-4)), F32(max_distance))
    t = np.minimum(t, F32(max_distance)).astype(F32, copy=False)
    for _ in range(2):
        t = newton_step(t, *residual(t, F32(0.0)))
    f_road, df = residual(t, F32(0.0))
    slow = np.flatnonzero(np.abs(f_road) > GROUND_TOLERANCE)
    if slow.size:
        # Far, grazing rays: a robust solve on the few that have not converged.
        t[slow] = _solve_far_ground(terrain, (ox, oy, oz), dxf[slow], dyf[slow], dzf[slow], t[slow], max_distance)
        f_road[slow], df[slow] = residual_at(t[slow], F32(0.0), slow)
    t_road = t
    ok = (np.abs(f_road) < 10 * GROUND_TOLERANCE) & (t_road > NEAR) & (t_road < max_distance)
    # The sidewalk level is kerb_height higher: one step from the road solution, then one Newton step,
    # and the robust solve where that has not converged (it must come before the road level).
    t_side = newton_step(t_road, kerb, df)
    t_side = newton_step(t_side, *residual(t_side, kerb))
    f_side = height_residual(t_side, kerb)
    slow = np.flatnonzero(ok & ((np.abs(f_side) > GROUND_TOLERANCE) | (t_side > t_road) | (t_side < NEAR)))
    if slow.size:
        t_side[slow] = _solve_far_ground(terrain, (ox, oy, oz), dxf[slow], dyf[slow], dzf[slow],
                                         np.minimum(t_side[slow], t_road[slow]), max_distance, float(kerb))
        f_side[slow] = residual_at(t_side[slow], kerb, slow)[0]
    ok &= (t_side > NEAR) & (t_side <= t_road) & (np.abs(f_side) < 10 * GROUND_TOLERANCE)
    if occluder_t is not None:
        ok &= ~(occluder_t.ravel()[cand] < t_side)  # hidden: the hit is at or beyond t_side
    keep = np.flatnonzero(ok)
    if keep.size == 0:
        return no_hits
    idx = cand[keep]
    dxf, dzf = dxf[keep], dzf[keep]
    ts, tr = t_side[keep], t_road[keep]
    w = F32(road.half_width)
    _, d_road, _ = road.road_coords(ox + tr * dxf, oz + tr * dzf)
    # |d| is 1-Lipschitz in (x, z): a road-level hit further inside than the ray's horizontal travel
    # between the two levels was inside at the sidewalk level too; only the rest need d there.
    travel = (tr - ts) * np.sqrt(dxf * dxf + dzf * dzf)
    d_side = d_road.copy()
    check = np.flatnonzero(np.abs(d_road) >= w - travel - F32(0.01))
    if check.size:
        _, d_side[check], _ = road.road_coords(ox + ts[check] * dxf[check], oz + ts[check] * dzf[check])
    on_sidewalk = np.abs(d_side) >= w
    on_road = ~on_sidewalk & (np.abs(d_road) < w)
    on_kerb = ~on_sidewalk & ~on_road
    t_hit = np.where(on_sidewalk, ts, tr)
    if np.any(on_kerb):
        # The ray enters the sidewalk's side face between the two levels: bisect |d| = half_width.
        lo, hi = ts[on_kerb], tr[on_kerb]
        kx, kz = dxf[on_kerb], dzf[on_kerb]
        for _ in range(7):
            mid = F32(0.5) * (lo + hi)
            _, dm, _ = road.road_coords(ox + mid * kx, oz + mid * kz)
            beyond = np.abs(dm) >= w
            hi = np.where(beyond, mid, hi)
            lo = np.where(beyond, lo, mid)
        t_hit[on_kerb] = F32(0.5) * (lo + hi)
    kind = np.where(on_sidewalk, SIDEWALK, np.where(on_road, ROAD_SURFACE, KERB)).astype(np.int8)
    return idx, t_hit, kind


def _screen_rects(corners_world: np.ndarray, pose: np.ndarray, K: np.ndarray, height: int, width: int,
                  supersample: int, max_distance: float) -> np.ndarray:
    """Sub-sample index rectangles covering each object's bounding box, (N, 4) int [i0, i1, j0, j1].

    Empty rectangles (i0 >= i1) for objects outside the view. Boxes straddling the near plane are clipped
    to it first, so their rectangle stays tight.
    """
    n = corners_world.shape[0]
    rects = np.zeros((n, 4), dtype=np.int64)
    if n == 0:
        return rects
    R, o = pose[:3, :3], pose[:3, 3]
    rel = corners_world - o
    # R^T (p - o) as explicit sums (no BLAS in the workers: fork-safe, thread-count independent)
    cam = np.stack([rel[..., 0] * R[0, c] + rel[..., 1] * R[1, c] + rel[..., 2] * R[2, c] for c in range(3)], -1)
    z = cam[..., 2]
    a, b = cam[:, _EDGES[:, 0]], cam[:, _EDGES[:, 1]]  # (N, 12, 3)
    za, zb = a[..., 2], b[..., 2]
    crosses = (za - NEAR) * (zb - NEAR) < 0
    frac = np.where(crosses, (NEAR - za) / np.where(crosses, zb - za, 1.0), 0.0)
    clip_pts = a + frac[..., None] * (b - a)
    pts = np.concatenate([cam, clip_pts], axis=1)  # (N, 20, 3)
    valid = np.concatenate([z >= NEAR, crosses], axis=1)
    pz = np.where(valid, pts[..., 2], 1.0)
    u = K[0, 0] * pts[..., 0] / pz + K[0, 2]
    v = K[1, 1] * pts[..., 1] / pz + K[1, 2]
    big = 1e9
    umin = np.where(valid, u, big).min(1)
    umax = np.where(valid, u, -big).max(1)
    vmin = np.where(valid, v, big).min(1)
    vmax = np.where(valid, v, -big).max(1)
    nearest = np.where(valid, pts[..., 2], big).min(1)
    visible = valid.any(1) & (nearest < max_distance)
    ss = supersample
    rects[:, 0] = np.clip(np.floor((vmin + 0.5) * ss - 0.5) - 1, 0, height * ss)
    rects[:, 1] = np.clip(np.ceil((vmax + 0.5) * ss - 0.5) + 2, 0, height * ss)
    rects[:, 2] = np.clip(np.floor((umin + 0.5) * ss - 0.5) - 1, 0, width * ss)
    rects[:, 3] = np.clip(np.ceil((umax + 0.5) * ss - 0.5) + 2, 0, width * ss)
    rects[~visible] = 0
    return rects


def _box_corners(center: np.ndarray, half: np.ndarray, yaw: np.ndarray) -> np.ndarray:
    """World corners (N, 8, 3) of yaw-oriented boxes; corner k has local signs from the bits of k."""
    bits = np.array([[(k >> 0) & 1, (k >> 1) & 1, (k >> 2) & 1] for k in range(8)], dtype=np.float64) * 2 - 1
    local = bits[None] * half[:, None, :]  # (N, 8, 3)
    c, s = np.cos(yaw)[:, None], np.sin(yaw)[:, None]
    # world = Ry(yaw) local: x' = c x + s z, z' = -s x + c z
    wx = c * local[..., 0] + s * local[..., 2]
    wz = -s * local[..., 0] + c * local[..., 2]
    return np.stack([wx, local[..., 1], wz], -1) + center[:, None, :]


class SceneRenderer:
    """Casts all sub-sample rays of one camera against a Scene."""

    def __init__(self, scene: Scene, height: int, width: int, K: np.ndarray, supersample: int,
                 max_distance: float) -> None:
        self.scene, self.height, self.width, self.K = scene, height, width, K
        self.supersample, self.max_distance = supersample, max_distance
        self.camera_dirs = camera_ray_grid(height, width, K, supersample)
        self._dirs32 = (self.camera_dirs[..., 0].astype(F32), self.camera_dirs[..., 1].astype(F32))
        b, c, s = scene.boxes, scene.cylinders, scene.spheres
        self._box_corners = _box_corners(b.center, b.half, b.yaw)
        cyl_center3 = np.stack([c.center[:, 0], 0.5 * (c.y_top + c.y_bottom), c.center[:, 1]], -1)
        cyl_half = np.stack([c.radius, 0.5 * (c.y_bottom - c.y_top), c.radius], -1)
        self._cyl_corners = _box_corners(cyl_center3, cyl_half, np.zeros(len(c.radius)))
        self._sph_corners = _box_corners(s.center, np.repeat(s.radius[:, None], 3, 1), np.zeros(len(s.radius)))
        self._reach = max_distance * float(np.linalg.norm(self.camera_dirs, axis=-1).max()) + 1.0
        # Bounding spheres for a cheap distance cull before the per-object screen rectangles.
        self._bounds = [
            (corners.mean(1), np.linalg.norm(corners - corners.mean(1, keepdims=True), axis=-1).max(1)
             if len(corners) else np.zeros(0))
            for corners in (self._box_corners, self._cyl_corners, self._sph_corners)
        ]

    def cast(self, pose: np.ndarray) -> tuple[Rays, HitBuffer]:
        """Nearest hit of every sub-sample ray for camera-to-world ``pose`` (4, 4)."""
        rays = world_rays(self._dirs32, pose)
        self._inv_dy = _safe_inverse(rays.dy)
        shape = rays.dx.shape
        hits = HitBuffer(t=np.full(shape, np.inf, dtype=F32), surface=np.full(shape, SKY, dtype=np.int8),
                         index=np.full(shape, NO_HIT, dtype=np.int32), face=np.zeros(shape, dtype=np.int8))
        args = (pose, self.K, self.height, self.width, self.supersample, self.max_distance)
        forward = pose[:3, 2]
        t_box = hits.t  # (a copy once the boxes are cast)
        for corners, (centre, radius), hit_fn in zip(
            (self._box_corners, self._cyl_corners, self._sph_corners), self._bounds,
            (self._hit_box, self._hit_cylinder, self._hit_sphere),
        ):
            if corners is self._cyl_corners:
                t_box = hits.t.copy()  # the nearest box per ray
            rel = centre - pose[:3, 3]
            # Conservative: hits are kept up to z-depth max_distance, i.e. up to that times the longest ray.
            near = (np.linalg.norm(rel, axis=1) < self._reach + radius) & ((rel * forward).sum(1) > -radius)
            ids = np.flatnonzero(near)
            for k, rect in zip(ids, _screen_rects(corners[ids], *args)):
                if rect[0] < rect[1] and rect[2] < rect[3]:
                    # In bands of rows (temporaries that stay in the CPU cache); rays are tested alone.
                    rows = max(1, RECT_CHUNK // int(rect[3] - rect[2]))
                    for i0 in range(int(rect[0]), int(rect[1]), rows):
                        hit_fn(rays, hits, int(k), (i0, min(i0 + rows, int(rect[1])), rect[2], rect[3]))
        self._merge_ground(rays, hits, t_box)
        hits.t[hits.t > self.max_distance] = np.inf
        hits.surface[~np.isfinite(hits.t)] = SKY
        return rays, hits

    def _merge_ground(self, rays: Rays, hits: HitBuffer, t_box: np.ndarray) -> None:
        """Add the ground to the object hits: the same buffer as casting it first, objects replacing it
        where strictly nearer, and the ground solved only where that can matter.

        Cylinders and spheres leave ``face`` as they find it, so one of them keeps the face of a box it
        hides only if that box had been nearer than the ground; such rays need the ground solved out
        to the box (and get face 0 where the ground was as near).
        """
        curved = (hits.surface == CYLINDER) | (hits.surface == SPHERE)
        box_face_kept = curved & np.isfinite(t_box)
        occluder = np.where(box_face_kept, t_box, hits.t)
        idx, t, kind = ground_hits(self.scene, rays, self.max_distance, occluder)
        flat_t, flat_face = hits.t.reshape(-1), hits.face.reshape(-1)  # views
        wins = t <= flat_t[idx]
        won = idx[wins]
        flat_t[won] = t[wins]
        hits.surface.reshape(-1)[won] = kind[wins]
        hits.index.reshape(-1)[won] = NO_HIT
        flat_face[won] = 0
        lost, t_lost = idx[~wins], t[~wins]
        flat_face[lost[box_face_kept.reshape(-1)[lost] & (t_lost <= t_box.reshape(-1)[lost])]] = 0

    @staticmethod
    def _update(hits: HitBuffer, sl: tuple[slice, slice], t_new: np.ndarray, hit: np.ndarray, surface: int,
                k: int, face: np.ndarray | None = None) -> None:
        closer = hit & (t_new < hits.t[sl])
        if not closer.any():
            return
        hits.t[sl][closer] = t_new[closer]
        hits.surface[sl][closer] = surface
        hits.index[sl][closer] = k
        if face is not None:
            hits.face[sl][closer] = face[closer]

    def _hit_box(self, rays: Rays, hits: HitBuffer, k: int, rect: np.ndarray) -> None:
        """Slab test against yaw-oriented box k; the local y axis is the world's, so 1/dy is shared."""
        b = self.scene.boxes
        sl = (slice(rect[0], rect[1]), slice(rect[2], rect[3]))
        dx, dz = rays.dx[sl], rays.dz[sl]
        cos, sin = np.cos(b.yaw[k]), np.sin(b.yaw[k])
        rel = rays.origin - b.center[k]
        # local = Ry(yaw)^T (p - centre)
        o = (F32(cos * rel[0] - sin * rel[2]), F32(rel[1]), F32(sin * rel[0] + cos * rel[2]))
        c, s = F32(cos), F32(sin)
        vx, vz = c * dx - s * dz, s * dx + c * dz
        h = b.half[k].astype(F32)
        near = []
        t_in = t_out = None
        for a, inv in ((0, _safe_inverse(vx)), (1, self._inv_dy[sl]), (2, _safe_inverse(vz))):
            t1 = (-h[a] - o[a]) * inv
            t2 = (h[a] - o[a]) * inv
            lo, hi = np.minimum(t1, t2), np.maximum(t1, t2)
            near.append(lo)
            t_in = lo if t_in is None else np.maximum(t_in, lo)
            t_out = hi if t_out is None else np.minimum(t_out, hi)
        closer = (t_in <= t_out) & (t_in > NEAR) & (t_in < hits.t[sl])
        if not closer.any():
            return
        t_hit = t_in[closer]
        axis = np.where(near[0][closer] == t_hit, 0, np.where(near[1][closer] == t_hit, 1, 2)).astype(np.int8)
        v_axis = np.where(axis == 0, vx[closer], np.where(axis == 1, rays.dy[sl][closer], vz[closer]))
        hits.t[sl][closer] = t_hit
        hits.surface[sl][closer] = BOX
        hits.index[sl][closer] = k
        hits.face[sl][closer] = axis * 2 + (v_axis < 0)  # outward normal opposes the ray

    def _hit_cylinder(self, rays: Rays, hits: HitBuffer, k: int, rect: np.ndarray) -> None:
        c = self.scene.cylinders
        sl = (slice(rect[0], rect[1]), slice(rect[2], rect[3]))
        dx, dy, dz = rays.dx[sl], rays.dy[sl], rays.dz[sl]
        ex, ez = F32(rays.origin[0] - c.center[k, 0]), F32(rays.origin[2] - c.center[k, 1])
        a = dx * dx + dz * dz
        b = ex * dx + ez * dz
        cc = F32(ex * ex + ez * ez - c.radius[k] ** 2)
        disc = b * b - a * cc
        ok = disc > 0
        t = (-b - np.sqrt(np.maximum(disc, 0))) / np.maximum(a, F32(1e-12))
        y = F32(rays.origin[1]) + t * dy
        hit = ok & (t > NEAR) & (y >= c.y_top[k]) & (y <= c.y_bottom[k])
        self._update(hits, sl, t.astype(F32, copy=False), hit, CYLINDER, k)

    def _hit_sphere(self, rays: Rays, hits: HitBuffer, k: int, rect: np.ndarray) -> None:
        sp = self.scene.spheres
        sl = (slice(rect[0], rect[1]), slice(rect[2], rect[3]))
        dx, dy, dz = rays.dx[sl], rays.dy[sl], rays.dz[sl]
        e = (rays.origin - sp.center[k]).astype(F32)
        a = dx * dx + dy * dy + dz * dz
        b = e[0] * dx + e[1] * dy + e[2] * dz
        cc = F32((e * e).sum() - sp.radius[k] ** 2)
        disc = b * b - a * cc
        t = (-b - np.sqrt(np.maximum(disc, 0))) / a
        hit = (disc > 0) & (t > NEAR)
        self._update(hits, sl, t.astype(F32, copy=False), hit, SPHERE, k)
