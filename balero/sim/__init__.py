"""balero.sim: the Drake Balero world (arm, cup, string, ball), its controller, and episodes.

Public names
    Configuration and facts (``balero.sim.config``)
        ``BaleroConfig``            frozen dataclass: time step, contact, string, gains, correction, catch, settle;
                                    and the perturbations: ``ball_sensor``, ``control_mass_scale`` (a wrong arm
                                    model in the controller), ``ball_push``.
        ``JOINT_NAMES``             ("sfe", "saa", "hr", "eb", "wr", "wfe", "waa"): shoulder flexion-extension,
                                    shoulder abduction-adduction, humeral rotation, elbow flexion, wrist
                                    pronation-supination, wrist flexion-extension, wrist radial-ulnar deviation.
        ``POSITION_LOWER_LIMITS``, ``POSITION_UPPER_LIMITS``  joint limits (rad), shape (7,).
        ``VELOCITY_LIMITS``         joint speed limits (rad/s), (7,): [12, 12, 15, 18, 20, 20, 20]; for planners.
        ``TORQUE_LIMITS``           joint torque limits (N m), (7,): [90, 70, 40, 70, 15, 12, 10]; saturated.
        ``SHOULDER_POSITION``       shoulder joint centre in the world (m): (0, 0, 1.40).
        ``DEFAULT_Q0``              default posture (rad): cup upright at SHOULDER_POSITION + (0.35, 0.12, -0.30).
        ``CUP_FRAME_NAME`` = "cup"  cup frame: origin at the inner bottom centre, +z along the cup axis out of the
                                    opening. Also "hand" and "string_anchor" (outer bottom centre, 1 cm below).
        ``CUP_INNER_RADIUS`` 0.04 m, ``CUP_INNER_DEPTH`` 0.075 m, ``BALL_RADIUS`` 0.02 m, ``BALL_MASS`` 0.023 kg.
    Scene (``balero.sim.scene``)
        ``AddBaleroScene(builder, config) -> BaleroScene``   the only place the simulated plant is built.
        ``MakeControlPlant(config) -> MultibodyPlant``       finalized arm + cup plant (7 q, 7 v), continuous; for
                                                             InverseKinematics and the controller.
        ``SetBaleroInitialState(scene, plant_context, q, v=None, ball_position_in_cup=None)``  arm at q, ball
                                                             hanging still on a taut string (or placed in the cup).
    Systems
        ``TemplateSource``                  desired_state (14), desired_acceleration (7) from a template/trajectory,
                                            held in a context parameter (``SetTrajectory(context, trajectory)``).
        ``smooth_joint_trajectory(times, X)``  the smoothing spline the source uses on (T, 7) or (T, 14) samples.
        ``JacobianTransposeCorrection``     plant_state, ball_position -> generalized_force (7, N m).
        ``CatchDetector``                   plant_state, ball_position -> caught, catch_time.
        ``TemplateRecognizerSystem``        observed_state -> template_posterior, predicted_rest: which template a
                                            watched movement belongs to, updated at the recording rate
                                            (``recognition_caption`` names it in a replay caption).
        ``StringVisualizer``                draws the string in Meshcat.
        ``replanner.CatchReplanner``        observed_ball_state, capture_time, arm_state -> desired_state,
                                            desired_acceleration: a template movement that re-plans its catch from
                                            the ball it sees every 0.1 s (docs/conditioning.md §5); episodes take a
                                            ``replanner.PlannedMovement``.
        ``ball_sensor.BallSensor``          ball_state -> observed_ball_state, capture_time: frames at a rate, late,
                                            with noise (``BallSensorConfig``; ``.ideal()`` is a wire).
        ``ball_estimator.BallStateEstimator``  a sensor's frames fused into one estimate (forward model + alpha
                                            filter), between a real sensor and the re-planner.
        ``push.BallPush``                   a push on the ball (``BaleroConfig.ball_push``).
    Diagram and episodes
        ``MakeBaleroDiagram(config, template, *, correction, meshcat, seed, log, catch_detector) -> BaleroDiagram``
        ``simulate_episode(reference, *, config, correction, meshcat, record, seed, duration, realtime_rate)``
                                            ``-> EpisodeResult``
                                            (``EpisodeRunner`` is the cached, re-usable diagram behind it).
        ``scripted_catch() -> (times, q)``  a joint trajectory that catches (what the tests use).
        ``write_html(meshcat, path)``       standalone HTML replay of a Meshcat recording.
        ``balero.sim.plots.plot_episode(result)``  heights, string length, tracking error, torque use over time.
    Kinematics (``balero.sim.kinematics``)
        ``cup_poses(q) -> (position, axis)``   the cup frame for joint angles of any leading shape (..., 7), batched
                                            in numpy (the plant's chain, checked against it); for planners that
                                            need millions of postures.

Time step: 1 ms by default (``BaleroConfig.time_step``), deliberately. Demonstrations (balero.demos) and learned
templates must meet the same world, so one default serves both, and at 1 ms it is the more faithful one: in a
violent shake the taut string stretched 1.2 mm at 1 ms against 5.4 mm at 2 ms (SAP's joint limit is stiff, not
rigid), and over 40 random variants of the scripted catch the two steps disagreed on the outcome in 3 (7.5 %;
20 catches at 1 ms, 17 at 2 ms). 2 ms costs about 0.55x the CPU per episode (fixed per-episode work remains),
a saving that does not pay for a different world. Pass ``BaleroConfig(time_step=2e-3)`` for quick exploration.

Cost (this 2-core VM, CPU time, ``python benchmarks/bench_sim.py``): the whole diagram runs about 5.7x faster than
real time at 1 ms (10.5x at 2 ms); half of it is the plant, and each Python LeafSystem costs about 12 us per step
just by being in the diagram (pybind overhead), plus its calcs. The Python ``TemplateSource`` costs 7-17 us per step
more than Drake's C++ ``TrajectorySource`` in its place (the whole diagram with that: 5.95x at 1 ms), the price of a
reference held in the context. ``simulate_episode`` on its cached diagram costs about 0.31 s CPU for the 1.56 s
scripted catch, 0.24 s for an early-stopped miss, and at most about 0.18 s per simulated second; the first call in a
process adds about 0.07 s to build the diagram.

Frames: world x forward, y lateral (away from the body), z up. Every arm link hangs along -z at q = 0. Positive
angles: SFE flexion, SAA abduction, HR external rotation, EB flexion, WR supination, WFE flexion, WAA ulnar
deviation.
"""

from balero.sim.config import (
    ANCHOR_FRAME_NAME,
    BALL_MASS,
    BALL_RADIUS,
    CUP_FRAME_NAME,
    CUP_INNER_DEPTH,
    CUP_INNER_RADIUS,
    CUP_OFFSET_FROM_SHOULDER,
    DEFAULT_Q0,
    HAND_FRAME_NAME,
    JOINT_NAMES,
    POSITION_LOWER_LIMITS,
    POSITION_UPPER_LIMITS,
    SHOULDER_POSITION,
    TORQUE_LIMITS,
    VELOCITY_LIMITS,
    BaleroConfig,
)
from balero.sim.scene import AddBaleroScene, BaleroScene, MakeControlPlant, SetBaleroInitialState
from balero.sim.template_source import TemplateSource, smooth_joint_trajectory
from balero.sim.correction import JacobianTransposeCorrection
from balero.sim.catch_detector import CatchDetector
from balero.sim.recognizer_system import TemplateRecognizerSystem, recognition_caption
from balero.sim.meshcat_tools import StringVisualizer, write_html
from balero.sim.diagram import BaleroDiagram, MakeBaleroDiagram
from balero.sim.scripted import scripted_catch
from balero.sim.episode import EpisodeResult, EpisodeRunner, EpisodeTrajectories, simulate_episode

__all__ = [
    "ANCHOR_FRAME_NAME", "BALL_MASS", "BALL_RADIUS", "CUP_FRAME_NAME", "CUP_INNER_DEPTH", "CUP_INNER_RADIUS",
    "CUP_OFFSET_FROM_SHOULDER", "DEFAULT_Q0", "HAND_FRAME_NAME", "JOINT_NAMES", "POSITION_LOWER_LIMITS",
    "POSITION_UPPER_LIMITS", "SHOULDER_POSITION", "TORQUE_LIMITS", "VELOCITY_LIMITS", "BaleroConfig",
    "AddBaleroScene", "BaleroScene", "MakeControlPlant", "SetBaleroInitialState", "TemplateSource",
    "smooth_joint_trajectory", "JacobianTransposeCorrection", "CatchDetector", "TemplateRecognizerSystem",
    "recognition_caption", "StringVisualizer", "write_html",
    "BaleroDiagram", "MakeBaleroDiagram", "scripted_catch", "EpisodeResult", "EpisodeRunner",
    "EpisodeTrajectories", "simulate_episode",
]
