"""Re-planning a template's catch from the ball it sees: a warm-started Gauss-Newton step per update.

Catch conditioning (``balero.conditioning``) plans once, before the arm moves, from a ball hanging at rest; the
Drake world then decides, and a plan a few millimetres off misses. The presenter re-plans its catch to its own
swing; this module lets the robot do the same while it moves (docs/conditioning.md §5):

* The movement stays the template's own: with the drawn state noise fixed, the planned angles are
  ``Q(t) = Q_0(t) + sum_j eps_j QG_j(t)`` (``CatchConditionedSampler``'s linear structure), so a plan is its
  whitened initial state ``eps`` and its norm says how typical it is, as for conditioning.
* With ``future_noise`` (the default) an update may also change the state noise of the steps still to come, along
  the few directions of least noise that move the joints at the predicted catch (docs/conditioning.md §5.8): the
  rest of a movement is the template's current state and its noise yet to come. A plan keeps its noise change.
* An update at time t_u changes ``eps`` by ``d``, blended in over ``blend_time`` by a quintic smooth step that
  starts at t_u: the part already executed is untouched and the reference's angles, velocities and accelerations
  stay continuous. Only the rest of the movement changes.
* The forward model (``balero.ballistics.predict``) starts at the *observed* ball state, at its capture time,
  along the cup path of the current plan, and along the same plan moved by a small step in each of the H
  directions (one batch; a batch of 36 paths costs about 1.4x one path).
* The catch residual r (m) is the ball's offset from the cup axis where it comes down through the rim plane
  (linearised along its relative velocity at the base plan's crossing), or, without a crossing, its position
  relative to a point above the rim at its highest; where the flight meets the cup's outside on its way up, also
  how far inside the cup's footprint the ball passes then. Its finite-difference Jacobian J (4 x H) gives a Gauss-Newton
  step, in J's row space only (the change that moves the catch, nothing else), that minimises
  ``|r + J d|^2 / (2 sigma^2) + |eps + d|^2 / 2``, the second term the template's prior; sigma grows with how
  far ahead the catch is and how noisy the sensor (a far, uncertain prediction moves the plan less). The step is
  capped at ``max_step`` whitened units.
* The step is tried before it is taken: at full, half and quarter length, each from the kinematics at its own
  changed angles, in one batch of the forward model; the length of the lowest objective is taken, or none
  (``line_search``).
* A plan predicted to catch, well centred, is kept as it is; while the ball stays where that prediction had it,
  later updates skip the prediction ("confirmed"), and without a catch event in sight an update continues the last
  prediction by one period instead of repeating it ("scanned").
* Once the ball is seen in the cup, re-planning stops and the arm runs down to rest (``run_down``).
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import time

import numpy as np
from pydrake.trajectories import PiecewisePolynomial

from balero import ballistics
from balero.arm import POSITION_LOWER_LIMITS, POSITION_UPPER_LIMITS
from balero.learn.threads import single_threaded_blas
from balero.sim.kinematics import cup_poses
from balero.sim.reference_checks import LIMIT_MARGIN
from balero.sim.template_source import SmoothingOperator, smooth_joint_trajectory
from balero.planned_reference import Plan, smooth_step

__all__ = ["CatchReplanningModel", "Plan", "ReplanConfig", "add_settings_argument", "replan_setting",
           "smooth_step"]

_JOINT_STEP = 1e-6
"""Finite-difference step of the arm's kinematics (rad)."""


@dataclasses.dataclass(frozen=True)
class ReplanConfig:
    """Settings of the re-planner.

    Attributes:
        period: time between updates (s). Default 0.1.
        blend_time: how long an update's change takes to blend in (s); at most ``period``, so that each update
            starts from a settled plan. Default 0.1.
        prediction_step: the forward model's step (s). Default 1e-3, the Drake world's: at 2 ms the predicted
            outcome of 3 of 4 catch-conditioned movements of a quick library changed (their swings last 1-2 s).
        max_horizon: the forward model looks this far past the observation (s). Default 4, the whole of a
            movement (the longest demonstrations last 3 s) from its start, so that the first updates, while the
            first posture is held and the ball hangs still, can re-plan the whole throw.
        tail: and at most this long past the movement's end, while the final posture is held (s). Default 0.3.
        fd_step: finite-difference step of the Jacobian (whitened units). Default 0.1.
        max_step: largest change of eps per update (whitened units). Default 1.0.
        lead_in_max_step: the same for an update whose change is blended in before the movement starts (while the
            first posture is held): nothing has moved yet, and the next update re-linearises at the changed plan
            before anything does, so a longer step risks only that update's accuracy. None: ``max_step``.
            Default None.
        residual_noise: sigma of the catch residual for a catch seen at once (m). Default 0.003.
        model_error_rate: growth of the forward model's own error with the time to the catch (m/s). Default 0.01.
        position_noise, velocity_noise: the sensor's errors (m, m/s) the re-planner allows for (they add to sigma);
            the diagram sets them from its ball sensor. Default 0.
        centring: a predicted catch entering within this fraction of the clearance of the cup axis is kept.
            Default 0.5.
        max_tilt: a predicted catch with the cup tilted more than this at entry (rad) is not one. Default 0.25.
        leverage: a Gauss-Newton step uses only the directions in which a step of ``max_step`` moves the residual
            by at least this fraction of its size (or of sigma): in the others the prior alone would move the plan.
            Default 0.25.
        hit_margin: where the predicted flight meets the cup's outside on its way up, before the catch event, the
            residual asks the ball to pass this far outside the cup's footprint at that moment (m). Default 0.01.
        graze_margin: where the predicted flight touches the cup on its way down before the catch event (a ball
            coming in low over the rim), the residual asks the ball to pass this far above the height at which it
            would touch (m); None leaves such contacts out of the residual. Default None.
        line_search: the Gauss-Newton step is tried in the forward model at full, half and quarter length (one
            batch of three paths) and the one of the lowest objective is taken, or none if none lowers it: far
            from a catch the residual is far from linear in eps, and a full step can make the catch worse.
            Default True.
        future_noise: the re-planner also changes the template's state noise over the rest of the movement, in the
            directions of least noise that move the joints at the predicted catch (the sampler's
            ``noise_directions``, one per joint the noise reaches), as well as the whitened initial state: the
            rest of a movement is the template's initial state *and* its noise yet to come (docs/conditioning.md
            §5.8). False changes eps alone (the earlier re-planner). Default True.
        limit_repair: a movement whose samples pass a joint limit by more than the door of ``TemplateSource``
            allows is first brought inside the limits by a least change of its initial state and state noise
            (``CatchConditionedSampler.within_limits``; the plan's ``limit_repair`` says by how much), instead of
            being refused: re-planning starts from a movement the arm can be asked to follow. False refuses it, as
            ``TemplateSource`` does. Default True.
        lead_in_iterations: while the first posture is held, an update takes up to this many Gauss-Newton steps,
            each re-linearised at the plan the last one reached (stopping at a predicted catch, or once the update
            has used 40 % of its period). Default 1.
        apex_margin: without a crossing of the rim plane, the residual aims the ball's highest point this far
            above the rim (m). Default 0.03.
        confirm_tolerance: after an update that kept the plan for a well-centred catch, later updates skip the
            prediction while the observed ball's deviation from the predicted one, carried to the entry time
            (dp + dv * time to entry), stays below this (m) and below twice what the sensor's noise explains.
            Default 0.004.
        crossing_radius: a crossing of the rim plane this near the cup axis (m) is the catch event; a ball that
            comes down only farther away is aimed by its highest point instead. Default 0.1.
        event_margin: once a catch event is predicted, the next update looks this far past it (s). Default 0.25.
        run_down: once the ball is seen in the cup, the arm keeps its joint velocity and runs it down to rest over
            this long (s), instead of the template's rest of the movement (a person's follow-through, timed to the
            person's own catch, which can throw the ball out again): at 0.5 s a cup moving at 2 m/s slows by at
            most 7.5 m/s^2, less than g, so the ball stays pressed to the bottom. None plays the template's rest
            as planned. Default 0.5.
        geometry: the forward model's sizes; default the Drake world's.
    """

    period: float = 0.1
    blend_time: float = 0.1
    prediction_step: float = 1e-3
    max_horizon: float = 4.0
    tail: float = 0.3
    fd_step: float = 0.1
    max_step: float = 1.0
    lead_in_max_step: float | None = None
    residual_noise: float = 0.003
    model_error_rate: float = 0.01
    position_noise: float = 0.0
    velocity_noise: float = 0.0
    centring: float = 0.5
    max_tilt: float = 0.25
    apex_margin: float = 0.03
    hit_margin: float = 0.01
    graze_margin: float | None = None
    line_search: bool = True
    future_noise: bool = True
    limit_repair: bool = True
    lead_in_iterations: int = 1
    leverage: float = 0.25
    confirm_tolerance: float = 0.004
    crossing_radius: float = 0.1
    event_margin: float = 0.25
    run_down: float | None = 0.5
    geometry: ballistics.CupBallGeometry | None = None

    def __post_init__(self):
        for name in ("period", "blend_time", "crossing_radius", "prediction_step", "max_horizon", "fd_step", "max_step",
                     "residual_noise", "centring", "max_tilt", "leverage"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be > 0 and finite, got {value}")
        for name in ("tail", "model_error_rate", "position_noise", "velocity_noise", "apex_margin", "hit_margin",
                     "confirm_tolerance", "event_margin"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise ValueError(f"{name} must be >= 0 and finite, got {value}")
        if isinstance(self.lead_in_iterations, bool) or int(self.lead_in_iterations) != self.lead_in_iterations \
                or self.lead_in_iterations < 1:
            raise ValueError(f"lead_in_iterations must be an integer >= 1, got {self.lead_in_iterations!r}")
        if self.graze_margin is not None and not (math.isfinite(self.graze_margin) and self.graze_margin >= 0):
            raise ValueError(f"graze_margin must be >= 0 and finite or None, got {self.graze_margin}")
        if self.lead_in_max_step is not None and not (math.isfinite(self.lead_in_max_step)
                                                      and self.lead_in_max_step > 0):
            raise ValueError(f"lead_in_max_step must be > 0 and finite or None, got {self.lead_in_max_step}")
        if self.run_down is not None and not (math.isfinite(self.run_down) and self.run_down > 0):
            raise ValueError(f"run_down must be > 0 s or None, got {self.run_down}")
        if self.blend_time > self.period + 1e-12:
            raise ValueError(f"blend_time ({self.blend_time} s) must not exceed period ({self.period} s): each "
                             "update starts from a settled plan")


def replan_setting(item: str) -> tuple:
    """``(field, value)`` of a ``ReplanConfig`` keyword argument written ``FIELD=VALUE`` (numbers, true/false,
    none): the ``type`` of the benchmarks' ``--set`` (:func:`add_settings_argument`).

    Raises:
        argparse.ArgumentTypeError: naming an item that is not ``FIELD=VALUE`` with FIELD one of ReplanConfig's
            fields (argparse prints it as the option's error).
    """
    fields = {f.name for f in dataclasses.fields(ReplanConfig)}
    words = {"true": True, "false": False, "none": None}
    field, _, value = item.partition("=")
    if field not in fields or not value:
        raise argparse.ArgumentTypeError(f"{item!r}: expected FIELD=VALUE with FIELD one of ReplanConfig's fields "
                                         f"({', '.join(sorted(fields))})")
    if value.lower() in words:
        return field, words[value.lower()]
    try:
        return field, int(value) if value.lstrip("-").isdigit() else float(value)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{item!r}: VALUE must be a number, true, false or none") from None


def add_settings_argument(parser: argparse.ArgumentParser, help: str | None = None) -> None:
    """Adds ``--set FIELD=VALUE ...`` (``ReplanConfig`` fields) to a benchmark's parser; ``dict(args.set)`` is then
    the keyword arguments."""
    parser.add_argument("--set", nargs="+", default=[], type=replan_setting, metavar="FIELD=VALUE",
                        help=help or "ReplanConfig fields (numbers, true/false, none), e.g. --set future_noise=false")


class CatchReplanningModel:
    """The re-planner's computations for one template component (no Drake system; see ``balero.sim.replanner``).

    Args:
        sampler: the component's ``balero.conditioning.CatchConditionedSampler`` (its linear structure G, QG).
        config: the re-planner's settings.
    """

    def __init__(self, sampler, config: ReplanConfig = ReplanConfig()):
        self.sampler = sampler
        self.config = config
        self.geometry = config.geometry or sampler.geometry
        self.sample_rate = sampler.sample_rate
        self.frame_times = sampler.times                    # (T,) from 0
        self.QG = sampler.QG                                # (H, T, 7) smoothed angles per direction
        self.hidden_dim = sampler.hidden_dim
        # End slopes of each direction's smoothing spline: with the values at the frame times they give the
        # same clamped cubic that smooth_joint_trajectory returns, so a plan's spline is a linear combination.
        slopes = []
        for g in sampler.G:
            velocity = smooth_joint_trajectory(self.frame_times, g).MakeDerivative(1)
            slopes.append(np.stack([velocity.value(self.frame_times[0])[:, 0],
                                    velocity.value(self.frame_times[-1])[:, 0]]))
        self.QG_slopes = np.stack(slopes)                   # (H, 2, 7)
        # the smoothing spline as a linear map, for the state-noise directions each update builds anew
        self._smoothing = SmoothingOperator(self.frame_times) if config.future_noise else None

    # ------------------------------------------------------------------------------------------- plans
    def initial_plan(self, base_movement: np.ndarray, eps: np.ndarray, start_time: float) -> Plan:
        """The plan of the movement ``base_movement + sum_j eps_j G_j`` started at ``start_time``.

        Args:
            base_movement: (T, 14) X_0, the template's movement for eps = 0 with the drawn noise (recorded units).
            eps: (H,) the whitened initial state.
            start_time: when the movement starts in the episode (s); its first posture is held before.
        """
        base = np.asarray(base_movement, dtype=float)
        eps = np.asarray(eps, dtype=float)
        T = len(self.frame_times)
        if base.shape != (T, 14):
            raise ValueError(f"base_movement must have shape ({T}, 14), got {base.shape}")
        if eps.shape != (self.hidden_dim,) or not np.all(np.isfinite(eps)):
            raise ValueError(f"eps must be {self.hidden_dim} finite values, got shape {eps.shape}")
        spline = smooth_joint_trajectory(self.frame_times, base)
        velocity = spline.MakeDerivative(1)
        base_angles = spline.vector_values(self.frame_times).T   # (T, 7)
        base_slopes = np.stack([velocity.value(self.frame_times[0])[:, 0],
                                velocity.value(self.frame_times[-1])[:, 0]])
        angles, P = self._spline(eps, start_time, base_angles, base_slopes)
        return Plan(eps=eps.copy(), angles=angles, P=P, P_d=P.MakeDerivative(1), P_dd=P.MakeDerivative(2),
                    D=None, D_d=None, D_dd=None, blend_start=-math.inf, blend_time=self.config.blend_time,
                    start_time=float(start_time), end_time=float(start_time + self.frame_times[-1]),
                    eps_initial=eps.copy(), base_angles=base_angles, base_slopes=base_slopes)

    def _spline(self, eps, start_time, base_angles, base_slopes):
        angles = base_angles + np.tensordot(eps, self.QG, axes=1)             # (T, 7)
        slopes = base_slopes + np.tensordot(eps, self.QG_slopes, axes=1)      # (2, 7)
        P = PiecewisePolynomial.CubicWithContinuousSecondDerivatives(
            start_time + self.frame_times, angles.T, slopes[0].reshape(7, 1), slopes[1].reshape(7, 1))
        return angles, P

    # ------------------------------------------------------------------------------------------ update
    def update(self, plan: Plan, t: float, ball_position, ball_velocity, capture_time: float,
               ball_in_cup: bool = False) -> Plan:
        """One re-planning update at time ``t`` from the ball observed at ``capture_time`` (<= t).

        Returns the plan to follow. Each update appends to the plan's ``history`` a dict: t, kind, changed (bool),
        step (|d|), eps_norm (after), seconds (CPU time of the update), and for a full update also
        predicted_catch, entry_offset (m), entry_time (s), residual (|r|, m), sigma (m). ``kind`` is "confirmed"
        (the ball is where the last update's prediction of a well-centred catch had it: nothing to do),
        "scanned" (the last prediction, continued by one period, still shows no catch event: nothing to do),
        "kept" (a full prediction, and the plan kept) or "step" (a full prediction and a Gauss-Newton step).
        """
        # An update's products are small (7 by a few thousand at most): BLAS's threads add more synchronisation
        # than they save, and their CPU time, which the update's budget counts, is taken from the simulation.
        with single_threaded_blas():
            return self._update(plan, t, ball_position, ball_velocity, capture_time, ball_in_cup)

    def _update(self, plan: Plan, t: float, ball_position, ball_velocity, capture_time: float,
                ball_in_cup: bool = False) -> Plan:
        """:meth:`update`, with BLAS held to one thread."""
        if plan.done:
            return plan
        cfg = self.config
        t0_cpu = time.process_time()
        full_end = min(capture_time + cfg.max_horizon, plan.end_time + cfg.tail)
        if ball_in_cup:
            # A caught ball is kept by a cup that comes to rest gently (see ReplanConfig.run_down).
            run_down = {} if cfg.run_down is None else {"run_down_start": float(t), "run_down": cfg.run_down,
                                                          "run_down_from": plan.state(t)}
            return dataclasses.replace(plan, done=True, **run_down)
        if t > plan.end_time + cfg.tail or full_end - capture_time < 10 * cfg.prediction_step:
            return dataclasses.replace(plan, done=True)
        whole_rest = capture_time + cfg.max_horizon >= plan.end_time + cfg.tail

        def finish(new_plan, kind, **fields):
            noise_norm = 0.0 if new_plan.noise_change is None else float(np.linalg.norm(new_plan.noise_change))
            record = {"t": float(t), "kind": kind, "changed": kind == "step", "step": 0.0,
                      "eps_norm": float(np.linalg.norm(new_plan.eps)), "noise_change_norm": noise_norm, **fields,
                      "seconds": time.process_time() - t0_cpu}
            return dataclasses.replace(new_plan, history=plan.history + (record,))

        if self._still_confirmed(plan, ball_position, ball_velocity, capture_time):
            return finish(plan, "confirmed", predicted_catch=True)
        if not whole_rest and plan.scan is not None:
            scan = self._continued_scan(plan, ball_position, ball_velocity, capture_time, full_end)
            if scan is not None:
                return finish(dataclasses.replace(plan, scan=scan), "scanned", predicted_catch=False)
        # Once a catch event is known, predicting far past it buys nothing: look a little past it (and fall
        # back to the whole horizon if the event has moved beyond).
        end = full_end
        if math.isfinite(plan.event_time):
            end = min(full_end, max(plan.event_time + cfg.event_margin, capture_time + 20 * cfg.prediction_step))
        # With future_noise, the noise directions for the last update's catch event join the prediction's batch
        # (the event moves little between updates; without one, they are built once the event is known)
        early = self._directions(plan, t, plan.event_time)
        pred, cup, axis0, residuals, event_step = self._predict(plan, t, capture_time, end, whole_rest,
                                                                ball_position, ball_velocity, early)
        if residuals is None and end < full_end:
            end = full_end
            pred, cup, axis0, residuals, event_step = self._predict(plan, t, capture_time, end, whole_rest,
                                                                    ball_position, ball_velocity, early)
        caught = bool(pred.caught[0])
        if caught:
            k = min(max(int(round((pred.entry_time[0] - capture_time) / cfg.prediction_step)), 0), len(axis0) - 1)
            caught = math.acos(float(np.clip(axis0[k, 2], -1.0, 1.0))) <= cfg.max_tilt
        fields = {"predicted_catch": caught, "entry_offset": float(pred.entry_offset[0]),
                  "entry_time": float(pred.entry_time[0])}
        event_time = capture_time + event_step * cfg.prediction_step if residuals is not None else math.inf
        if residuals is None:
            # no catch event in sight: remember the prediction, so that the next update can continue it
            scan = None if whole_rest else (capture_time, pred.ball_path[0], pred.final_velocity[0], end)
            return finish(dataclasses.replace(plan, scan=scan, confirmed=None, event_time=math.inf), "kept",
                          residual=float("nan"), sigma=float("nan"), **fields)
        ahead = event_step * cfg.prediction_step
        sigma = math.sqrt(cfg.residual_noise ** 2 + cfg.position_noise ** 2 + (cfg.velocity_noise * ahead) ** 2
                          + (cfg.model_error_rate * ahead) ** 2)
        r0 = residuals[0]
        # A catch predicted well centred, or centred within what the prediction can tell this far ahead, is kept;
        # so is a near miss the sensor's noise alone could explain: a later, nearer view will tell.
        noise = math.hypot(cfg.position_noise, cfg.velocity_noise * ahead)
        near_miss = (noise > 0 and residuals[0, 2] == 0.0 and residuals[0, 3] == 0.0
                     and float(np.linalg.norm(r0)) <= pred.clearance + 2.0 * noise)
        if near_miss and not caught:
            return finish(dataclasses.replace(plan, scan=None, confirmed=None, event_time=event_time), "kept",
                          residual=float(np.linalg.norm(r0)), sigma=sigma, **fields)
        if caught and pred.entry_offset[0] <= max(cfg.centring * pred.clearance, sigma, 2.0 * noise):
            well_centred = pred.entry_offset[0] <= cfg.centring * pred.clearance
            confirmed = (capture_time, pred.ball_path[0], float(pred.entry_time[0])) if well_centred else None
            return finish(dataclasses.replace(plan, scan=None, confirmed=confirmed, event_time=event_time), "kept",
                          residual=float(np.linalg.norm(r0)), sigma=sigma, **fields)
        n_steps = cup.shape[1]
        J = (residuals[1:] - r0).T / cfg.fd_step                                   # (4, H [+ M])
        directions = early
        if not early.noise.shape[0]:
            directions = self._directions(plan, t, event_time)
            if directions.noise.shape[0]:
                J = np.hstack([J, self._noise_jacobian(plan, t, capture_time, n_steps, directions, whole_rest,
                                                       ball_position, ball_velocity)])
        if directions.noise.shape[0]:
            fields["noise_directions"] = int(directions.noise.shape[0])
        lead_in = t + cfg.blend_time <= plan.start_time
        max_step = cfg.lead_in_max_step if lead_in and cfg.lead_in_max_step is not None else cfg.max_step
        d = np.zeros_like(directions.coords)
        new, r_now, J_now, searched, limited = plan, r0, J, {}, False
        for iteration in range(cfg.lead_in_iterations if lead_in else 1):
            # While the first posture is held nothing has moved: further Gauss-Newton steps, each re-linearised
            # at the plan the last one reached, are taken in the same update (their changes blend in as one).
            step = self._gauss_newton_step(J_now, r_now, directions.coords + d, sigma, max_step)
            if cfg.line_search and np.any(step):
                fraction = self._line_search(new, t, capture_time, n_steps, step, r_now, sigma, whole_rest,
                                             ball_position, ball_velocity, directions, directions.coords + d)
                if iteration == 0:
                    searched["step_fraction"] = fraction
                step = fraction * step
            if not np.any(step):
                break
            moved = self._changed(plan, d + step, t, directions)
            if moved is None:  # the step would take the rest of the movement past a joint limit
                limited = True
                break
            d, new = d + step, moved
            searched["iterations"] = iteration + 1
            if iteration + 1 == cfg.lead_in_iterations or time.process_time() - t0_cpu > 0.4 * cfg.period:
                break
            again, _, _, residuals_again, _ = self._predict(new, t, capture_time, end, whole_rest, ball_position,
                                                            ball_velocity, directions)
            if residuals_again is None or bool(again.caught[0]):
                break
            r_now = residuals_again[0]
            J_now = (residuals_again[1:] - r_now).T / cfg.fd_step
        if not np.any(d):  # no informative direction, no step that helps, or one that would leave the joint limits
            return finish(dataclasses.replace(plan, scan=None, confirmed=None, event_time=event_time), "kept",
                          residual=float(np.linalg.norm(r0)), sigma=sigma, limits=limited, **searched, **fields)
        return finish(dataclasses.replace(new, scan=None, confirmed=None, event_time=event_time), "step",
                      residual=float(np.linalg.norm(r0)), sigma=sigma, step_norm=float(np.linalg.norm(d)),
                      **searched, **fields)

    LINE_SEARCH_FRACTIONS = (1.0, 0.5, 0.25)
    """The step lengths :meth:`_line_search` tries, as fractions of the Gauss-Newton step."""

    def _line_search(self, plan, t, capture_time, n_steps, d, r0, sigma, whole_rest, position, velocity,
                     directions: "_Directions | None" = None, x: np.ndarray | None = None) -> float:
        """The fraction of the step ``d`` (one of ``LINE_SEARCH_FRACTIONS``, or 0) whose predicted catch has the
        lowest objective ``|r|^2 / (2 sigma^2) + |x + d|^2 / 2``, each fraction's residual at its own event; ``x``
        are the plan's coordinates along ``directions`` (:meth:`_directions`).

        Each fraction's cup path comes from the arm's kinematics at its own changed angles (the Jacobian's
        linearisation is good for the finite differences' small steps, not for a whole step: a step four times
        too long looks better than it is along it), and the three share one batch of the forward model over the
        update's ``n_steps`` prediction steps from ``capture_time``; a fraction without a catch event does not
        count."""
        cfg = self.config
        if directions is None:
            directions, x = self._eps_directions(plan), plan.eps
        fractions = np.array(self.LINE_SEARCH_FRACTIONS)
        grid = capture_time + np.arange(n_steps) * cfg.prediction_step
        paths = self._changed_cup_paths(plan, t, grid, fractions[:, None] * d[None], directions.angles)
        pred = ballistics.predict(paths, cfg.prediction_step, self.geometry, start_time=capture_time, trace=True,
                                  ball_start=(position, velocity))
        rel = pred.ball_path - paths

        def objective(r, eps):
            return float(r @ r) / (2.0 * sigma ** 2) + 0.5 * float(eps @ eps)

        best, lowest = 0.0, objective(r0, x)
        for fraction, path in zip(fractions, rel):
            r, _ = self._residuals(path[None], apex=whole_rest)
            if r is None:
                continue
            value = objective(r[0], x + fraction * d)
            if value < lowest:
                best, lowest = float(fraction), value
        return best

    def _changed_cup_paths(self, plan: Plan, t: float, grid: np.ndarray, changes: np.ndarray,
                           directions: np.ndarray) -> np.ndarray:
        """Cup paths (C, S, 3) on a grid of times of the plan with each of ``changes`` (C, N) along ``directions``
        (N, T, 7) blended in from ``t`` (as :meth:`_cup_paths` blends), from the kinematics at the changed angles,
        interpolated linearly between frames."""
        frames, index, weight = self._frame_window(plan, grid)
        blend = self._blend(plan, t, frames)
        angles = plan.angles[frames][None] + blend[None, :, None] * np.einsum("ch,hfj->cfj", changes,
                                                                               directions[:, frames])
        position, _ = cup_poses(angles)                                                      # (C, F, 3)
        return _between_frames(position, index, weight)

    def _frame_window(self, plan: Plan, grid: np.ndarray):
        """The frames a grid of times spans, and where each time falls between them: (frames (F,), index (S,)
        into them, weight (S, 1)) with a value at time j ``v[index[j]] (1 - weight[j]) + v[index[j] + 1]
        weight[j]`` (:func:`_between_frames`); the frame times clipped to the movement's."""
        u = np.clip((grid - plan.start_time) * self.sample_rate, 0.0, len(self.frame_times) - 1.0)
        first, last = int(np.floor(u[0])), min(int(np.ceil(u[-1])) + 1, len(self.frame_times) - 1)
        first = min(first, last - 1)
        index = np.minimum(np.floor(u).astype(int) - first, last - first - 1)
        return np.arange(first, last + 1), index, (u - first - index)[:, None]

    def _blend(self, plan: Plan, t: float, frames: np.ndarray) -> np.ndarray:
        """(F,) how much of a change made at ``t`` each of these frames has (the smooth step over blend_time)."""
        return smooth_step((plan.start_time + self.frame_times[frames] - t) / self.config.blend_time)[0]

    def _predict(self, plan, t, capture_time, end, whole_rest, position, velocity, directions=None):
        """The forward model's batch over [capture_time, end), along the plan and the plan changed along each of
        ``directions`` (default the H initial-state directions): (prediction, cup paths, the plan's cup axis,
        residuals (1 + N, 4) or None, event step)."""
        cfg = self.config
        grid = capture_time + np.arange(0.0, end - capture_time, cfg.prediction_step)
        cup, axis0 = self._cup_paths(plan, t, grid, None if directions is None else directions.angles)
        pred = ballistics.predict(cup, cfg.prediction_step, self.geometry, start_time=capture_time, trace=True,
                                  ball_start=(position, velocity))
        # Without a crossing of the rim plane the residual aims the ball's highest point over the rim; that is
        # only right if the prediction saw the whole rest of the movement (not a swing of the pumping phase).
        residuals, event_step = self._residuals(pred.ball_path - cup, apex=whole_rest)
        return pred, cup, axis0, residuals, event_step

    def _continued_scan(self, plan, position, velocity, capture_time, full_end):
        """The last update's prediction without a catch event, continued to ``full_end`` along the plan, if the
        ball observed now is where it predicted and the continuation shows no crossing either; else None."""
        start, path, final_velocity, scan_end = plan.scan
        cfg = self.config
        k = int(round((capture_time - start) / cfg.prediction_step))
        if not 1 <= k < len(path):
            return None
        ahead = max(scan_end - capture_time, 0.0)
        predicted_velocity = (path[k] - path[k - 1]) / cfg.prediction_step
        innovation = (np.asarray(position) - path[k]) + (np.asarray(velocity) - predicted_velocity) * ahead
        if float(np.linalg.norm(innovation)) >= max(cfg.confirm_tolerance * 5.0,
                                                    2.0 * math.hypot(cfg.position_noise, cfg.velocity_noise * ahead)):
            return None
        last = start + (len(path) - 1) * cfg.prediction_step
        if full_end - last < 2 * cfg.prediction_step:
            return plan.scan
        grid = last + np.arange(0.0, full_end - last, cfg.prediction_step)
        cup = self._plan_cup_path(plan, grid)
        more = ballistics.predict(cup[None], cfg.prediction_step, self.geometry, start_time=last, trace=True,
                                  ball_start=(path[-1], final_velocity))
        z = np.concatenate([path[-1:] - cup[:1], more.ball_path[0] - cup])[:, 2]
        if np.any((z[:-1] >= self.geometry.depth) & (z[1:] < self.geometry.depth)):
            return None  # an event came into sight: a full update
        return (start, np.concatenate([path, more.ball_path[0][1:]]), more.final_velocity[0], full_end)

    def _plan_cup_path(self, plan: Plan, grid: np.ndarray) -> np.ndarray:
        """The plan's cup path (S, 3) on a grid of times, interpolated linearly between frames."""
        frames, index, weight = self._frame_window(plan, grid)
        position, _ = cup_poses(plan.angles[frames])
        return _between_frames(position, index, weight)

    def _still_confirmed(self, plan: Plan, position, velocity, capture_time: float) -> bool:
        """Whether the ball observed now is where the last update, which kept the plan for a well-centred catch,
        predicted it, within what the sensor's noise explains: then a new prediction would find the same."""
        if plan.confirmed is None:
            return False
        start, path, entry_time = plan.confirmed
        cfg = self.config
        k = int(round((capture_time - start) / cfg.prediction_step))
        if not 1 <= k < len(path) or not capture_time < entry_time:
            return False
        ahead = entry_time - capture_time
        predicted_velocity = (path[k] - path[k - 1]) / cfg.prediction_step
        innovation = (np.asarray(position) - path[k]) + (np.asarray(velocity) - predicted_velocity) * ahead
        tolerance = max(cfg.confirm_tolerance,
                        2.0 * math.hypot(cfg.position_noise, cfg.velocity_noise * ahead))
        return float(np.linalg.norm(innovation)) < tolerance

    def _cup_paths(self, plan: Plan, t: float, grid: np.ndarray, directions: np.ndarray | None = None
                   ) -> tuple[np.ndarray, np.ndarray]:
        """Cup paths (1 + N, S, 3) on the prediction grid: the plan, then the plan with a change of ``fd_step``
        in each of the N ``directions`` (N, T, 7; default the H initial-state directions QG) blended in from
        ``t``; and the plan's cup axis (S, 3).

        The changed paths use the arm's kinematics linearised at the plan (a change of 0.1 whitened units moves a
        joint by millirads, whose second-order effect on the cup is far below a millimetre): 8 postures a frame
        instead of 1 + H."""
        cfg = self.config
        frames, index, weight = self._frame_window(plan, grid)
        blend = self._blend(plan, t, frames)                                                # (F,)
        Q = plan.angles[frames]                                                             # (F, 7)
        postures = np.concatenate([Q[None], Q[None] + _JOINT_STEP * np.eye(7)[:, None, :]])  # (8, F, 7)
        position, axis = cup_poses(postures)
        jacobian = (position[1:] - position[0]) / _JOINT_STEP                               # (7, F, 3)
        directions = self.QG if directions is None else directions
        change = np.einsum("hfj,jfc->hfc", directions[:, frames], jacobian)               # (N, F, 3)
        paths = position[0][None] + np.concatenate(
            [np.zeros((1, len(frames), 3)), cfg.fd_step * blend[None, :, None] * change])
        fine = _between_frames(paths, index, weight)
        axis0 = _between_frames(axis[0], index, weight)
        return fine, axis0

    def _residuals(self, rel: np.ndarray, apex: bool = True):
        """(1 + H, 4) catch residuals of the paths, ball relative to cup ``rel`` (P, S, 3), at the base path's
        event, and the event's step on the grid; (None, 0) when the base path has no usable event.

        Columns 0-2: the event's offset (a crossing's offset from the cup axis, z 0; or the apex's from its aim).
        Column 3: where the base path meets the cup's outside on its way up before the event, how far inside the
        cup's footprint (plus ``hit_margin``) each path's ball is at that step, along the base ball's radial
        direction (0 for every path when the base path meets nothing): the forward model's flight passes
        through the cup, so a crossing aimed at the axis alone can be one the ball never reaches."""
        g, dt = self.geometry, self.config.prediction_step
        z = rel[0, :, 2]
        down = np.flatnonzero((z[:-1] >= g.depth) & (z[1:] < g.depth)) + 1
        nearest = math.inf
        if down.size:
            # In a pumping swing the ball may come down past the rim's height beside the cup before the throw
            # meant for the catch: the event is the crossing nearest the cup axis, the ball's best chance.
            offsets = np.linalg.norm(self._crossing_offsets(rel[:1], down)[0], axis=1)
            k, nearest = int(down[np.argmin(offsets)]), float(offsets.min())
        r = np.zeros((len(rel), 4))
        if nearest <= self.config.crossing_radius:
            r[:, :2] = self._crossing_offsets(rel, np.array([k]))[:, 0]
        else:
            k = int(np.argmax(z))
            if k == 0 or not apex:
                return None, 0
            r[:, :3] = rel[:, k] - np.array([0.0, 0.0, g.depth + self.config.apex_margin])
        r[:, 3] = self._hit_residuals(rel, k)
        if self.config.graze_margin is not None and not np.any(r[:, 3]):
            r[:, 3] = self._graze_residuals(rel, k)
        return r, k

    def _graze_residuals(self, rel: np.ndarray, event_step: int) -> np.ndarray:
        """(P,) column 3 of :meth:`_residuals` for a base path that touches the cup's solid on its way down before
        ``event_step`` (a ball coming in low over the rim): each path's height at the base path's first such
        step, less the height at which the ball clears the rim plus ``graze_margin`` (negative: too low); zeros
        without such a contact. Raising the ball there does not fight the aim at the axis, as a radial push
        would."""
        g = self.geometry
        base = rel[0, 1:event_step]
        rho = np.hypot(base[:, 0], base[:, 1])
        falling = base[:, 2] <= rel[0, :max(event_step - 1, 0), 2]
        solid = ballistics.touches_cup(base[:, 2], rho, g) & falling & (base[:, 2] > g.depth - g.ball_radius)
        if not solid.any():
            return np.zeros(len(rel))
        j = int(np.argmax(solid)) + 1
        return rel[:, j, 2] - (g.depth + g.ball_radius + self.config.graze_margin)

    def _hit_residuals(self, rel: np.ndarray, event_step: int) -> np.ndarray:
        """(P,) column 3 of :meth:`_residuals`: at the base path's first contact with the cup's solid before
        ``event_step`` (``ballistics.touches_cup``) while the ball rises relative to the cup (it would pass
        through the wall or the bottom on its way up), each path's radial offset along the base ball's radial
        direction less the footprint's radius plus ``hit_margin`` (negative: inside it); zeros without such a
        contact. A contact on the way down, a graze of the rim, is the crossing residual's to mend: pushing the
        ball out of the footprint there would fight the aim at the axis."""
        g = self.geometry
        base = rel[0, 1:event_step]
        rho = np.hypot(base[:, 0], base[:, 1])
        rising = base[:, 2] > rel[0, :max(event_step - 1, 0), 2]
        solid = ballistics.touches_cup(base[:, 2], rho, g) & rising
        if not solid.any():
            return np.zeros(len(rel))
        j = int(np.argmax(solid)) + 1
        radial = rel[0, j, :2]
        if float(np.hypot(*radial)) < 1e-3:  # straight below the bottom: out along the ball's horizontal motion
            radial = rel[0, j, :2] - rel[0, j - 1, :2]
        unit = radial / max(float(np.hypot(*radial)), 1e-12)
        return rel[:, j, :2] @ unit - (g.outer_radius + g.ball_radius + self.config.hit_margin)

    def _crossing_offsets(self, rel: np.ndarray, steps: np.ndarray) -> np.ndarray:
        """(P, len(steps), 2) where each path's ball, moving as at each of these steps, crosses the rim plane,
        relative to the cup axis (m): its offset at the step, carried back along its relative velocity."""
        g, dt = self.geometry, self.config.prediction_step
        v = (rel[:, steps] - rel[:, steps - 1]) / dt
        vz = np.where(v[..., 2] < -1e-6, v[..., 2], -1e-6)
        lift = (rel[:, steps, 2] - g.depth) / vz                                       # time back to the plane
        return rel[:, steps, :2] - v[..., :2] * lift[..., None]

    def _gauss_newton_step(self, J, r0, eps, sigma, max_step) -> np.ndarray:
        """d in the row space of J minimising |r0 + J d|^2 / (2 sigma^2) + |eps + d|^2 / 2, capped at max_step.

        Only directions in which a full step moves the residual by ``leverage`` (a quarter) of what needs removing
        count: in a direction the catch hardly depends on, the prior term alone would pull eps towards the
        template's mean, a change of the movement that buys no catch."""
        U, S, Vt = np.linalg.svd(J, full_matrices=False)
        keep = S * max_step >= self.config.leverage * max(float(np.linalg.norm(r0)), sigma)
        U, S, Vt = U[:, keep], S[keep], Vt[keep]
        if not S.size:
            return np.zeros_like(eps)
        c = -(S * (U.T @ r0) / sigma ** 2 + Vt @ eps) / (S ** 2 / sigma ** 2 + 1.0)
        d = Vt.T @ c
        norm = float(np.linalg.norm(d))
        if norm > max_step:
            d *= max_step / norm
        return d

    def _changed(self, plan: Plan, d: np.ndarray, t: float, directions: "_Directions | None" = None) -> Plan | None:
        """The plan with ``d`` along ``directions`` (default the initial-state directions) blended in from ``t``,
        or None if its remaining angles would leave the limits."""
        H = self.hidden_dim
        directions = self._eps_directions(plan) if directions is None else directions
        eps = plan.eps + d[:H]
        noise_change = plan.noise_change
        if directions.noise.shape[0]:
            noise_change = (0.0 if noise_change is None else noise_change) + np.tensordot(d[H:], directions.noise,
                                                                                          axes=1)
        angles = plan.angles + np.tensordot(d, directions.angles, axes=1)
        rest = plan.start_time + self.frame_times >= t
        rest[max(int(np.argmax(rest)) - 1, 0)] = True
        Q = angles[rest]
        if np.any(Q < POSITION_LOWER_LIMITS - LIMIT_MARGIN) or np.any(Q > POSITION_UPPER_LIMITS + LIMIT_MARGIN):
            return None
        D_angles = angles - plan.angles
        D_slopes = np.tensordot(d, directions.slopes, axes=1)
        D = PiecewisePolynomial.CubicWithContinuousSecondDerivatives(
            plan.start_time + self.frame_times, D_angles.T, D_slopes[0].reshape(7, 1), D_slopes[1].reshape(7, 1))
        D_d, D_dd = D.MakeDerivative(1), D.MakeDerivative(2)
        # splines are linear in their data: the new plan's is the old one's plus the change's
        return dataclasses.replace(plan, eps=eps, angles=angles, P=plan.P + D, P_d=plan.P_d + D_d,
                                   P_dd=plan.P_dd + D_dd, D=D, D_d=D_d, D_dd=D_dd, blend_start=float(t),
                                   noise_change=noise_change)

    def _directions(self, plan: Plan, t: float, event_time: float) -> "_Directions":
        """What an update at ``t`` may change: the H initial-state directions, and with ``future_noise`` the
        state noise's directions after the frame of ``t`` that move the joints at the frame of the catch event
        (``CatchConditionedSampler.noise_directions``); with the plan's coordinates along them."""
        if self._smoothing is None or not math.isfinite(event_time):
            return self._eps_directions(plan)
        T = len(self.frame_times)
        after = min(max(int(math.floor((t - plan.start_time) * self.sample_rate)), 0), T - 1)
        target = min(max(int(round((event_time - plan.start_time) * self.sample_rate)), 0), T - 1)
        if target <= after:
            return self._eps_directions(plan)
        noise, X = self.sampler.noise_directions(after, target)
        if not noise.shape[0]:
            return self._eps_directions(plan)
        angles, slopes = self._smoothing(X[:, :, :7], X[:, :, 7:])                 # (M, T, 7), (M, 2, 7)
        coords = (np.zeros(len(noise)) if plan.noise_change is None
                  else noise.reshape(len(noise), -1) @ plan.noise_change.ravel())
        return _Directions(np.concatenate([self.QG, angles]), np.concatenate([self.QG_slopes, slopes]), noise,
                           np.concatenate([plan.eps, coords]))

    def _eps_directions(self, plan: Plan) -> "_Directions":
        """The initial-state directions alone, with the plan's eps."""
        return _Directions(self.QG, self.QG_slopes, np.zeros((0, 1, self.hidden_dim)), plan.eps)

    def _noise_jacobian(self, plan, t, capture_time, n_steps, directions, whole_rest, position, velocity):
        """(4, M) the catch residual's finite-difference Jacobian along the state-noise directions, at the base
        path's event (one batch of 1 + M paths, as the initial-state directions' in :meth:`_predict`)."""
        cfg = self.config
        grid = capture_time + np.arange(n_steps) * cfg.prediction_step
        cup, _ = self._cup_paths(plan, t, grid, directions.angles[self.hidden_dim:])
        pred = ballistics.predict(cup, cfg.prediction_step, self.geometry, start_time=capture_time, trace=True,
                                  ball_start=(position, velocity))
        residuals, _ = self._residuals(pred.ball_path - cup, apex=whole_rest)
        if residuals is None:
            return np.zeros((4, directions.noise.shape[0]))
        return (residuals[1:] - residuals[0]).T / cfg.fd_step


@dataclasses.dataclass(frozen=True)
class _Directions:
    """The directions an update may change a plan along: angles (N, T, 7) and end slopes (N, 2, 7) of each (the
    H initial-state directions first, then M state-noise ones), the noise sequences (M, steps, H) of the last M,
    and the plan's coordinates (N,) along them (eps, then the noise change's projections)."""

    angles: np.ndarray
    slopes: np.ndarray
    noise: np.ndarray
    coords: np.ndarray


def _between_frames(values: np.ndarray, index: np.ndarray, weight: np.ndarray) -> np.ndarray:
    """``values`` (..., F, 3) at frames, linearly interpolated to the times of ``CatchReplanningModel._frame_window``
    (its ``index`` (S,) and ``weight`` (S, 1)): (..., S, 3)."""
    return values[..., index, :] * (1.0 - weight) + values[..., index + 1, :] * weight
