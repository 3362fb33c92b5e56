"""Surface albedo functions (RGB, linear) of world or surface coordinates.

Every function takes flat float32 arrays of one length n plus ``fp`` (pixel footprint in metres, see
noise.py) and returns albedo (n, 3) float32. Nothing depends on the camera except through ``fp``, which
only removes detail finer than a pixel.
"""

from __future__ import annotations

import numpy as np

from .noise import F32, box_coverage, cell_random, detail_weight, fbm, periodic_band
from .scene import BRICK, PANELS, PLASTER, STRIPES

WHITE_PAINT = np.array([0.85, 0.85, 0.82], dtype=F32)
# ``astype(F32, copy=False)`` below: the results are fresh arrays, so one already float32 needs no copy.


def mix(a: np.ndarray, b: np.ndarray, w: np.ndarray) -> np.ndarray:
    """a (n,3) or (3,), b likewise, weight w (n,) -> a + (b - a) w."""
    return (a + (b - a) * w[:, None]).astype(F32, copy=False)


def _tint(colour: np.ndarray, shade: np.ndarray) -> np.ndarray:
    """Colour (3,) or (n, 3) times per-point brightness (n,)."""
    return (np.asarray(colour, dtype=F32) * shade[:, None]).astype(F32, copy=False)


def asphalt(x: np.ndarray, z: np.ndarray, fp: np.ndarray, seed: int, base: float) -> np.ndarray:
    """Asphalt grain and patches: multi-scale noise from 8 m down to a few centimetres."""
    grain = fbm(x, z, fp, seed, 0.64, 6, gain=1.0)
    patches = fbm(x, z, fp, seed + 7, 9.0, 3, gain=0.5)
    shade = base * (1.0 + 1.6 * grain + 0.5 * patches)
    return _tint(np.array([1.0, 1.0, 1.03]), np.maximum(shade, 0.02).astype(F32, copy=False))


def road_markings(s: np.ndarray, d: np.ndarray, fp: np.ndarray, fp_along: np.ndarray, lane_width: float,
                  repetitive: np.ndarray) -> np.ndarray:
    """Coverage (n,) of white paint: dashed centre line, solid lane edge lines, stripes in repetitive stretches."""
    line = F32(0.12)
    centre = box_coverage(d, -0.5 * line, 0.5 * line, fp) * periodic_band(s, 9.0, 3.0, fp_along)
    edges = box_coverage(np.abs(d), lane_width - 0.5 * line, lane_width + 0.5 * line, fp)
    paint = np.maximum(centre, edges)
    if np.any(repetitive):
        # Transverse bars every 1.2 m across the lanes: motion along the road becomes ambiguous.
        bars = periodic_band(s, 1.2, 0.45, fp_along) * box_coverage(np.abs(d), 0.3, lane_width - 0.3, fp)
        paint = np.where(repetitive, np.maximum(paint, bars), paint)
    return paint.astype(F32, copy=False)


def sidewalk(s: np.ndarray, d: np.ndarray, x: np.ndarray, z: np.ndarray, fp: np.ndarray, seed: int,
             slab: float, base: float, repetitive: np.ndarray) -> np.ndarray:
    """Paving slabs in road coordinates with joints, per-slab tint and fine grain."""
    joints = np.maximum(periodic_band(s, slab, 0.025, fp), periodic_band(d, slab, 0.025, fp))
    slab_var = (cell_random(s / slab, d / slab, seed) - 0.5) * detail_weight(fp, slab)
    slab_var = np.where(repetitive, F32(0.0), slab_var)
    grain = fbm(x, z, fp, seed + 3, 0.5, 4, gain=0.7)
    shade = base * (1.0 + 0.35 * slab_var + 0.25 * grain) * (1.0 - 0.45 * joints)
    return _tint(np.array([1.0, 0.97, 0.92]), shade.astype(F32, copy=False))


def kerb(s: np.ndarray, y: np.ndarray, fp: np.ndarray, seed: int) -> np.ndarray:
    """Concrete kerb stones (1 m long) on the sidewalk's side face."""
    joints = periodic_band(s, 1.0, 0.02, fp)
    grain = fbm(s, y, fp, seed + 11, 0.4, 3, gain=0.7)
    shade = 0.55 * (1.0 + 0.2 * grain) * (1.0 - 0.4 * joints)
    return _tint(np.ones(3), shade.astype(F32, copy=False))


def verge(x: np.ndarray, z: np.ndarray, fp: np.ndarray, seed: int) -> np.ndarray:
    """Grass and gravel beyond the sidewalk."""
    gravel_share = np.clip(0.5 + 1.5 * fbm(x, z, fp, seed + 21, 6.0, 3), 0, 1)
    grain = fbm(x, z, fp, seed + 23, 1.0, 5, gain=0.8)
    grass = np.array([0.16, 0.26, 0.08], dtype=F32)
    gravel = np.array([0.40, 0.36, 0.30], dtype=F32)
    return (mix(grass, gravel, gravel_share) * (1.0 + 0.8 * grain)[:, None]).astype(F32, copy=False)


def _brick_shade(u, v, fp, seed, p):
    """Courses with half-brick bond, mortar joints, per-brick tint."""
    bl, bh = p["brick_size"][:, 0].astype(F32, copy=False), p["brick_size"][:, 1].astype(F32, copy=False)
    row = np.floor(v / bh)
    shift = np.mod(row, 2) * F32(0.5) * bl
    mortar = np.maximum(periodic_band(v / bh, 1.0, 0.15, fp / bh), periodic_band((u + shift) / bl, 1.0, 0.05, fp / bl))
    brick_var = (cell_random((u + shift) / bl, row, seed + 5) - 0.5) * detail_weight(fp, bl)
    return (1.0 + 0.45 * brick_var) * (1.0 - mortar) + mortar * 1.5


def _plaster_shade(u, v, fp, seed, p):
    """Rendered wall: blotchy noise and a cornice line at every floor."""
    fh = p["floor_height"].astype(F32, copy=False)
    cornice = periodic_band(v / fh, 1.0, 0.06, fp / fh)
    return 1.0 + 0.6 * fbm(u, v, fp, seed + 13, 1.5, 6, gain=0.9) + 0.2 * cornice


def _panel_shade(u, v, fp, seed, p):
    """Cladding panels 1.5 m x 1 m with joints and a tint per panel."""
    pw = F32(1.5)
    joints = np.maximum(periodic_band(u, 1.5, 0.04, fp), periodic_band(v, 1.0, 0.04, fp))
    tint = (cell_random(u / pw, v, seed + 17) - 0.5) * detail_weight(fp, 1.5)
    return (1.0 + 0.35 * tint) * (1.0 - 0.5 * joints) + 0.08 * fbm(u, v, fp, seed + 19, 0.8, 3)


def _stripe_shade(u, v, fp, seed, p):
    """Vertical siding stripes."""
    return 1.0 - 0.35 * periodic_band(u, 0.6, 0.3, fp) + 0.05 * fbm(u, v, fp, seed + 23, 1.0, 3)


class _Rows:
    """``{k: a[rows] for k, a in p.items()}`` that gathers only the entries read."""

    def __init__(self, p: dict[str, np.ndarray], rows: np.ndarray) -> None:
        self.p, self.rows = p, rows

    def __getitem__(self, key: str) -> np.ndarray:
        return self.p[key][self.rows]


def facade(u: np.ndarray, v: np.ndarray, fp: np.ndarray, width: np.ndarray, height: np.ndarray,
           p: dict[str, np.ndarray], front: np.ndarray) -> np.ndarray:
    """Building wall with windows (and a door on the road-facing side).

    Args:
        u: metres along the face from its left edge; v: metres above the ground at the building.
        width, height: face width and wall height above ground (n,).
        p: per-point building parameters (arrays of length n, or (n, k)): style, colour, colour2, seed,
            floor_height, window_spacing, window_size, brick_size.
        front: (n,) bool, the face looks onto the road.
    """
    colour = p["colour"].astype(F32, copy=False)
    style = p["style"]
    seed = p["seed"]
    shade = np.ones(u.shape[0], dtype=F32)
    for kind, fn in ((BRICK, _brick_shade), (PLASTER, _plaster_shade), (PANELS, _panel_shade),
                     (STRIPES, _stripe_shade)):
        m = np.flatnonzero(style == kind)
        if m.size:
            shade[m] = fn(u[m], v[m], fp[m], seed[m], _Rows(p, m))
    # Weathering at metre scales on every wall: mid-frequency texture that survives distance.
    shade = shade * (1.0 + 0.8 * fbm(u, v, fp, seed + 29, 5.0, 8, gain=1.0))
    wall = _tint(colour, shade.astype(F32, copy=False))
    # Windows on a grid centred on the face, none in the top 0.4 m.
    fh = p["floor_height"].astype(F32, copy=False)
    sp = p["window_spacing"].astype(F32, copy=False)
    ww, wh = p["window_size"][:, 0].astype(F32, copy=False), p["window_size"][:, 1].astype(F32, copy=False)
    cells = np.floor((width - 0.6) / sp)
    u0 = 0.5 * (width - cells * sp)
    cu = (u - u0) / sp
    cell_u = np.floor(cu)
    floor = np.floor(v / fh)
    in_grid = (cell_u >= 0) & (cell_u < cells) & (floor >= 0) & ((floor + 1) * fh <= height - 0.3)
    lu = (cu - cell_u) * sp  # metres within the cell
    lv = v - floor * fh
    sill = np.where(floor == 0, F32(0.45), F32(0.55) * (fh - wh))
    win_h = np.where(floor == 0, np.minimum(fh - 0.8, F32(2.3)), wh)
    win_w = np.where(floor == 0, np.minimum(sp - 0.4, ww * 1.4), ww)
    glass = box_coverage(lu, 0.5 * (sp - win_w), 0.5 * (sp + win_w), fp) * box_coverage(lv, sill, sill + win_h, fp)
    frame = box_coverage(lu, 0.5 * (sp - win_w) - 0.09, 0.5 * (sp + win_w) + 0.09, fp) * box_coverage(
        lv, sill - 0.12, sill + win_h + 0.09, fp
    )
    glass = glass * in_grid
    frame = np.clip(frame * in_grid - glass, 0, 1)
    # Door: the ground-floor cell nearest the middle of a road-facing wall.
    door_cell = np.floor(0.5 * cells)
    is_door = front & (floor == 0) & (cell_u == door_cell)
    door = box_coverage(lu, 0.5 * sp - 0.55, 0.5 * sp + 0.55, fp) * box_coverage(lv, -1.0, 2.2, fp) * is_door
    glass = np.where(is_door, 0.0, glass)
    frame = np.where(is_door, np.clip(box_coverage(lu, 0.5 * sp - 0.65, 0.5 * sp + 0.65, fp) * box_coverage(
        lv, -1.0, 2.32, fp) - door, 0, 1), frame)
    window_id_var = (cell_random(cell_u, floor, seed + 31) - 0.5) * detail_weight(fp, sp)
    sky_reflection = np.clip((lv - sill) / np.maximum(win_h, 0.1), 0, 1)
    glass_rgb = _tint(np.array([0.06, 0.08, 0.11]),
                      (1.0 + 1.2 * window_id_var + 1.0 * sky_reflection).astype(F32, copy=False))
    out = mix(wall, p["colour2"].astype(F32, copy=False), frame.astype(F32, copy=False))
    out = mix(out, glass_rgb, glass.astype(F32, copy=False))
    # Mixing in the door where its coverage is 0 would add exact zeros: only the door points need it.
    d = np.flatnonzero(door)
    if d.size:
        grain = fbm(u[d], v[d], fp[d], seed[d] + 37, 0.5, 3)
        door_rgb = _tint(np.array([0.25, 0.14, 0.07]), (1.0 + 0.15 * grain).astype(F32, copy=False))
        out[d] = mix(out[d], door_rgb, door[d].astype(F32, copy=False))
    return out


def roof(x: np.ndarray, z: np.ndarray, fp: np.ndarray) -> np.ndarray:
    """Dark roofing with noise (seen from hills only)."""
    shade = 0.2 * (1.0 + 0.3 * fbm(x, z, fp, 41, 2.0, 4))
    return _tint(np.ones(3), shade.astype(F32, copy=False))


def car_body(u: np.ndarray, v: np.ndarray, fp: np.ndarray, length: np.ndarray, colour: np.ndarray,
             seed: np.ndarray, face: np.ndarray) -> np.ndarray:
    """Car paint with wheels on the sides, lights and a bumper at the ends, a trim line.

    Args:
        u: metres along the face; v: metres above the ground; length: face width (n,);
        face: box face code (0/1 sides, 2/3 bottom/top, 4 rear, 5 front).
    """
    paint = _tint(colour, (1.0 + 0.12 * fbm(u, v, fp, seed + 43, 1.0, 5, gain=0.8)).astype(F32, copy=False))
    out = mix(paint, np.array([0.03, 0.03, 0.035], dtype=F32), box_coverage(v, -1.0, 0.16, fp))
    out = mix(out, np.array([0.6, 0.6, 0.6], dtype=F32), box_coverage(v, 0.62, 0.66, fp))
    side = face < 2
    end = face >= 4
    # Wheels: a tyre disc with a lighter hub, 0.75 m in from each end.
    wheel_u = np.where(u < 0.5 * length, F32(0.78), length - F32(0.78))
    r = np.sqrt((u - wheel_u) ** 2 + (v - F32(0.32)) ** 2)
    tyre = box_coverage(r, -1.0, 0.32, fp) * side
    hub = box_coverage(r, -1.0, 0.15, fp) * side
    out = mix(out, np.array([0.04, 0.04, 0.04], dtype=F32), tyre)
    out = mix(out, np.array([0.55, 0.55, 0.57], dtype=F32), hub)
    # Ends: dark bumper band, two lamps (red at the rear, pale at the front), a number plate.
    bumper = box_coverage(v, 0.2, 0.38, fp) * end
    out = mix(out, np.array([0.08, 0.08, 0.09], dtype=F32), bumper)
    lamp_u = np.minimum(u, length - u)
    lamp = box_coverage(lamp_u, 0.08, 0.38, fp) * box_coverage(v, 0.62, 0.78, fp) * end
    lamp_rgb = np.where((face == 4)[:, None], np.array([0.7, 0.05, 0.04], dtype=F32),
                        np.array([0.9, 0.88, 0.75], dtype=F32))
    out = mix(out, lamp_rgb, lamp)
    plate = box_coverage(u, 0.5 * length - 0.26, 0.5 * length + 0.26, fp) * box_coverage(v, 0.42, 0.54, fp) * end
    return mix(out, np.array([0.85, 0.85, 0.8], dtype=F32), plate)


def car_cabin(u: np.ndarray, v: np.ndarray, length: np.ndarray, fp: np.ndarray, colour: np.ndarray,
              glass: np.ndarray, top: np.ndarray) -> np.ndarray:
    """Windows with pillars at the ends and the middle and a sky-reflection gradient; the roof in body colour."""
    pillars = np.maximum(box_coverage(u, -1.0, 0.12, fp), box_coverage(u, length - 0.12, length + 1.0, fp))
    pillars = np.maximum(pillars, box_coverage(u, 0.5 * length - 0.06, 0.5 * length + 0.06, fp))
    pillars = np.maximum(pillars, box_coverage(v, 1.36, 2.0, fp))  # the roof edge
    pillars = np.where(top, F32(1.0), pillars)
    reflection = np.clip((v - 0.9) / 0.5, 0, 1).astype(F32, copy=False)
    glass_rgb = _tint(glass, (1.0 + 1.5 * reflection).astype(F32, copy=False))
    return mix(glass_rgb, colour.astype(F32, copy=False), pillars.astype(F32, copy=False))


def triplanar(x: np.ndarray, y: np.ndarray, z: np.ndarray, normal: np.ndarray, fp: np.ndarray, seed: int,
              base: float, octaves: int, gain: float = 0.6) -> np.ndarray:
    """Seamless fbm on a curved surface: planar projections blended by the normal's components."""
    w = np.abs(normal) + 1e-3
    w = w / w.sum(1, keepdims=True)
    return (
        w[:, 0] * fbm(z, y, fp, seed, base, octaves, gain)
        + w[:, 1] * fbm(x, z, fp, seed + 1, base, octaves, gain)
        + w[:, 2] * fbm(x, y, fp, seed + 2, base, octaves, gain)
    ).astype(F32, copy=False)


def foliage(x: np.ndarray, y: np.ndarray, z: np.ndarray, normal: np.ndarray, fp: np.ndarray,
            colour: np.ndarray) -> np.ndarray:
    """Leaf clumps: high-contrast noise from 1.2 m down to a few centimetres."""
    n = triplanar(x, y, z, normal, fp, 47, 1.2, 6, 0.85)
    return _tint(colour, np.clip(1.0 + 4.5 * n, 0.2, 2.6).astype(F32, copy=False))


def bark(x: np.ndarray, y: np.ndarray, z: np.ndarray, normal: np.ndarray, fp: np.ndarray,
         colour: np.ndarray) -> np.ndarray:
    """Vertical bark streaks (noise stretched along the trunk)."""
    streaks = triplanar(x * 4.0, y * 0.5, z * 4.0, normal, fp * 4.0, 53, 0.5, 3)
    return _tint(colour, (1.0 + 0.5 * streaks).astype(F32, copy=False))


def pole(x: np.ndarray, y: np.ndarray, z: np.ndarray, normal: np.ndarray, fp: np.ndarray,
         colour: np.ndarray) -> np.ndarray:
    """Painted metal with faint noise and a joint ring every metre."""
    n = triplanar(x, y, z, normal, fp, 59, 1.0, 2)
    rings = periodic_band(y, 1.0, 0.05, fp)
    return _tint(colour, ((1.0 + 0.15 * n) * (1.0 - 0.3 * rings)).astype(F32, copy=False))


def sign_plate(a: np.ndarray, b: np.ndarray, half: np.ndarray, fp: np.ndarray, colour: np.ndarray,
               border: np.ndarray, front: np.ndarray) -> np.ndarray:
    """Sign face: a coloured plate with a white ring and a white bar; (a, b) metres from its centre."""
    r = np.sqrt(a * a + b * b)
    ring = box_coverage(r, 0.72 * half, 0.9 * half, fp)
    bar = box_coverage(a, -0.5 * half, 0.5 * half, fp) * box_coverage(b, -0.12 * half, 0.12 * half, fp)
    out = mix(colour.astype(F32, copy=False), border.astype(F32, copy=False), np.maximum(ring, bar))
    return np.where(front[:, None], out, F32(0.45)).astype(F32, copy=False)


def sky(dx: np.ndarray, dy: np.ndarray, dz: np.ndarray, sun: np.ndarray, fx: float, seed: int) -> np.ndarray:
    """Sky radiance for unit-less ray directions (n,): gradient, clouds at infinity, a sun glow."""
    norm = np.sqrt(dx * dx + dy * dy + dz * dz)
    ux, uy, uz = dx / norm, dy / norm, dz / norm
    elevation = np.clip(-uy, -0.2, 1.0)
    horizon = np.array([0.78, 0.82, 0.86], dtype=F32)
    zenith = np.array([0.30, 0.46, 0.78], dtype=F32)
    base = mix(horizon, zenith, np.sqrt(np.clip(elevation, 0, 1)).astype(F32, copy=False))
    lift = np.maximum(elevation, 0) + F32(0.08)
    qx, qz = ux / lift * F32(6.0), uz / lift * F32(6.0)
    fp = F32(6.0) / (F32(fx) * lift * lift)
    clouds = np.clip(0.5 + 1.4 * fbm(qx, qz, fp, seed, 8.0, 5, gain=0.55), 0, 1)
    clouds = clouds * clouds * (3 - 2 * clouds)
    out = mix(base, np.array([0.95, 0.95, 0.96], dtype=F32), (0.85 * clouds).astype(F32, copy=False))
    glow = np.clip(ux * sun[0] + uy * sun[1] + uz * sun[2], 0, 1) ** 8
    return (out + F32(0.25) * glow.astype(F32, copy=False)[:, None]).astype(F32, copy=False)

