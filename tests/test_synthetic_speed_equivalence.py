"""The generator's fast paths give bit for bit what the straightforward versions they replaced give.

Each reference below is the earlier (slower) code, kept here so that the optimised one can be checked
element for element on the same machine (no stored hashes, which would depend on the CPU's SIMD).
"""

from __future__ import annotations

import json
import warnings
from dataclasses import asdict

import numpy as np
import pytest

from fusionvo.data.synthetic import SyntheticConfig, noise, render, road, workers
from fusionvo.data.synthetic.render import (
    NO_HIT,
    SKY,
    HitBuffer,
    _safe_inverse,
    _screen_rects,
    intersect_ground,
    world_rays,
)
from fusionvo.data.synthetic.samples import sample_blocks
from fusionvo.data.synthetic.sensor import depth_from_samples
from fusionvo.data.synthetic.sequence import build_sequence_renderer

F32 = np.float32


@pytest.fixture(scope="module")
def sequences():
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # 64 x 192 is not divisible by 32: fine here
        cfgs = {ss: SyntheticConfig(height=64, width=192, num_train=2, num_val=0, num_test=0, frames=(30, 30),
                                    supersample=ss, hard_fraction=0.3, workers=1) for ss in (2, 3)}
    return {ss: [build_sequence_renderer(cfg, i) for i in (0, 1)] for ss, cfg in cfgs.items()}


FRAMES = (0, 14, 29)


# --- references: the earlier implementations -------------------------------------------------------


def _blocks(a: np.ndarray, f: int) -> np.ndarray:
    h, w = a.shape[0] // f, a.shape[1] // f
    return a.reshape(h, f, w, f).transpose(0, 2, 1, 3).reshape(h * w, f * f)


def reference_depth(hits: HitBuffer, f: int, max_ratio: float = 1.05) -> np.ndarray:
    h, w, k = hits.t.shape[0] // f, hits.t.shape[1] // f, f * f
    samples, ids = _blocks(hits.t, f), _blocks(hits.surface_id(), f)
    safe = np.where(np.isfinite(samples), samples, F32(1.0))
    inv = np.zeros(h * w, dtype=F32)
    for j in range(k):
        inv += F32(1.0) / safe[:, j]
    ok = np.isfinite(samples).all(-1) & ((ids == ids[:, :1]).all(-1) | (safe.max(-1) / safe.min(-1) < max_ratio))
    return np.where(ok, F32(k) / inv, 0).astype(F32).reshape(h, w)


def reference_shade_pixels(shader, rays, hits: HitBuffer, f: int) -> np.ndarray:
    h, w, k = hits.t.shape[0] // f, hits.t.shape[1] // f, f * f
    t, surface, index, face = (_blocks(a, f) for a in (hits.t, hits.surface, hits.index, hits.face))
    dx, dy, dz = (_blocks(a, f) for a in (rays.dx, rays.dy, rays.dz))
    same = (surface == surface[:, :1]).all(1) & (index == index[:, :1]).all(1) & (face == face[:, :1]).all(1)
    finite = np.isfinite(t[:, 0])
    safe_t = np.where(np.isfinite(t), t, F32(1.0))
    ground = (surface[:, 0] == 1) | (surface[:, 0] == 2)  # ROAD_SURFACE, SIDEWALK
    uniform = same & (~finite | ground | (safe_t.max(1) / safe_t.min(1) < 1.02))
    one, many = np.flatnonzero(uniform), np.flatnonzero(~uniform)
    inv_mean = np.zeros(one.size, dtype=F32)
    for j in range(k):
        inv_mean += F32(1.0) / safe_t[one, j]

    def centre(a):
        total = np.zeros(one.size, dtype=F32)
        for j in range(k):
            total += a[one, j]
        return total * F32(1.0 / k)

    cat = np.concatenate
    out_samples = shader.shade_samples(
        rays.origin, cat([centre(dx), dx[many].ravel()]), cat([centre(dy), dy[many].ravel()]),
        cat([centre(dz), dz[many].ravel()]),
        cat([np.where(finite[one], F32(k) / inv_mean, F32(np.inf)), t[many].ravel()]),
        cat([surface[one, 0], surface[many].ravel()]), cat([index[one, 0], index[many].ravel()]),
        cat([face[one, 0], face[many].ravel()]),
        footprint_scale=cat([np.full(one.size, 1.25, dtype=F32), np.ones(many.size * k, dtype=F32)]),
    )
    out = np.zeros((h * w, 3), dtype=F32)
    out[one] = out_samples[: one.size]
    edge = out_samples[one.size :].reshape(many.size, k, 3)
    total = np.zeros((many.size, 3), dtype=F32)
    for j in range(k):
        total += edge[:, j]
    out[many] = total * F32(1.0 / k)
    return out.reshape(h, w, 3)


def reference_cast(renderer, pose: np.ndarray) -> HitBuffer:
    """The ground first (every ray), then the objects where strictly nearer."""
    rays = world_rays(renderer.camera_dirs, pose)
    renderer._inv_dy = _safe_inverse(rays.dy)
    t, surface = intersect_ground(renderer.scene, rays, renderer.max_distance)
    hits = HitBuffer(t=t, surface=surface, index=np.full(t.shape, NO_HIT, dtype=np.int32),
                     face=np.zeros(t.shape, dtype=np.int8))
    args = (pose, renderer.K, renderer.height, renderer.width, renderer.supersample, renderer.max_distance)
    for corners, (centre, radius), hit_fn in zip(
        (renderer._box_corners, renderer._cyl_corners, renderer._sph_corners), renderer._bounds,
        (renderer._hit_box, renderer._hit_cylinder, renderer._hit_sphere),
    ):
        rel = centre - pose[:3, 3]
        near = (np.linalg.norm(rel, axis=1) < renderer._reach + radius) & ((rel * pose[:3, 2]).sum(1) > -radius)
        ids = np.flatnonzero(near)
        for k, rect in zip(ids, _screen_rects(corners[ids], *args)):
            if rect[0] < rect[1] and rect[2] < rect[3]:
                hit_fn(rays, hits, int(k), rect)
    hits.t[hits.t > renderer.max_distance] = np.inf
    hits.surface[~np.isfinite(hits.t)] = SKY
    return hits


def reference_fbm(x, y, footprint, seed, base_wavelength, octaves, gain=0.5):
    def value_noise(x, y, seed):
        x0, y0 = np.floor(x), np.floor(y)
        fx, fy = x - x0, y - y0
        sh = noise.seed_hash(seed)
        hx = x0.astype(np.int32).astype(np.uint32) * noise._PRIME_X
        hy_raw = y0.astype(np.int32).astype(np.uint32) * noise._PRIME_Y
        hx1, hy, hy1 = hx + noise._PRIME_X, hy_raw ^ sh, (hy_raw + noise._PRIME_Y) ^ sh
        a, b, c, d = (noise._finish(v) for v in (hx ^ hy, hx1 ^ hy, hx ^ hy1, hx1 ^ hy1))
        ux, uy = fx * fx * (F32(3.0) - F32(2.0) * fx), fy * fy * (F32(3.0) - F32(2.0) * fy)
        top, bottom = a + (b - a) * ux, c + (d - c) * ux
        return top + (bottom - top) * uy

    total = np.zeros_like(x)
    amplitude, wavelength = 1.0, base_wavelength
    seed = np.asarray(seed)
    for octave in range(octaves):
        weight = noise.detail_weight(footprint, wavelength)
        where = np.flatnonzero(weight > 0)
        if where.size == 0:
            break
        scale, s = F32(1.0 / wavelength), seed + 101 * octave
        if where.size > 0.6 * x.size:
            total += F32(2.0 * amplitude) * (value_noise(x * scale, y * scale, s) - F32(0.5)) * weight
        else:
            n = value_noise(x[where] * scale, y[where] * scale, s if s.ndim == 0 else s[where])
            total[where] += F32(2.0 * amplitude) * (n - F32(0.5)) * weight[where]
        amplitude *= gain
        wavelength *= 0.5
    return total * F32(1.0 / sum(gain**k for k in range(octaves)))


# --- the checks -------------------------------------------------------------------------------------


@pytest.mark.parametrize(("ss", "blocks"), [(2, None), (3, None), (2, (1000, 500))])
def test_cast_shading_and_depth_match_the_straightforward_versions(sequences, ss, blocks, monkeypatch):
    if blocks:  # small blocks of rays: many block boundaries
        monkeypatch.setattr(render, "GROUND_CHUNK", blocks[0])
        monkeypatch.setattr(render, "RECT_CHUNK", blocks[1])
    for seq in sequences[ss]:
        for frame in FRAMES:
            pose = seq.plan.trajectory.poses[frame]
            ref = reference_cast(seq.renderer, pose)
            rays, hits = seq.renderer.cast(pose)
            for name in ("t", "surface", "index", "face"):
                np.testing.assert_array_equal(getattr(hits, name), getattr(ref, name), err_msg=f"hits.{name}")
            blocks = sample_blocks(hits, ss)
            np.testing.assert_array_equal(depth_from_samples(hits.t, blocks), reference_depth(hits, ss))
            np.testing.assert_array_equal(seq.shader.shade_pixels(rays, hits, ss, blocks),
                                          reference_shade_pixels(seq.shader, rays, hits, ss))


def test_fbm_on_shrinking_octave_sets_matches_all_point_octaves():
    rng = np.random.default_rng(0)
    n = 5000
    x, y = (rng.uniform(-300, 300, n).astype(F32) for _ in range(2))
    footprint = np.exp(rng.uniform(np.log(1e-3), np.log(20.0), n)).astype(F32)
    footprint[:50] = 0.0  # every octave survives
    for seed in (7, rng.integers(1, 2**30, n)):
        for base, octaves, gain in ((5.0, 8, 1.0), (0.64, 6, 1.0), (9.0, 3, 0.5), (1.2, 6, 0.85)):
            np.testing.assert_array_equal(noise.fbm(x, y, footprint, seed, base, octaves, gain),
                                          reference_fbm(x, y, footprint, seed, base, octaves, gain))
    # Nothing survives the first octave: zeros, as before.
    np.testing.assert_array_equal(noise.fbm(x[:10], y[:10], np.full(10, 100.0, F32), 3, 1.0, 4), np.zeros(10, F32))


def test_dense_grid_lookup_matches_the_tiled_grid(monkeypatch):
    dense_road, _ = road.plan_road(np.random.default_rng(4), 400.0)
    rng = np.random.default_rng(1)
    x = rng.uniform(dense_road.x.min() - 80, dense_road.x.max() + 80, 20000).astype(F32)
    z = rng.uniform(dense_road.z.min() - 80, dense_road.z.max() + 80, 20000).astype(F32)
    x[:3] = [np.nan, np.inf, -np.inf]
    with np.errstate(invalid="ignore"):
        dense = dense_road.road_coords(x, z)
        assert dense_road._dense_grid is not None
        monkeypatch.setattr(road, "DENSE_GRID_CELLS", 0)
        tiled_road, _ = road.plan_road(np.random.default_rng(4), 400.0)
        tiled = tiled_road.road_coords(x, z)
    assert tiled_road._dense_grid is None
    for a, b in zip(dense, tiled):
        np.testing.assert_array_equal(a, b)


def test_workers_render_chunks_and_report_a_failing_task(tmp_path):
    done = []
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # 32 x 96 is not divisible by 32 in width: fine here
        cfg = SyntheticConfig(height=32, width=96, num_train=1, num_val=0, num_test=0, frames=(3, 3), workers=2)
    key = json.dumps(asdict(cfg), sort_keys=True)
    seq_dir = tmp_path / "sequences" / "00"
    (seq_dir / "image_2").mkdir(parents=True)
    (seq_dir / "depth").mkdir()
    workers.run_tasks([(key, str(tmp_path), 0, 0, 2), (key, str(tmp_path), 0, 2, 3)], 2, done.append)
    assert sorted(done) == [1, 2] and len(list((seq_dir / "image_2").iterdir())) == 3
    with pytest.raises(RuntimeError, match="synthetic worker failed on task"):
        workers.run_tasks([(key, str(tmp_path / "missing"), 0, 0, 1)], 1, done.append)
