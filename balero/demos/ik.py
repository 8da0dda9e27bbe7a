"""Cup paths to joint trajectories: inverse kinematics with a natural posture, on balero.sim's control plant.

The presenter's arm is redundant for the cup task: the cup's position (3) and its upright axis (2) leave two
degrees of freedom (the elbow's swivel and the spin about the cup axis). A person resolves them with a
relaxed, habitual posture; so does this module:

* the start posture is solved with Drake's ``InverseKinematics`` (cup position and upright axis as
  constraints, nearest to the relaxed posture, within the joint limits);
* the movement is then followed with damped-least-squares differential IK at 1 kHz, with feedback on the
  task error, and the relaxed posture (plus a joint-limit repulsion) in the task's null space.

The plant is always ``balero.sim.MakeControlPlant``: balero.sim's scene builder is the only place a
MultibodyPlant is built.
"""

from __future__ import annotations

import dataclasses

import numpy as np
from pydrake.multibody.inverse_kinematics import InverseKinematics
from pydrake.multibody.tree import JacobianWrtVariable
from pydrake.solvers import Solve

from balero import sim

IK_STEP = 1e-3
"""Integration step of the differential IK (s)."""


@dataclasses.dataclass
class JointTrajectory:
    """A joint-space plan of the cup path.

    Attributes:
        times: (T,) s.
        q: (T, 7) joint angles (rad).
        cup_position: (T, 3) the cup position the angles reach, by forward kinematics (m, world).
        position_error: largest distance between the planned and reached cup position (m).
        tilt_error: largest angle between the cup axis and the vertical (rad).
        tilt: (T,) angle between the cup axis and the vertical (rad).
        max_speed_ratio: largest |qdot| / ``balero.sim.VELOCITY_LIMITS`` over joints and time, with qdot the
            finite difference of the returned samples.
        limit_margin: smallest distance of any joint to its limits (rad); < 0 means clipped at a limit.
    """

    times: np.ndarray
    q: np.ndarray
    cup_position: np.ndarray
    position_error: float
    tilt_error: float
    tilt: np.ndarray
    max_speed_ratio: float
    limit_margin: float

    def feasible(self, position_tolerance: float = 0.02, tilt_tolerance: float = 0.4) -> bool:
        """Near the path (default 2 cm: where the arm cannot follow exactly, the Drake rollout of what it can do
        decides), tilted at most `tilt_tolerance` (default 0.4 rad), within the joint speed limits."""
        return (self.position_error <= position_tolerance and self.tilt_error <= tilt_tolerance
                and self.max_speed_ratio <= 1.0)


class CupIK:
    """Inverse kinematics of the cup on balero.sim's control plant.

    Args:
        config: the world's configuration (for the control plant); default ``balero.sim.BaleroConfig()``.
        gain: task-error feedback of the differential IK (1/s), default 50.
        damping: damped-least-squares regulariser, default 1e-3.
        posture_gain: pull towards the relaxed posture in the null space (1/s), default 4.
        tilt_weight: weight of the cup-upright rows against the position rows, default 0.3.
    """

    def __init__(self, config: sim.BaleroConfig | None = None, gain: float = 50.0, damping: float = 1e-3,
                 posture_gain: float = 4.0, tilt_weight: float = 0.3):
        self.tilt_weight = tilt_weight
        self.config = config or sim.BaleroConfig()
        self.plant = sim.MakeControlPlant(self.config)
        self.context = self.plant.CreateDefaultContext()
        self.cup = self.plant.GetFrameByName(sim.CUP_FRAME_NAME)
        self.world = self.plant.world_frame()
        self.q_default = np.asarray(self.config.q0, dtype=float)
        self.lower = np.asarray(sim.POSITION_LOWER_LIMITS)
        self.upper = np.asarray(sim.POSITION_UPPER_LIMITS)
        self.gain, self.damping, self.posture_gain = gain, damping, posture_gain

    def cup_pose(self, q: np.ndarray):
        """World pose of the cup frame at angles `q` (7,): (position (3,), rotation matrix (3, 3))."""
        self.plant.SetPositions(self.context, np.asarray(q, dtype=float))
        X = self.cup.CalcPoseInWorld(self.context)
        return X.translation().copy(), X.rotation().matrix().copy()

    @property
    def default_cup_position(self) -> np.ndarray:
        """Where the default posture holds the cup (m, world), shape (3,)."""
        return self.cup_pose(self.q_default)[0]

    def solve_start(self, cup_position: np.ndarray, posture: np.ndarray) -> np.ndarray:
        """The posture (7,) that holds the cup upright at `cup_position`, nearest to `posture`.

        Raises:
            RuntimeError: if InverseKinematics finds no solution.
        """
        ik = InverseKinematics(self.plant, self.context, with_joint_limits=True)
        q = ik.q()
        ik.AddPositionConstraint(self.cup, np.zeros(3), self.world, np.asarray(cup_position) - 1e-4,
                                 np.asarray(cup_position) + 1e-4)
        ik.AddAngleBetweenVectorsConstraint(self.cup, [0.0, 0.0, 1.0], self.world, [0.0, 0.0, 1.0], 0.0, 1e-4)
        prog = ik.get_mutable_prog()
        prog.AddQuadraticErrorCost(np.eye(7), np.asarray(posture, dtype=float), q)
        prog.SetInitialGuess(q, np.clip(posture, self.lower, self.upper))
        result = Solve(prog)
        if not result.is_success():
            raise RuntimeError(f"InverseKinematics found no upright start posture at {np.round(cup_position, 3)}")
        return result.GetSolution(q)

    def follow(self, times: np.ndarray, cup_positions: np.ndarray, q_start: np.ndarray,
               posture: np.ndarray, output_period: float = 0.005) -> JointTrajectory:
        """Follows a cup path with differential IK.

        Args:
            times: (S,) sample times of the path (s), uniformly spaced by ``IK_STEP``.
            cup_positions: (S, 3) world positions of the cup frame (m).
            q_start: (7,) posture at times[0], holding the cup at cup_positions[0].
            posture: (7,) relaxed posture pulled towards in the null space (rad).
            output_period: sampling of the returned trajectory (s), default 5 ms (200 Hz).

        Returns:
            The JointTrajectory sampled every `output_period`.
        """
        times = np.asarray(times, dtype=float)
        path = np.asarray(cup_positions, dtype=float)
        dt = float(times[1] - times[0])
        vel = np.gradient(path, dt, axis=0)
        plant, ctx = self.plant, self.context
        q = np.asarray(q_start, dtype=float).copy()
        posture = np.asarray(posture, dtype=float)
        stride = max(int(round(output_period / dt)), 1)
        n_out = (len(times) - 1) // stride + 1
        q_out = np.empty((n_out, 7))
        p_out = np.empty((n_out, 3))
        tilt_out = np.empty(n_out)
        pos_err = tilt_err = 0.0
        margin = np.inf
        z_up = np.array([0.0, 0.0, 1.0])
        span = self.upper - self.lower
        for s in range(len(times)):
            plant.SetPositions(ctx, q)
            X = self.cup.CalcPoseInWorld(ctx)
            p, R = X.translation(), X.rotation().matrix()
            e_p = path[s] - p
            z_c = R[:, 2]
            pos_err = max(pos_err, float(np.linalg.norm(e_p)))
            tilt_err = max(tilt_err, float(np.arccos(np.clip(z_c @ z_up, -1.0, 1.0))))
            if s % stride == 0:
                q_out[s // stride], p_out[s // stride] = q, p
                tilt_out[s // stride] = np.arccos(np.clip(z_c @ z_up, -1.0, 1.0))
            if s == len(times) - 1:
                break
            J = plant.CalcJacobianSpatialVelocity(ctx, JacobianWrtVariable.kV, self.cup, np.zeros(3),
                                                  self.world, self.world)  # (6, 7): [w; v]
            # Task: cup velocity (3) and the two tilt rates (the spin about the cup's own axis is free). The tilt
            # rows are weighted down: near the edge of the workspace (overhead) a person tilts the cup rather
            # than miss the position; callers check the tilt where it matters (the catch).
            w = self.tilt_weight
            J_task = np.vstack([J[3:], w * (R[:, 0] @ J[:3]), w * (R[:, 1] @ J[:3])])
            w_err = np.cross(z_c, z_up)
            xdot = np.concatenate([vel[s + 1] + self.gain * e_p,
                                   [w * (R[:, 0] @ (self.gain * w_err)), w * (R[:, 1] @ (self.gain * w_err))]])
            # Null space: relaxed posture plus a repulsion from joint limits (within 15% of the range).
            u = (q - self.lower) / span
            repel = np.where(u < 0.15, (0.15 - u), 0.0) - np.where(u > 0.85, (u - 0.85), 0.0)
            null_dot = self.posture_gain * (posture - q) + 20.0 * repel * span
            active = np.ones(7, bool)
            for _ in range(3):
                # Joints at a limit and pushed outward are taken out of the solve (clamping), so the others
                # carry the task instead of the clipped joint silently dropping it.
                Ja = J_task * active
                JJt = Ja @ Ja.T + self.damping**2 * np.eye(5)
                J_pinv = Ja.T @ np.linalg.solve(JJt, np.eye(5))
                qdot = J_pinv @ xdot + ((np.eye(7) - J_pinv @ Ja) @ null_dot) * active
                q_next = q + qdot * dt
                out = active & (((q_next < self.lower) & (qdot < 0)) | ((q_next > self.upper) & (qdot > 0)))
                if not out.any():
                    break
                active &= ~out
            q = q + qdot * dt
            margin = min(margin, float(np.min(np.minimum(q - self.lower, self.upper - q))))
            q = np.clip(q, self.lower, self.upper)
        t_out = times[::stride][:n_out]
        # Speeds of what the controller is given (the sampled trajectory), not of single 1 kHz IK steps, whose
        # momentary spikes where a joint meets its limit are filtered out by the sampling and smoothing.
        speed = np.abs(np.gradient(q_out, t_out, axis=0)).max(axis=0)
        return JointTrajectory(times=t_out, q=q_out, cup_position=p_out, position_error=pos_err,
                               tilt_error=tilt_err, tilt=tilt_out,
                               max_speed_ratio=float(np.max(speed / np.asarray(sim.VELOCITY_LIMITS))),
                               limit_margin=margin if np.isfinite(margin) else 0.0)
