"""CatchReplanner: a template's movement that re-plans its catch from the ball it sees, as the arm's reference."""

from __future__ import annotations

import dataclasses

import numpy as np
from pydrake.common.value import Value
from pydrake.systems.framework import Context, EventStatus, LeafSystem, State

from balero.replanning import CatchReplanningModel, Plan, ReplanConfig
from balero.sim import reference_checks
from balero.sim.template_source import check_reference_samples
from balero.sim.kinematics import cup_poses


@dataclasses.dataclass(frozen=True, eq=False)
class PlannedMovement:
    """What a re-planning episode starts from: the movement ``base + sum_j eps_j G_j`` from ``start_time``.

    Attributes:
        base: (T, 14) X_0 of the template component the re-planner was built for (``ConditionedMovement.base``).
        eps: (H,) the whitened initial state planned (``ConditionedMovement.eps``).
        start_time: when the movement starts (s); the first posture is held before. Default 0.
    """

    base: np.ndarray
    eps: np.ndarray
    start_time: float = 0.0


def replan_config_for(config, **settings) -> ReplanConfig:
    """The re-planner's settings for a world ``config`` (a ``BaleroConfig``): ``settings`` over the defaults, with
    the noise of what the re-planner will see, the ``BallStateEstimator``'s estimate of ``config.ball_sensor``."""
    from balero.sim.ball_estimator import DEFAULT_GAIN, estimate_noise

    sensor = config.ball_sensor
    return ReplanConfig(**{"position_noise": estimate_noise(sensor.position_noise, DEFAULT_GAIN),
                           "velocity_noise": estimate_noise(sensor.velocity_noise, DEFAULT_GAIN), **settings})


class _PlanValue:
    """The plan in the context's abstract state; plans are immutable, so a context's clone shares them."""

    def __init__(self, plan: Plan | None):
        self.plan = plan

    def __deepcopy__(self, memo):
        return self


class CatchReplanner(LeafSystem):
    """The reference of a template movement that, every ``period``, re-conditions its rest on the observed ball.

    It is the arm's template source (the same two output ports as ``TemplateSource``), whose movement is a plan of
    ``balero.replanning``: the template's movement X_0 + sum_j eps_j G_j, with eps changed by a Gauss-Newton step
    at each update so that the forward model, started at the observed ball, predicts a catch (docs/conditioning.md
    §5). A change is blended in from the update's time, so the reference stays C^2 and the executed part of the
    movement is never changed.

    .. pydrake_system::

        name: CatchReplanner
        input_ports:
        - observed_ball_state
        - capture_time
        - arm_state
        output_ports:
        - desired_state
        - desired_acceleration

    ``observed_ball_state`` is [p_WBall (3, m); v_WBall (3, m/s)] as the ball sensor last saw it, at
    ``capture_time`` (1, s; NaN before the first frame: no update then); ``arm_state`` is the arm's [q (7, rad);
    v (7, rad/s)], from which the re-planner tells that the ball is in the cup (then it stops re-planning).
    ``desired_state`` is [q_d (7, rad); v_d (7, rad/s)] and ``desired_acceleration`` dv_d/dt (7, rad/s^2), as for
    ``TemplateSource``: outside the movement the posture at the nearer end is held.

    Abstract state: the current :class:`balero.replanning.Plan` (set per episode with ``SetPlan``). A periodic
    unrestricted update every ``config.period`` from t = 0 replaces it.

    Args:
        sampler: the template component's ``balero.conditioning.CatchConditionedSampler``.
        config: the re-planner's settings.
        enabled: False keeps the plan as set (the same diagram, open loop). Default True.
    """

    def __init__(self, sampler, config: ReplanConfig = ReplanConfig(), *, enabled: bool = True):
        super().__init__()
        self.model = CatchReplanningModel(sampler, config)
        self.config = config
        self.enabled = bool(enabled)
        geometry = self.model.geometry
        self._depth, self._inner_radius = geometry.depth, geometry.inner_radius
        self._ball_input = self.DeclareVectorInputPort("observed_ball_state", 6)
        self._capture_input = self.DeclareVectorInputPort("capture_time", 1)
        self._arm_input = self.DeclareVectorInputPort("arm_state", 14)
        self._plan_index = self.DeclareAbstractState(Value[object](_PlanValue(None)))
        self.DeclarePeriodicUnrestrictedUpdateEvent(config.period, 0.0, self._update)
        needs = {self.time_ticket(), self.all_state_ticket()}
        self._state_output = self.DeclareVectorOutputPort("desired_state", 14, self._calc_state,
                                                          prerequisites_of_calc=needs)
        self._acceleration_output = self.DeclareVectorOutputPort("desired_acceleration", 7, self._calc_acceleration,
                                                                 prerequisites_of_calc=needs)
        self.set_name("template_source")

    # ----------------------------------------------------------------------------------------- ports
    def get_observed_ball_state_input_port(self):
        return self._ball_input

    def get_capture_time_input_port(self):
        return self._capture_input

    def get_arm_state_input_port(self):
        return self._arm_input

    def get_desired_state_output_port(self):
        return self._state_output

    def get_desired_acceleration_output_port(self):
        return self._acceleration_output

    # ------------------------------------------------------------------------------------------ plans
    def SetPlan(self, context: Context, base_movement, eps, start_time: float) -> Plan:
        """Sets, in this system's ``context``, the movement ``base_movement + sum_j eps_j G_j`` from
        ``start_time`` (s) as the plan to follow and re-plan; returns it.

        A movement whose samples pass a joint limit by more than ``TemplateSource`` accepts is first brought inside
        the limits (``ReplanConfig.limit_repair``; the plan's ``limit_repair`` records it).

        Raises:
            ValueError: on shapes that do not fit the component; ImplausibleReferenceError (a ValueError) on a
                movement that ``TemplateSource`` would refuse (joint limits, speeds) and that is not repaired.
        """
        plan = self.model.initial_plan(base_movement, eps, start_time)
        # the plan must pass the checks a TemplateSource puts the same movement through
        times = start_time + self.model.frame_times
        movement = np.asarray(base_movement, dtype=float) + np.einsum("h,htv->tv", plan.eps, self.model.sampler.G)
        try:
            reference_checks.check_angles(times, movement[:, :7])
        except reference_checks.ImplausibleReferenceError:
            repaired = self._repaired(plan, base_movement, start_time) if self.config.limit_repair else None
            if repaired is None:
                raise  # the door's own error, naming the joint and the frame
            plan, movement = repaired
        check_reference_samples(times, movement)
        reference_checks.check_trajectory(plan.P, plan.P_d)
        context.get_mutable_abstract_state(int(self._plan_index)).set_value(_PlanValue(plan))
        return plan

    def _repaired(self, plan: Plan, base_movement, start_time: float):
        """(the plan of the same movement brought inside the joint limits, its samples), or None when it cannot
        be."""
        try:
            base, eps, noise_change, steps = self.model.sampler.within_limits(np.asarray(base_movement, dtype=float),
                                                                             plan.eps)
        except ValueError:
            return None
        repaired = self.model.initial_plan(base, eps, start_time)
        record = {"steps": int(steps), "eps_change_norm": float(np.linalg.norm(eps - plan.eps)),
                  "noise_change_norm": 0.0 if noise_change is None else float(np.linalg.norm(noise_change))}
        # measured from the movement as given: the summary's changes include the repair
        repaired = dataclasses.replace(repaired, eps_initial=plan.eps_initial, base_angles=plan.base_angles,
                                       base_slopes=plan.base_slopes, noise_change=noise_change, limit_repair=record)
        return repaired, base + np.einsum("h,htv->tv", eps, self.model.sampler.G)

    def summary(self, context: Context) -> dict:
        """How the plan in ``context`` was re-planned: updates, changes, |eps| before and after, the change of the
        planned angles (RMS over frames and joints, rad), and the updates' CPU time (s)."""
        plan = self.GetPlan(context)
        history = plan.history
        seconds = [h["seconds"] for h in history]
        return {
            "updates": len(history),
            "changes": int(sum(h["changed"] for h in history)),
            "eps_norm_initial": float(np.linalg.norm(plan.eps_initial)),
            "eps_norm_final": float(np.linalg.norm(plan.eps)),
            "eps_change_norm": float(np.linalg.norm(plan.eps - plan.eps_initial)),
            "noise_change_norm": 0.0 if plan.noise_change is None else float(np.linalg.norm(plan.noise_change)),
            "angle_change_rms": float(np.sqrt(np.mean((plan.angles - plan.base_angles
                                                       - np.tensordot(plan.eps_initial, self.model.QG, axes=1))
                                                      ** 2))),
            "update_seconds_mean": float(np.mean(seconds)) if seconds else 0.0,
            "update_seconds_max": float(np.max(seconds)) if seconds else 0.0,
            "last_predicted_catch": bool(history[-1]["predicted_catch"]) if history else None,
            "limit_repair": plan.limit_repair,
        }

    def GetPlan(self, context: Context) -> Plan:
        """The plan ``context`` holds (its ``history`` lists the updates so far)."""
        plan = context.get_abstract_state(int(self._plan_index)).get_value().plan
        if plan is None:
            raise ValueError("no plan set: call SetPlan(context, base_movement, eps, start_time) first")
        return plan

    def _update(self, context: Context, state: State) -> EventStatus:
        if not self.enabled:
            return EventStatus.DidNothing()
        plan = self.GetPlan(context)
        if plan.done:
            return EventStatus.DidNothing()
        capture_time = float(self._capture_input.Eval(context)[0])
        ball = self._ball_input.Eval(context)
        if not (np.isfinite(capture_time) and np.all(np.isfinite(ball))):
            return EventStatus.DidNothing()  # nothing seen yet
        t = context.get_time()
        new = self.model.update(plan, t, ball[:3], ball[3:], capture_time,
                                ball_in_cup=self._ball_in_cup(self._arm_input.Eval(context)[:7], ball[:3]))
        if new is not plan:
            state.get_mutable_abstract_state(int(self._plan_index)).set_value(_PlanValue(new))
        return EventStatus.Succeeded()

    def _ball_in_cup(self, q, p_ball) -> bool:
        position, axis = cup_poses(q)
        rel = p_ball - position
        height = float(rel @ axis)
        return 0.0 < height < self._depth and float(np.linalg.norm(rel - height * axis)) < self._inner_radius

    def _calc_state(self, context: Context, output) -> None:
        q, v = self.GetPlan(context).state(context.get_time())
        x = output.get_mutable_value()
        x[:7], x[7:] = q, v

    def _calc_acceleration(self, context: Context, output) -> None:
        output.SetFromVector(self.GetPlan(context).acceleration(context.get_time()))
