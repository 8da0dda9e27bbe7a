"""A re-planner's plan as the arm's reference: the template's movement for a whitened initial state, the last
change of it blended in by a smooth step, and the run-down to rest after a catch (docs/conditioning.md §5)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
from pydrake.trajectories import PiecewisePolynomial


def smooth_step(u):
    """The quintic smooth step s(u) = 10u^3 - 15u^4 + 6u^5 on [0, 1] (0 before, 1 after) and its first two
    derivatives in u: zero slope and curvature at both ends, so a change blended by it keeps the reference C^2."""
    u = np.clip(u, 0.0, 1.0)
    s = u ** 3 * (10.0 - 15.0 * u + 6.0 * u ** 2)
    ds = 30.0 * u ** 2 * (1.0 - u) ** 2
    dds = 60.0 * u * (1.0 - u) * (1.0 - 2.0 * u)
    return s, ds, dds


@dataclasses.dataclass(frozen=True, eq=False)
class Plan:
    """One plan of the rest of the movement, immutable (a re-planner's abstract state shares it, never copies).

    The reference at time t is ``P(t) - (1 - s) D(t)`` with s the smooth step of ``(t - blend_start) /
    blend_time``: the plan for ``eps`` once blended, the previous plan (``P - D``) before the blend started.
    Outside [start_time, end_time] the posture at the nearer end is held (moving only while a blend runs).

    Attributes:
        eps: (H,) the whitened initial state the plan is for.
        angles: (T, 7) the planned angles at the frame times (rad).
        P, D: 7x1 cubic PiecewisePolynomials (rad) of the plan and of its last change; D is None before any
            change. P_d, P_dd, D_d, D_dd: their derivatives.
        blend_start: when the last change started to blend in (s), -inf before any.
        blend_time: (s).
        done: no further update changes the plan (the ball is in the cup or the movement is over).
        history: one dict per update (see ``balero.replanning.CatchReplanningModel.update``).
        confirmed: (capture time, predicted ball path (S, 3) on the prediction grid from it, entry time) of the
            last update when it kept the plan for a well-centred catch, else None.
        scan: (capture time, predicted ball path (S, 3), the ball's velocity at its end, end time) of the last
            update that saw no catch event (and not the whole rest of the movement), else None.
        event_time: when the last full update predicted the catch event (s), inf if none.
        eps_initial: (H,) the plan's eps before any update.
        base_angles, base_slopes: (T, 7) and (2, 7): the smoothed angles of X_0 at the frame times and the end
            slopes of its spline (what every plan of this movement adds its eps to).
        run_down_start: when the ball was seen in the cup (s), inf before: from then on the reference keeps the
            joint velocity it had then, run down to rest by the smooth step over ``run_down`` seconds (the position
            and velocity stay continuous; the acceleration steps to the run-down's, which starts at 0).
        run_down: (s).
        run_down_from: (q, v) of the reference at ``run_down_start``.
        noise_change: (steps, H) how the plan's whitened state noise differs from the drawn one's (None: it does
            not; ``ReplanConfig.future_noise``, ``ReplanConfig.limit_repair``).
        limit_repair: how the movement was brought inside the joint limits before it started (steps,
            eps_change_norm, noise_change_norm), None when it was not (``ReplanConfig.limit_repair``).
    """

    eps: np.ndarray
    angles: np.ndarray
    P: PiecewisePolynomial
    P_d: PiecewisePolynomial
    P_dd: PiecewisePolynomial
    D: PiecewisePolynomial | None
    D_d: PiecewisePolynomial | None
    D_dd: PiecewisePolynomial | None
    blend_start: float
    blend_time: float
    start_time: float
    end_time: float
    done: bool = False
    history: tuple = ()
    confirmed: tuple | None = None
    scan: tuple | None = None
    event_time: float = math.inf
    eps_initial: np.ndarray | None = None
    base_angles: np.ndarray | None = None
    base_slopes: np.ndarray | None = None
    run_down_start: float = math.inf
    run_down: float = 0.5
    run_down_from: tuple | None = None
    noise_change: np.ndarray | None = None
    limit_repair: dict | None = None

    def __deepcopy__(self, memo):
        return self

    def reference(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(q, v, a) of the reference at time t: angles (rad), velocities (rad/s), accelerations (rad/s^2), (7,)."""
        q, v = self.state(t)
        return q, v, self.acceleration(t)

    def _blend(self, t: float):
        """(clamped time, inside the movement, s, ds/dt, d2s/dt2), s None when no blend runs at t."""
        inside = self.start_time <= t <= self.end_time
        tc = min(max(t, self.start_time), self.end_time)
        if self.D is None or t >= self.blend_start + self.blend_time:
            return tc, inside, None, 0.0, 0.0
        s, ds, dds = smooth_step((t - self.blend_start) / self.blend_time)
        return tc, inside, float(s), float(ds) / self.blend_time, float(dds) / self.blend_time ** 2

    def _position_velocity(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        tc, inside, s, ds, _ = self._blend(t)
        q = self.P.value(tc)[:, 0]
        v = self.P_d.value(tc)[:, 0] if inside else np.zeros(7)
        if s is not None:
            Dq = self.D.value(tc)[:, 0]
            Dv = self.D_d.value(tc)[:, 0] if inside else 0.0
            q = q - (1.0 - s) * Dq
            v = v - ((1.0 - s) * Dv - ds * Dq)
        return q, v

    def _acceleration(self, t: float) -> np.ndarray:
        tc, inside, s, ds, dds = self._blend(t)
        a = self.P_dd.value(tc)[:, 0] if inside else np.zeros(7)
        if s is not None:
            Dq = self.D.value(tc)[:, 0]
            Dv = self.D_d.value(tc)[:, 0] if inside else 0.0
            Da = self.D_dd.value(tc)[:, 0] if inside else 0.0
            a = a - ((1.0 - s) * Da - 2.0 * ds * Dv - dds * Dq)
        return a

    def state(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """(q, v) of the reference at time t (rad, rad/s), (7,) each."""
        if t > self.run_down_start:
            u = min((t - self.run_down_start) / self.run_down, 1.0)
            q, v = self.run_down_from
            # the velocity at the catch, run down to rest by the smooth step: q = q_h + v_h T integral_0^u (1 - s)
            return q + v * (self.run_down * float(u - u ** 4 * (2.5 - 3.0 * u + u ** 2))), v * (1.0 - smooth_step(u)[0])
        return self._position_velocity(t)

    def acceleration(self, t: float) -> np.ndarray:
        """The reference's acceleration at time t (rad/s^2), (7,)."""
        if t > self.run_down_start:
            u = min((t - self.run_down_start) / self.run_down, 1.0)
            return -self.run_down_from[1] * (float(smooth_step(u)[1]) / self.run_down)
        return self._acceleration(t)
