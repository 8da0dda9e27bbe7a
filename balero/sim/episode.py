"""simulate_episode: run one reference on the Balero world and summarise what happened.

Cost. A built diagram is cached per (config, correction) in each process and re-used: an episode only resets the
context, sets the reference in the template source's context parameter (``TemplateSource.SetTrajectory``) and
simulates, so thousands of calls (a CMA-ES search) pay the ~80 ms build once. See ``benchmarks/bench_sim.py`` for
the measured CPU cost per episode.

Early termination (never changes ``caught`` or ``catch_time``; ``stop_reason`` says which rule fired):
    * "caught": ``config.stop_after_catch`` seconds after a catch is declared (the catch is latched, so nothing
      later can undo it). Metrics then cover the simulated part only.
    * "ball_below": after the reference has ended (plus 0.1 s), with the arm nearly still (every joint slower than
      0.5 rad/s) and no catch so far, the ball's mechanical energy cannot lift its centre to within
      ``STOP_MARGIN`` (2 cm) of the lowest point of the cup's inside (z + |v|^2 / 2g < z_inside_min - 0.02 m,
      for the cup's current pose, tilted or not). A held cup gives the ball no energy (the string only takes
      energy out), so the ball can no longer enter the cup: the result cannot become a catch.
    * "end": the reference's end plus ``config.settle_time``.
    The rules are checked every ``check_interval`` (default 0.05 s) of simulated time.
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass

import numpy as np
from pydrake.geometry import Meshcat
from pydrake.trajectories import PiecewisePolynomial

from balero.sim.config import (
    CUP_FRAME_NAME,
    CUP_INNER_DEPTH,
    CUP_INNER_RADIUS,
    TORQUE_LIMITS,
    BaleroConfig,
)
from balero.sim.diagram import BaleroDiagram, MakeBaleroDiagram
from balero.sim.meshcat_tools import replay_caption, set_caption, write_html
from balero.sim.scene import SetBaleroInitialState
from balero.sim.template_source import TemplateSource, joint_trajectory

GRAVITY = 9.81
"""Gravity (m/s^2), for the energy bound of the "ball_below" stop."""
STOP_MARGIN = 0.02
"""Margin (m) of the "ball_below" stop below the lowest point of the cup's inside."""


@dataclass(frozen=True)
class EpisodeTrajectories:
    """Per-step records of an episode (``record=True``), N samples at the plant's time step.

    Attributes:
        times: (N,) s.
        q, v: arm angles (rad) and velocities (rad/s), (N, 7).
        q_desired, v_desired: the reference, (N, 7).
        p_cup: cup frame origin in the world (m), (N, 3). R_cup: cup orientation, (N, 3, 3).
        p_ball: ball centre in the world (m), (N, 3).
        commanded_torque: torque asked of the arm before saturation (N m), (N, 7).
        correction_torque: the Jacobian-transpose part of it (N m), (N, 7).
    """

    times: np.ndarray
    q: np.ndarray
    v: np.ndarray
    q_desired: np.ndarray
    v_desired: np.ndarray
    p_cup: np.ndarray
    R_cup: np.ndarray
    p_ball: np.ndarray
    commanded_torque: np.ndarray
    correction_torque: np.ndarray


@dataclass(frozen=True)
class EpisodeResult:
    """What happened in one episode.

    Attributes:
        duration: simulated time (s).
        caught: whether a catch was declared.
        catch_time: when (s), NaN if not caught.
        min_ball_cup_distance: smallest distance from the ball centre to the cup's target point (a ball resting
            on the inner bottom centre) over the episode (m).
        final_ball_cup_distance: the same distance at the end (m).
        max_tracking_error: largest |q_desired - q| over joints and time (rad).
        tracking_error: per joint, largest |q_desired - q| (rad), (7,).
        max_torque: per joint, largest |commanded torque| before saturation (N m), (7,).
        torque_saturated: per joint, whether the command ever exceeded ``TORQUE_LIMITS``, (7,) bool.
        saturation_time: per joint, time spent saturated (s), (7,).
        correction_active_time: time the Jacobian-transpose correction was nonzero (s).
        correction_peak_torque: largest |correction torque| over joints and time (N m).
        realtime_factor: simulated time / wall time of the simulation.
        cpu_time: CPU time of the simulation (s), without the diagram build.
        stop_reason: "caught", "ball_below" or "end" (see the module docstring).
        reference_end_time: end of the reference (s).
        trajectories: per-step records with ``record``, else None.
        html_path: the replay written with ``record=<path>``, else None.
        replan: with a re-planning source, ``CatchReplanner.summary`` of the episode, else None.
    """

    duration: float
    caught: bool
    catch_time: float
    min_ball_cup_distance: float
    final_ball_cup_distance: float
    max_tracking_error: float
    tracking_error: np.ndarray
    max_torque: np.ndarray
    torque_saturated: np.ndarray
    saturation_time: np.ndarray
    correction_active_time: float
    correction_peak_torque: float
    realtime_factor: float
    cpu_time: float
    stop_reason: str
    reference_end_time: float
    trajectories: EpisodeTrajectories | None = None
    html_path: str | None = None
    replan: dict | None = None


class EpisodeRunner:
    """A built Balero diagram and simulator that runs episode after episode (what ``simulate_episode`` caches).

    Args:
        config: the configuration; default ``BaleroConfig()``.
        correction: include the Jacobian-transpose correction. Default True.
        meshcat: visualise in this Meshcat. Default None.
        replanner: a ``balero.sim.replanner.CatchReplanner`` as the source (it sees the ball through
            ``config.ball_sensor``); its episodes take a ``PlannedMovement``. Default None (a TemplateSource).
    """

    def __init__(self, config: BaleroConfig | None = None, correction: bool = True, meshcat: Meshcat | None = None,
                 replanner=None):
        self.config = config or BaleroConfig()
        self.replanner = replanner
        if replanner is None:
            q0 = np.asarray(self.config.q0).reshape(7, 1)
            source = TemplateSource(PiecewisePolynomial.ZeroOrderHold([0.0, 1.0], np.hstack([q0, q0])))
        else:
            source = replanner
        self.parts: BaleroDiagram = MakeBaleroDiagram(self.config, source, correction=correction, meshcat=meshcat)
        self.simulator = self.parts.CreateSimulator()
        self._context = self.simulator.get_mutable_context()
        self._plant_context = self.parts.scene.plant.GetMyMutableContextFromRoot(self._context)
        self._detector_context = self.parts.detector.GetMyContextFromRoot(self._context)
        self._source_context = self.parts.source.GetMyMutableContextFromRoot(self._context)
        self._kin_context = self.parts.control_plant.CreateDefaultContext()
        self._ball = self.parts.scene.plant.GetBodyByName("ball")

    def run(self, reference, *, seed=0, record=None, check_interval: float = 0.05,
            duration: float | None = None, realtime_rate: float = 0.0) -> EpisodeResult:
        """Runs one episode; see ``simulate_episode`` for the arguments (with a re-planner, ``reference`` is a
        ``PlannedMovement`` and ``seed`` also seeds the ball sensor's noise)."""
        parts, config = self.parts, self.config
        context = self._context
        parts.diagram.SetDefaultContext(context)
        context.SetTime(0.0)
        if self.replanner is None:
            trajectory = joint_trajectory(reference, random_state=seed)[0]
            parts.source.SetTrajectory(self._source_context, trajectory)  # in the context: the diagram is unchanged
            t_ref_end = float(trajectory.end_time())
            q_start = trajectory.value(0.0).ravel()
            # The source's velocity at t = 0 (zero when the reference starts later, since it then holds its start).
            v_start = (trajectory.derivative(1).value(0.0).ravel() if trajectory.start_time() <= 0.0 else np.zeros(7))
        else:
            if not hasattr(reference, "eps"):
                raise ValueError(f"a re-planning episode runs a PlannedMovement, got {type(reference).__name__}")
            plan = self.replanner.SetPlan(self._source_context, reference.base, reference.eps, reference.start_time)
            parts.sensor.SetSeed(parts.sensor.GetMyMutableContextFromRoot(context), seed)
            t_ref_end = plan.end_time
            q_start, v_start, _ = plan.reference(0.0)
        SetBaleroInitialState(parts.scene, self._plant_context, q_start, v_start)
        for logger in parts.loggers.values():
            logger.FindMutableLog(context).Clear()
        t_final = t_ref_end + config.settle_time if duration is None else float(duration)
        visualizer = parts.visualizer
        if visualizer is not None and record is not None and record is not False:
            visualizer.StartRecording()
        self.simulator.set_target_realtime_rate(realtime_rate)
        wall0, cpu0 = time.perf_counter(), time.process_time()
        self.simulator.Initialize()
        stop_reason = "end"
        t = 0.0
        while t < t_final - 1e-12:
            t = min(t + check_interval, t_final)
            self.simulator.AdvanceTo(t)
            catch_time = parts.detector.catch_time(self._detector_context)
            if not np.isnan(catch_time) and config.stop_after_catch is not None:
                t_stop = catch_time + config.stop_after_catch
                if t_stop < t_final:
                    t_final, stop_reason = t_stop, "caught"
            elif np.isnan(catch_time) and duration is None and t > t_ref_end + 0.1 and self._ball_cannot_enter():
                stop_reason = "ball_below"
                break
        cpu_time, wall_time = time.process_time() - cpu0, time.perf_counter() - wall0
        html_path = None
        if visualizer is not None and record is not None and record is not False:
            visualizer.StopRecording()
            visualizer.PublishRecording()
            if not isinstance(record, bool):
                html_path = str(write_html(parts.meshcat, record))
        result = self._summarise(context.get_time(), t_ref_end, stop_reason, cpu_time, wall_time,
                                 record is not None and record is not False, html_path)
        if self.replanner is not None:
            result = dataclasses.replace(result, replan=self.replanner.summary(self._source_context))
        if html_path is not None:
            set_caption(html_path, replay_caption(result))  # the outcome is known only now
        return result

    def _ball_cannot_enter(self) -> bool:
        plant, pc = self.parts.scene.plant, self._plant_context
        if np.max(np.abs(plant.GetVelocities(pc, self.parts.scene.arm))) > 0.5:
            return False
        p_WB = plant.EvalBodyPoseInWorld(pc, self._ball).translation()
        v_WB = plant.EvalBodySpatialVelocityInWorld(pc, self._ball).translational()
        return p_WB[2] + (v_WB @ v_WB) / (2.0 * GRAVITY) < self._lowest_cup_inside() - STOP_MARGIN

    def _lowest_cup_inside(self) -> float:
        """Height (m) of the lowest point of the cup's inside (the cylinder the catch detector tests)."""
        X_WC = self.parts.scene.plant.GetFrameByName(CUP_FRAME_NAME).CalcPoseInWorld(self._plant_context)
        axis_z = X_WC.rotation().matrix()[2]  # world-z components of the cup's x, y, z axes
        return float(X_WC.translation()[2] + min(0.0, CUP_INNER_DEPTH * axis_z[2])
                     - CUP_INNER_RADIUS * np.hypot(axis_z[0], axis_z[1]))

    def _summarise(self, t_end, t_ref_end, stop_reason, cpu_time, wall_time, keep, html_path) -> EpisodeResult:
        parts, context, dt = self.parts, self._context, self.config.time_step
        logs = {name: logger.FindLog(context) for name, logger in parts.loggers.items()}
        # Copies: the logs' storage is re-used by the next episode on this cached diagram.
        times = np.array(logs["arm_state"].sample_times())
        x = np.array(logs["arm_state"].data().T)          # (N, 14)
        x_d = np.array(logs["desired_state"].data().T)    # (N, 14)
        p_ball = np.array(logs["ball_position"].data().T)  # (N, 3)
        tau = np.array(logs["commanded_torque"].data().T)  # (N, 7)
        tau_c = (np.array(logs["correction_torque"].data().T) if "correction_torque" in logs
                 else np.zeros_like(tau))
        plant, kin = parts.control_plant, self._kin_context
        cup = plant.GetFrameByName(CUP_FRAME_NAME)
        target = np.asarray(self.config.correction_target)
        p_cup = np.empty((len(times), 3))
        R_cup = np.empty((len(times), 3, 3))
        for i in range(len(times)):
            plant.SetPositions(kin, x[i, :7])
            X = cup.CalcPoseInWorld(kin)
            p_cup[i], R_cup[i] = X.translation(), X.rotation().matrix()
        distance = np.linalg.norm(p_cup + R_cup @ target - p_ball, axis=1)
        error = np.abs(x_d[:, :7] - x[:, :7])
        over = np.abs(tau) > TORQUE_LIMITS
        active = np.any(tau_c != 0.0, axis=1)
        detector_context = self._detector_context
        catch_time = parts.detector.catch_time(detector_context)
        trajectories = None
        if keep:
            trajectories = EpisodeTrajectories(times=times, q=x[:, :7], v=x[:, 7:], q_desired=x_d[:, :7],
                                               v_desired=x_d[:, 7:], p_cup=p_cup, R_cup=R_cup, p_ball=p_ball,
                                               commanded_torque=tau, correction_torque=tau_c)
        return EpisodeResult(
            duration=float(t_end), caught=not np.isnan(catch_time), catch_time=float(catch_time),
            min_ball_cup_distance=float(distance.min()), final_ball_cup_distance=float(distance[-1]),
            max_tracking_error=float(error.max()), tracking_error=error.max(axis=0),
            max_torque=np.abs(tau).max(axis=0), torque_saturated=over.any(axis=0),
            saturation_time=over.sum(axis=0) * dt, correction_active_time=float(active.sum() * dt),
            correction_peak_torque=float(np.abs(tau_c).max()), realtime_factor=float(t_end / max(wall_time, 1e-9)),
            cpu_time=float(cpu_time), stop_reason=stop_reason, reference_end_time=float(t_ref_end),
            trajectories=trajectories, html_path=html_path)


_RUNNERS: dict = {}


def _cached_runner(config: BaleroConfig, correction: bool) -> EpisodeRunner:
    key = (config, bool(correction))
    runner = _RUNNERS.get(key)
    if runner is None:
        if len(_RUNNERS) >= 4:  # a few configurations at most; each holds a built diagram (~ a few MB)
            _RUNNERS.pop(next(iter(_RUNNERS)))
        runner = _RUNNERS[key] = EpisodeRunner(config, correction)
    return runner


def simulate_episode(reference, *, config: BaleroConfig | None = None, correction: bool = True,
                     meshcat: Meshcat | None = None, record=None, seed=0,
                     duration: float | None = None, realtime_rate: float | None = None) -> EpisodeResult:
    """Runs one Balero episode: the arm tracks ``reference`` from rest, with the ball hanging still below the cup.

    Args:
        reference: the joint reference: ``(times, q)`` with times (s) of shape (T,) and q of shape (T, 7) angles
            (rad) or (T, 14) angles then velocities (rad/s), smoothed by ``smooth_joint_trajectory`` (on the
            noise-free scripted catch the fit stays within 3 mrad of the samples); or a PiecewisePolynomial of the
            7 angles, used exactly as given; or a TemplateSource; or a learned template ``(model, component)``
            (one sample drawn with ``seed``). The episode starts at time 0 at the reference's posture there.
        config: the world; default ``BaleroConfig()``.
        correction: include the Jacobian-transpose correction. Default True.
        meshcat: draw live in this Meshcat (builds a fresh diagram). Default None.
        record: None/False: no per-step records; True: keep them in ``result.trajectories``; a path (str/Path):
            also record a Meshcat replay and write it there as a standalone HTML file (a Meshcat is started if
            none is given).
        seed: seeds a learned template's sample. Default 0.
        duration: simulate exactly this long (s), disabling the "ball_below" stop; default the reference's end
            plus ``config.settle_time``.
        realtime_rate: pace the simulation at this multiple of real time (1.0 to watch live); default 1.0 with a
            Meshcat and no recording, else 0 (as fast as possible).

    Returns:
        The EpisodeResult.

    Raises:
        ValueError: on a malformed reference.
    """
    config = config or BaleroConfig()
    wants_html = record is not None and not isinstance(record, bool)
    if wants_html and meshcat is None:
        meshcat = Meshcat()
    if realtime_rate is None:
        realtime_rate = 1.0 if meshcat is not None and (record is None or record is False) else 0.0
    if meshcat is not None:
        return EpisodeRunner(config, correction, meshcat).run(reference, seed=seed, record=record,
                                                              duration=duration, realtime_rate=realtime_rate)
    return _cached_runner(config, correction).run(reference, seed=seed, record=record, duration=duration,
                                                  realtime_rate=realtime_rate)
