"""One synthetic sequence: its plan (trajectory, conditions, scene) and the rendering of its frames.

Every random draw comes from generators seeded by (seed, sequence index[, frame]), so any process can
rebuild the same plan and render any frame range of it byte-identically.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from .conditions import Conditions, plan_conditions
from .config import SyntheticConfig, intrinsics, is_hard_sequence
from .render import SceneRenderer
from .samples import sample_blocks
from .scene import Scene, build_scene
from .sensor import depth_from_samples, expose
from .shading import Shader
from .trajectory import Trajectory, generate_trajectory

VIEW_AHEAD = 150.0  # metres of scene built beyond the last camera position


def _streams(cfg: SyntheticConfig, index: int) -> list[np.random.Generator]:
    """Independent generators for: length, trajectory, conditions, scene, shader."""
    children = np.random.SeedSequence([cfg.seed, index]).spawn(5)
    return [np.random.default_rng(c) for c in children]


@dataclass
class MotionPlan:
    """What a sequence is without its scene: cheap to build (the writer needs it for poses and chunks)."""

    index: int
    n_frames: int
    trajectory: Trajectory
    conditions: Conditions
    sections: list[tuple[str, int, int]]

    @property
    def poses(self) -> np.ndarray:
        """(N, 4, 4) camera-to-world poses re-based so the first is the identity (KITTI convention)."""
        p = self.trajectory.poses
        first_inv = np.eye(4)
        first_inv[:3, :3] = p[0, :3, :3].T
        first_inv[:3, 3] = -p[0, :3, :3].T @ p[0, :3, 3]
        rebased = first_inv[None] @ p
        rebased[0] = np.eye(4)  # exactly, not to rounding
        return rebased


def plan_motion(cfg: SyntheticConfig, index: int) -> MotionPlan:
    rng_len, rng_traj, rng_cond, _, _ = _streams(cfg, index)
    n_frames = int(rng_len.integers(cfg.frames[0], cfg.frames[1] + 1))
    traj = generate_trajectory(rng_traj, n_frames, cfg.speed_min, cfg.speed_max, cfg.camera_height, cfg.fps)
    conditions, sections = plan_conditions(
        rng_cond, n_frames, is_hard_sequence(cfg, index), cfg.overexposure, cfg.low_light, cfg.repetitive,
        cfg.hard_fraction,
    )
    s = traj.arc_length
    for kind, start, length in sections:
        if kind == "repetitive":
            conditions.repetitive_ranges.append((float(s[start]) - 5.0, float(s[start + length - 1]) + 40.0))
    return MotionPlan(index=index, n_frames=n_frames, trajectory=traj, conditions=conditions, sections=sections)


@dataclass
class SequenceRenderer:
    cfg: SyntheticConfig
    plan: MotionPlan
    scene: Scene
    renderer: SceneRenderer
    shader: Shader

    def render(self, frame: int) -> tuple[np.ndarray, np.ndarray]:
        """Frame ``frame`` -> (RGB uint8 (H, W, 3), z-depth float32 (H, W) metres, 0 = sky/invalid)."""
        cfg, cond = self.cfg, self.plan.conditions
        rays, hits = self.renderer.cast(self.plan.trajectory.poses[frame])
        blocks = sample_blocks(hits, cfg.supersample) if cfg.supersample > 1 else None
        radiance = self.shader.shade_pixels(rays, hits, cfg.supersample, blocks)
        noise_rng = np.random.default_rng([cfg.seed, self.plan.index, frame, 7])
        image = expose(radiance, float(cond.gain[frame]), float(cond.darkness[frame]), noise_rng)
        depth = depth_from_samples(hits.t, blocks)
        return image, depth


def build_sequence_renderer(cfg: SyntheticConfig, index: int) -> SequenceRenderer:
    plan = plan_motion(cfg, index)
    _, _, _, rng_scene, rng_shader = _streams(cfg, index)
    road = plan.trajectory.road
    s_to = min(float(plan.trajectory.arc_length[-1]) + VIEW_AHEAD, road.s_end - 5.0)
    scene = build_scene(rng_scene, road, -15.0, s_to, plan.conditions.repetitive_ranges)
    K = intrinsics(cfg.height, cfg.width)
    renderer = SceneRenderer(scene, cfg.height, cfg.width, K, cfg.supersample, cfg.max_distance)
    shader = Shader(scene, float(K[0, 0]), rng_shader)
    return SequenceRenderer(cfg=cfg, plan=plan, scene=scene, renderer=renderer, shader=shader)


@lru_cache(maxsize=2)
def cached_sequence_renderer(cfg_key: str, index: int) -> SequenceRenderer:
    """Per-process cache keyed by the config's JSON (workers render several chunks of one sequence)."""
    import json
    import warnings

    with warnings.catch_warnings():  # the parent already warned about this config
        warnings.simplefilter("ignore")
        cfg = SyntheticConfig(**json.loads(cfg_key))
    return build_sequence_renderer(cfg, index)
