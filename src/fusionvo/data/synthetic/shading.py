"""Shading of ray-cast hits: albedo from the surface textures, Lambertian sun + sky ambient, haze.

Lighting depends only on the surface point and its normal (never on the view direction), so a point
has the same radiance in every frame; the photometric loss relies on exactly that.
"""

from __future__ import annotations

import numpy as np

from . import textures as tx
from .noise import F32
from .render import BOX, CYLINDER, KERB, ROAD_SURFACE, SIDEWALK, SKY, SPHERE, HitBuffer, Rays
from .samples import SampleBlocks, plane_sum, planes, sample_blocks
from .scene import BUILDING, CAR_BODY, CAR_CABIN, CROWN, POLE, SIGN, TRUNK, Scene

HAZE_DISTANCE = 700.0  # metres: the e-folding distance of aerial perspective
# Band-limit widening for pixels shaded by one sample (stands in for the box filter of sub-samples).
SINGLE_SAMPLE_BLUR = 1.25


class Shader:
    """Turns ray-cast hits into linear RGB radiance (float32)."""

    def __init__(self, scene: Scene, fx: float, rng: np.random.Generator) -> None:
        self.scene, self.fx = scene, F32(fx)
        self.sun = scene.sun.astype(F32)
        self.sun_strength = F32(rng.uniform(0.65, 0.85))
        self.ambient = F32(rng.uniform(0.38, 0.5))
        self.asphalt_base = float(rng.uniform(0.17, 0.26))
        self.sidewalk_base = float(rng.uniform(0.42, 0.58))
        self.slab = float(rng.choice([0.5, 0.6, 0.8, 1.0]))
        self.haze = np.array([0.74, 0.78, 0.84], dtype=F32)
        b = scene.boxes
        # float32 per-box tables, gathered per pixel by the box shader.
        self.box32 = {
            "cos": np.cos(b.yaw).astype(F32), "sin": np.sin(b.yaw).astype(F32),
            "cx": b.center[:, 0].astype(F32), "cy": b.center[:, 1].astype(F32), "cz": b.center[:, 2].astype(F32),
            "hx": b.half[:, 0].astype(F32), "hz": b.half[:, 2].astype(F32),
            "base_y": b.base_y.astype(F32), "wall_top": (b.base_y - (b.center[:, 1] - b.half[:, 1])).astype(F32),
            "colour": b.colour.astype(F32), "colour2": b.colour2.astype(F32),
            "front_code": np.where(b.road_side > 0, 0, 1).astype(np.int8),
            "floor_height": b.floor_height.astype(F32), "window_spacing": b.window_spacing.astype(F32),
            "window_size": b.window_size.astype(F32), "brick_size": b.brick_size.astype(F32),
        }

    def shade_pixels(self, rays: Rays, hits: HitBuffer, factor: int,
                     blocks: SampleBlocks | None = None) -> np.ndarray:
        """Linear radiance per pixel (H, W, 3) from the sub-sample hits (H*factor, W*factor).

        A pixel whose ``factor x factor`` sub-samples all hit the same face of the same object at nearly
        the same depth is shaded once, at its centre ray (directions are affine in the image, so the mean
        sub-sample direction is the centre's; the harmonic mean depth is the centre's depth on a plane) --
        the textures are band-limited, so that single sample is already anti-aliased. Only pixels on
        geometric edges shade every sub-sample and average them. ``blocks``: the frame's
        ``sample_blocks(hits, factor)`` when the caller has them already.
        """
        hs, ws = hits.t.shape
        h, w, k = hs // factor, ws // factor, factor * factor
        if factor == 1:
            out = self.shade_samples(rays.origin, rays.dx.ravel(), rays.dy.ravel(), rays.dz.ravel(),
                                     hits.t.ravel(), hits.surface.ravel(), hits.index.ravel(), hits.face.ravel())
            return out.reshape(h, w, 3)
        b = sample_blocks(hits, factor) if blocks is None else blocks
        # On the ground (planar within a pixel) the harmonic mean is exact however fast depth changes;
        # on curved objects a large spread means the centre point would leave the surface.
        first_surface = hits.surface[::factor, ::factor]
        ground = (first_surface == ROAD_SURFACE) | (first_surface == SIDEWALK)
        uniform = (b.same & (~b.finite_first | ground | (b.spread < 1.02))).ravel()
        one = np.flatnonzero(uniform)
        many = np.flatnonzero(~uniform)
        first = b.gather_index(one, [0])[:, 0]  # sub-sample 0 of each uniform pixel
        edge = b.gather_index(many).ravel()  # every sub-sample of each edge pixel, pixel-major
        t_centre = np.where(b.finite_first.ravel()[one], F32(k) / b.inv_sum.ravel()[one], F32(np.inf))

        def centre(a: np.ndarray) -> np.ndarray:
            return plane_sum(planes(a, factor)).ravel()[one] * F32(1.0 / k)

        def both(a: np.ndarray, one_values: np.ndarray | None = None) -> np.ndarray:
            flat = a.ravel()
            return np.concatenate([flat[first] if one_values is None else one_values, flat[edge]])

        out_samples = self.shade_samples(
            rays.origin, both(rays.dx, centre(rays.dx)), both(rays.dy, centre(rays.dy)),
            both(rays.dz, centre(rays.dz)), both(hits.t, t_centre), both(hits.surface), both(hits.index),
            both(hits.face),
            footprint_scale=np.concatenate([np.full(one.size, SINGLE_SAMPLE_BLUR, dtype=F32),
                                            np.ones(many.size * k, dtype=F32)]),
        )
        out = np.zeros((h * w, 3), dtype=F32)
        out[one] = out_samples[: one.size]
        edge_rgb = out_samples[one.size :].reshape(many.size, k, 3)
        total = np.zeros((many.size, 3), dtype=F32)
        for j in range(k):
            total += edge_rgb[:, j]
        out[many] = total * F32(1.0 / k)
        return out.reshape(h, w, 3)

    def shade_samples(self, origin: np.ndarray, dx: np.ndarray, dy: np.ndarray, dz: np.ndarray, t: np.ndarray,
                      surface: np.ndarray, index: np.ndarray, face: np.ndarray,
                      footprint_scale: np.ndarray | float = 1.0) -> np.ndarray:
        """Radiance (n, 3) of n ray hits: ray directions dx, dy, dz (n,), z-depth t (inf = sky), hit ids.

        ``footprint_scale`` (n,) widens the texture band-limit (single samples standing for a whole pixel).
        """
        out = np.zeros((t.shape[0], 3), dtype=F32)
        o = origin.astype(F32)
        sky = np.flatnonzero(surface == SKY)
        if sky.size:
            out[sky] = tx.sky(dx[sky], dy[sky], dz[sky], self.sun, float(self.fx), self.scene.sky_seed)
        lit = np.flatnonzero(surface != SKY)
        if lit.size == 0:
            return out
        tl = t[lit]
        dxl, dyl, dzl = dx[lit], dy[lit], dz[lit]
        px, py, pz = o[0] + tl * dxl, o[1] + tl * dyl, o[2] + tl * dzl
        ray_len = np.sqrt(dxl * dxl + dyl * dyl + dzl * dzl)
        dist = tl * ray_len
        normal = np.zeros((lit.size, 3), dtype=F32)
        albedo = np.zeros((lit.size, 3), dtype=F32)
        surface_lit, index_lit, face_lit = surface[lit], index[lit], face[lit]
        groups = {
            "ground": (surface_lit == ROAD_SURFACE) | (surface_lit == SIDEWALK) | (surface_lit == KERB),
            "box": surface_lit == BOX,
            "cylinder": surface_lit == CYLINDER,
            "sphere": surface_lit == SPHERE,
        }
        # The group shaders use the distance only for texture footprints.
        fp_dist = dist * (footprint_scale if np.isscalar(footprint_scale) else footprint_scale[lit])
        geo = (px, py, pz, fp_dist.astype(F32, copy=False), ray_len, dxl, dyl, dzl)
        for name, mask in groups.items():
            sel = np.flatnonzero(mask)
            if sel.size == 0:
                continue
            fn = getattr(self, f"_{name}")
            n, a = fn(sel, [g[sel] for g in geo], surface_lit[sel], index_lit[sel], face_lit[sel])
            normal[sel], albedo[sel] = n, a
        # Explicit dot products (no BLAS: nothing thread-count dependent).
        lambert = np.clip(normal[:, 0] * self.sun[0] + normal[:, 1] * self.sun[1] + normal[:, 2] * self.sun[2], 0, None)
        sky_light = F32(0.75) - F32(0.25) * normal[:, 1]  # facing up (y down) sees more sky
        radiance = albedo * (self.ambient * sky_light + self.sun_strength * lambert)[:, None]
        haze = (F32(1.0) - np.exp(-dist / F32(HAZE_DISTANCE)))[:, None]
        out[lit] = radiance + (self.haze - radiance) * haze
        return out

    @staticmethod
    def _footprints(normal: np.ndarray, dist, ray_len, dx, dy, dz, fx) -> tuple[np.ndarray, np.ndarray]:
        """Isotropic footprint (geometric mean of the pixel's extents) and the along-view extent, metres."""
        cos = np.abs(normal[:, 0] * dx + normal[:, 1] * dy + normal[:, 2] * dz) / ray_len
        cos = np.maximum(cos, F32(0.02))
        base = dist / fx
        return (base / np.sqrt(cos)).astype(F32, copy=False), (base / cos).astype(F32, copy=False)

    def _ground(self, sel, geo, surface, index, face):
        px, py, pz, dist, ray_len, dx, dy, dz = geo
        road = self.scene.road
        _, hx, hz = road.terrain.height_and_gradient(px, pz)
        normal = np.stack([-hx, -np.ones_like(hx), -hz], -1)
        normal /= np.linalg.norm(normal, axis=1, keepdims=True)
        s, d, near = road.road_coords(px, pz)
        is_kerb = surface == KERB
        if np.any(is_kerb):
            _, _, psi, _ = road.frame_at(s[is_kerb])
            side = np.sign(d[is_kerb])
            normal[is_kerb] = np.stack([-side * np.cos(psi), np.zeros_like(psi), side * np.sin(psi)], -1)
        normal = normal.astype(F32, copy=False)
        fp, fp_along = self._footprints(normal, dist, ray_len, dx, dy, dz, self.fx)
        albedo = np.zeros((sel.size, 3), dtype=F32)
        seed = self.scene.ground_seed
        rep = self.scene.in_repetitive(s)
        m = surface == ROAD_SURFACE
        if np.any(m):
            base = tx.asphalt(px[m], pz[m], fp[m], seed, self.asphalt_base)
            paint = tx.road_markings(s[m], d[m], fp[m], fp_along[m], road.lane_width, rep[m])
            albedo[m] = base + (tx.WHITE_PAINT - base) * paint[:, None]
        # Paving gives way to the verge at the sidewalk's outer edge, blended over the pixel footprint.
        edge = F32(road.half_width + road.sidewalk_width)
        verge_share = np.where(near, tx.box_coverage(np.abs(d), edge, F32(1e6), fp), F32(1.0))
        on_sidewalk = surface == SIDEWALK
        m = np.flatnonzero(on_sidewalk & (verge_share < 1))
        if m.size:
            albedo[m] = tx.sidewalk(s[m], d[m], px[m], pz[m], fp[m], seed + 1, self.slab, self.sidewalk_base, rep[m])
        m = np.flatnonzero(on_sidewalk & (verge_share > 0))
        if m.size:
            albedo[m] = tx.mix(albedo[m], tx.verge(px[m], pz[m], fp[m], seed + 2), verge_share[m])
        if np.any(is_kerb):
            albedo[is_kerb] = tx.kerb(s[is_kerb], py[is_kerb], fp[is_kerb], seed + 3)
        return normal, albedo

    def _box(self, sel, geo, surface, index, face):
        px, py, pz, dist, ray_len, dx, dy, dz = geo
        index = index.astype(np.intp)  # the native index type: no conversion in every gather
        b, b32 = self.scene.boxes, self.box32
        take = lambda name: np.take(b32[name], index, axis=0)  # noqa: E731
        c, s = take("cos"), take("sin")
        rel_x, rel_z = px - take("cx"), pz - take("cz")
        lx, lz = c * rel_x - s * rel_z, s * rel_x + c * rel_z
        ly = py - take("cy")
        axis = face // 2
        sign = np.where(face % 2 == 1, F32(1.0), F32(-1.0))
        normal = np.zeros((sel.size, 3), dtype=F32)
        on_x, on_y, on_z = axis == 0, axis == 1, axis == 2
        normal[on_x, 0], normal[on_x, 2] = (c * sign)[on_x], (-s * sign)[on_x]
        normal[on_y, 1] = sign[on_y]
        normal[on_z, 0], normal[on_z, 2] = (s * sign)[on_z], (c * sign)[on_z]
        fp, _ = self._footprints(normal, dist, ray_len, dx, dy, dz, self.fx)
        kind = np.take(b.kind, index)
        v = take("base_y") - py  # height above the ground at the object
        hx, hz = take("hx"), take("hz")
        u = np.where(on_x, lz + hz, lx + hx)
        face_width = np.where(on_x, 2 * hz, 2 * hx)
        albedo = np.zeros((sel.size, 3), dtype=F32)
        m = np.flatnonzero(kind == BUILDING)
        if m.size:
            im = index[m]
            params = {name: b32[name][im] for name in ("colour", "colour2", "floor_height", "window_spacing",
                                                       "window_size", "brick_size")}
            params.update(seed=b.seed[im], style=b.style[im])
            front = face[m] == b32["front_code"][im]
            wall = tx.facade(u[m], v[m], fp[m], face_width[m], b32["wall_top"][im], params, front)
            top = np.flatnonzero(on_y[m])
            if top.size:
                wall[top] = tx.roof(px[m][top], pz[m][top], fp[m][top])
            albedo[m] = wall
        m = np.flatnonzero(kind == CAR_BODY)
        if m.size:
            albedo[m] = tx.car_body(u[m], v[m], fp[m], face_width[m], b32["colour"][index[m]], b.seed[index[m]],
                                    face[m])
        m = np.flatnonzero(kind == CAR_CABIN)
        if m.size:
            albedo[m] = tx.car_cabin(u[m], v[m], face_width[m], fp[m], b32["colour"][index[m]],
                                     b32["colour2"][index[m]], on_y[m])
        m = np.flatnonzero(kind == SIGN)
        if m.size:
            front = face[m] == 4  # the face towards the approaching camera (local -z)
            albedo[m] = tx.sign_plate(lx[m], ly[m], hx[m], fp[m], b32["colour"][index[m]], b32["colour2"][index[m]],
                                      front)
        return normal, albedo

    def _cylinder(self, sel, geo, surface, index, face):
        px, py, pz, dist, ray_len, dx, dy, dz = geo
        cyl = self.scene.cylinders
        nx = px - cyl.center[index, 0].astype(F32)
        nz = pz - cyl.center[index, 1].astype(F32)
        norm = np.sqrt(nx * nx + nz * nz) + F32(1e-6)
        normal = np.stack([nx / norm, np.zeros_like(nx), nz / norm], -1).astype(F32)
        fp, _ = self._footprints(normal, dist, ray_len, dx, dy, dz, self.fx)
        colour = cyl.colour[index].astype(F32)
        albedo = np.zeros((sel.size, 3), dtype=F32)
        kind = cyl.kind[index]
        for k, fn in ((POLE, tx.pole), (TRUNK, tx.bark)):
            m = kind == k
            if np.any(m):
                albedo[m] = fn(px[m], py[m], pz[m], normal[m], fp[m], colour[m])
        return normal, albedo

    def _sphere(self, sel, geo, surface, index, face):
        px, py, pz, dist, ray_len, dx, dy, dz = geo
        sp = self.scene.spheres
        rel = np.stack([px, py, pz], -1) - sp.center[index].astype(F32)
        normal = (rel / sp.radius[index, None].astype(F32)).astype(F32)
        fp, _ = self._footprints(normal, dist, ray_len, dx, dy, dz, self.fx)
        m = sp.kind[index] == CROWN
        albedo = np.zeros((sel.size, 3), dtype=F32)
        if np.any(m):
            albedo[m] = tx.foliage(px[m], py[m], pz[m], normal[m], fp[m], sp.colour[index[m]].astype(F32))
        return normal, albedo
