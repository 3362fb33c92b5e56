"""Camera trajectory along the road: KITTI-like driving at 10 Hz.

Speed varies smoothly within [speed_min, speed_max] metres per frame and drops in turns (bounded lateral
acceleration); the car keeps to the right lane with a little smooth wander; pitch and roll follow the
terrain plus a small smooth jitter. Poses are camera-to-world in the scene frame (x right, y down,
z forward); the writer re-bases them so the first pose is the identity.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .road import Road, TurnPlan, plan_road

MAX_LATERAL_ACCEL = 2.5  # m/s^2 in turns


@dataclass
class Trajectory:
    road: Road
    turns: list[TurnPlan]
    poses: np.ndarray  # (N, 4, 4) camera-to-world, scene frame
    arc_length: np.ndarray  # (N,) road arc length s of each frame
    lateral: np.ndarray  # (N,) lateral offset d of the camera


def smooth_signal(rng: np.random.Generator, n: int, period_range: tuple[float, float], terms: int = 4) -> np.ndarray:
    """A smooth zero-mean signal of n samples in about [-1, 1]: a sum of random sinusoids."""
    t = np.arange(n, dtype=np.float64)
    out = np.zeros(n)
    for _ in range(terms):
        period = rng.uniform(*period_range)
        out += np.sin(2 * np.pi * t / period + rng.uniform(0, 2 * np.pi))
    return out / np.sqrt(terms * 0.5) / 1.5


def rotation_ypr(yaw: np.ndarray, pitch: np.ndarray, roll: np.ndarray) -> np.ndarray:
    """R = Ry(yaw) Rx(pitch) Rz(roll), (N, 3, 3): yaw > 0 turns right, pitch > 0 looks up (y is down)."""
    cy, sy = np.cos(yaw), np.sin(yaw)
    cp, sp = np.cos(pitch), np.sin(pitch)
    cr, sr = np.cos(roll), np.sin(roll)
    one, zero = np.ones_like(yaw), np.zeros_like(yaw)
    ry = np.stack([np.stack([cy, zero, sy], -1), np.stack([zero, one, zero], -1), np.stack([-sy, zero, cy], -1)], -2)
    rx = np.stack([np.stack([one, zero, zero], -1), np.stack([zero, cp, -sp], -1), np.stack([zero, sp, cp], -1)], -2)
    rz = np.stack([np.stack([cr, -sr, zero], -1), np.stack([sr, cr, zero], -1), np.stack([zero, zero, one], -1)], -2)
    return ry @ rx @ rz


def speed_profile(
    rng: np.random.Generator, road: Road, n_frames: int, speed_min: float, speed_max: float, fps: float
) -> np.ndarray:
    """Arc length of the lane centre at each frame (n_frames,), starting at s = 0."""
    mid, amp = 0.5 * (speed_min + speed_max), 0.5 * (speed_max - speed_min)
    free = mid + amp * np.clip(smooth_signal(rng, n_frames, (60.0, 300.0)), -1, 1)
    s = np.zeros(n_frames)
    speed = np.zeros(n_frames)
    v = free[0]
    for i in range(1, n_frames):
        # Look ahead 2 s for curvature: brake before the turn, not in it.
        ahead = s[i - 1] + np.linspace(0.0, 2.0 * fps * v, 8)
        kappa = np.abs(road.frame_at(ahead)[3]).max()
        v_turn = np.sqrt(MAX_LATERAL_ACCEL / max(kappa, 1e-6)) / fps
        target = np.clip(min(free[i], v_turn), speed_min, speed_max)
        v += np.clip(target - v, -0.04, 0.03)  # bounded (de)celeration per frame
        speed[i] = v
        s[i] = s[i - 1] + v
    return s


def generate_trajectory(
    rng: np.random.Generator,
    n_frames: int,
    speed_min: float = 0.6,
    speed_max: float = 1.4,
    camera_height: float = 1.65,
    fps: float = 10.0,
) -> Trajectory:
    """Plan a road and drive a camera along it for ``n_frames`` frames.

    Returns a Trajectory whose ``poses`` are (n_frames, 4, 4) camera-to-world in the scene frame.
    """
    road_length = n_frames * speed_max * 1.05 + 260.0  # beyond the last frame: what the camera sees ahead
    road, turns = plan_road(rng, road_length)
    s = speed_profile(rng, road, n_frames, speed_min, speed_max, fps)
    lane_centre = 0.5 * road.lane_width
    lateral = lane_centre + 0.15 * smooth_signal(rng, n_frames, (40.0, 160.0))
    # The lateral offset changes the travelled length in turns by (1 - kappa d); re-time so the camera's
    # own step length follows the planned speed profile.
    s = retime_for_offset(road, s, lateral)
    cx, cz, psi, _ = road.frame_at(s)
    x = cx + lateral * np.cos(psi)
    z = cz - lateral * np.sin(psi)
    h, hx, hz = road.terrain.height_and_gradient(x, z)
    forward = np.stack([np.sin(psi), np.cos(psi)], -1)
    right = np.stack([np.cos(psi), -np.sin(psi)], -1)
    slope_along = hx * forward[:, 0] + hz * forward[:, 1]
    slope_across = hx * right[:, 0] + hz * right[:, 1]
    # Lane-keeping yaw wiggle follows the lateral wander's derivative; pitch and roll ride the terrain.
    d_lateral = np.gradient(lateral)
    yaw = psi + np.arctan2(d_lateral, np.maximum(np.gradient(s), 1e-3)) + np.deg2rad(
        0.2
    ) * smooth_signal(rng, n_frames, (20.0, 80.0))
    pitch = np.arctan(slope_along) + np.deg2rad(0.35) * smooth_signal(rng, n_frames, (10.0, 50.0))
    roll = -np.arctan(slope_across) + np.deg2rad(0.35) * smooth_signal(rng, n_frames, (10.0, 50.0))
    bounce = 0.01 * smooth_signal(rng, n_frames, (6.0, 20.0))
    poses = np.tile(np.eye(4), (n_frames, 1, 1))
    poses[:, :3, :3] = rotation_ypr(yaw, pitch, roll)
    poses[:, 0, 3] = x
    poses[:, 1, 3] = -(h + camera_height + bounce)
    poses[:, 2, 3] = z
    return Trajectory(road=road, turns=turns, poses=poses, arc_length=s, lateral=lateral)


def retime_for_offset(road: Road, s: np.ndarray, lateral: np.ndarray) -> np.ndarray:
    """Arc lengths such that the offset path's cumulative length matches the centre-line plan ``s``."""
    fine = np.linspace(s[0], s[-1] * 1.2 + 5.0, max(int((s[-1] * 1.2 + 5.0) / 0.05), 10))
    lat = np.interp(fine, s, lateral)
    cx, cz, psi, _ = road.frame_at(fine)
    px, pz = cx + lat * np.cos(psi), cz - lat * np.sin(psi)
    travelled = np.concatenate([[0.0], np.cumsum(np.hypot(np.diff(px), np.diff(pz)))])
    return np.interp(s - s[0], travelled, fine)
