"""A scripted joint trajectory known to catch: jerk the cup up, step aside, come back under the ball."""

from __future__ import annotations

import functools

import numpy as np
from pydrake.multibody.tree import JacobianWrtVariable

from balero.sim.config import CUP_FRAME_NAME, DEFAULT_Q0, BaleroConfig


def _smoothstep(s):
    """Quintic minimum-jerk step 10 s^3 - 15 s^4 + 6 s^5, clipped to [0, 1]."""
    s = np.clip(s, 0.0, 1.0)
    return s ** 3 * (10.0 - 15.0 * s + 6.0 * s * s)


def _ramp_integral(t, t0, duration):
    """Integral over [t0, t] of smoothstep((tau - t0) / duration) (s)."""
    # The smoothstep is antisymmetric about its midpoint, so its integral is the linear ramp's plus a correction
    # that vanishes at both ends; integrate numerically on a fine grid instead of carrying the closed form.
    grid = np.linspace(t0, t0 + duration, 401)
    cumulative = np.concatenate([[0.0], np.cumsum(np.diff(grid) * 0.5 * (
        _smoothstep((grid[1:] - t0) / duration) + _smoothstep((grid[:-1] - t0) / duration)))])
    inside = np.interp(t, grid, cumulative)
    return np.where(t > t0 + duration, cumulative[-1] + (t - t0 - duration), np.where(t < t0, 0.0, inside))


def scripted_cup_path(times, *, launch_speed: float = 3.6, hold: float = 0.3, return_time: float = 0.66,
                      dodge: float = 0.10, drop: float = 0.15) -> np.ndarray:
    """Cup-frame offsets from the start posture (m), shape (T, 3): x forward, y lateral, z up.

    Hold still for ``hold`` s; accelerate upwards to ``launch_speed`` in 0.12 s and stop in 0.08 s (peak
    deceleration about 9 g > g, so the string goes slack and the ball flies); sink by ``drop`` over 0.25 s for more
    relative height; from 0.16 s after the launch start, step forward by ``dodge`` in 0.08 s so the rising ball
    passes beside the cup; at ``return_time`` come back under the ball in 0.12 s.
    """
    t = np.asarray(times, dtype=float)
    up, down = 0.12, 0.08
    z = launch_speed * (_ramp_integral(t, hold, up) - _ramp_integral(t, hold + up, down))
    z = z - drop * _smoothstep((t - hold - up - down) / 0.25)
    x = dodge * (_smoothstep((t - hold - 0.16) / 0.08) - _smoothstep((t - return_time) / 0.12))
    return np.stack([x, np.zeros_like(t), z], axis=1)


def cup_path_to_joints(times, offsets, *, q_start=DEFAULT_Q0, config: BaleroConfig | None = None,
                       posture_weight: float = 1e-2, iterations: int = 8) -> np.ndarray:
    """Damped least-squares IK of a cup path with the cup's orientation held at its start orientation.

    Each sample is solved by a few Gauss-Newton steps warm-started from the previous one; the spare degree of
    freedom is pulled towards ``q_start`` (a weak posture term), which keeps the elbow where it started.

    Args:
        times: sample times (s), shape (T,).
        offsets: cup position offsets from the start (m), shape (T, 3).
        q_start: start posture (rad), shape (7,).
        config: for the control plant; default ``BaleroConfig()``.
        posture_weight: weight of the posture term relative to the cup task. Default 1e-2.
        iterations: Gauss-Newton steps per sample. Default 8.

    Returns:
        Joint angles (rad), shape (T, 7).
    """
    from balero.sim.scene import MakeControlPlant

    plant = MakeControlPlant(config)
    context = plant.CreateDefaultContext()
    cup = plant.GetFrameByName(CUP_FRAME_NAME)
    world = plant.world_frame()
    q = np.asarray(q_start, dtype=float).copy()
    plant.SetPositions(context, q)
    X_W0 = cup.CalcPoseInWorld(context)
    out = np.empty((len(times), 7))
    for i, offset in enumerate(np.asarray(offsets, dtype=float)):
        p_target = X_W0.translation() + offset
        for _ in range(iterations):
            plant.SetPositions(context, q)
            X = cup.CalcPoseInWorld(context)
            # 6-D error: orientation (axis-angle of R_target R^T, in the world) and position.
            rot_err = (X_W0.rotation() @ X.rotation().inverse()).ToAngleAxis()
            err = np.concatenate([rot_err.axis() * rot_err.angle(), p_target - X.translation()])
            J = plant.CalcJacobianSpatialVelocity(context, JacobianWrtVariable.kV, cup, [0, 0, 0], world, world)
            # Minimise |J dq - err|^2 + w |q + dq - q_start|^2 (posture), damped.
            A = J.T @ J + (posture_weight + 1e-6) * np.eye(7)
            dq = np.linalg.solve(A, J.T @ err + posture_weight * (np.asarray(q_start) - q))
            q = q + dq
            if np.linalg.norm(err) < 1e-7:
                break
        out[i] = q
    return out


@functools.lru_cache(maxsize=8)
def _scripted_catch_cached(launch_speed, return_time, dodge, sample_rate, duration):
    times = np.arange(0.0, duration + 0.5 / sample_rate, 1.0 / sample_rate)
    q = cup_path_to_joints(times, scripted_cup_path(times, launch_speed=launch_speed, return_time=return_time,
                                                    dodge=dodge))
    times.setflags(write=False)
    q.setflags(write=False)
    return times, q


def scripted_catch(*, launch_speed: float = 3.8, return_time: float = 0.70, dodge: float = 0.10,
                   sample_rate: float = 200.0, duration: float = 1.2) -> tuple[np.ndarray, np.ndarray]:
    """A joint trajectory that catches the ball in the default world (the one the tests use).

    ``simulate_episode(scripted_catch()).caught`` is True: jerk the cup up (the ball flies), step forward, come
    back under the falling ball (see ``scripted_cup_path``), mapped to the arm by ``cup_path_to_joints`` from
    ``DEFAULT_Q0``.

    Args:
        launch_speed: peak upward cup speed (m/s). Default 3.8.
        return_time: when the cup starts back under the ball (s). Default 0.70.
        dodge: forward side-step (m). Default 0.10.
        sample_rate: samples per second (Hz). Default 200.
        duration: trajectory length (s). Default 1.2.

    Returns:
        ``(times, q)``: times (s), shape (T,), and joint angles (rad), shape (T, 7); read-only arrays.
    """
    return _scripted_catch_cached(float(launch_speed), float(return_time), float(dodge), float(sample_rate),
                                  float(duration))
