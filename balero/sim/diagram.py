"""MakeBaleroDiagram: the whole Balero world, wired and named, ready to simulate."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from pydrake.geometry import Meshcat, MeshcatVisualizer, MeshcatVisualizerParams
from pydrake.multibody.plant import MultibodyPlant
from pydrake.systems.analysis import ApplySimulatorConfig, Simulator, SimulatorConfig
from pydrake.systems.controllers import InverseDynamicsController
from pydrake.systems.framework import Diagram, DiagramBuilder, System
from pydrake.systems.primitives import Adder, MatrixGain, Saturation, VectorLogSink

from balero.sim.ball_estimator import BallStateEstimator
from balero.sim.ball_sensor import BallSensor
from balero.sim.catch_detector import CatchDetector
from balero.sim.config import TORQUE_LIMITS, BaleroConfig
from balero.sim.correction import JacobianTransposeCorrection
from balero.sim.meshcat_tools import StringVisualizer, frame_scene
from balero.sim.push import BallPush
from balero.sim.scene import AddBaleroScene, BaleroScene, MakeControlPlant
from balero.sim.template_source import TemplateSource

LOGGED_SIGNALS = ("desired_state", "arm_state", "ball_position", "commanded_torque", "correction_torque")
"""Signals logged every step (VectorLogSink, C++): what ``simulate_episode``'s metrics are computed from."""


@dataclass
class BaleroDiagram:
    """A built Balero diagram and handles to its parts.

    Attributes:
        diagram: the Diagram; subsystems named "plant", "scene_graph", "template_source", "controller",
            "correction" (if any), "torque_adder" (if correction), "torque_saturation" (if saturating),
            "ball_position", "catch_detector", "log_<signal>" for each of ``LOGGED_SIGNALS``,
            "meshcat_visualizer" / "string_visualizer" with a Meshcat, "ball_state" and "ball_sensor" with a source
            that observes the ball (a ``CatchReplanner``), and "ball_estimator" if that sensor is not ideal,
            "ball_push" with ``config.ball_push``.
        scene: the scene's handles (plant, model instances, string joints).
        control_plant: the controller's arm + cup plant.
        source: the template source (as given, when ``template`` was a source system of its own).
        controller: Drake's InverseDynamicsController.
        correction: the Jacobian-transpose correction, or None.
        detector: the catch detector, or None.
        loggers: ``{signal: VectorLogSink}`` for ``LOGGED_SIGNALS`` (empty without logging).
        visualizer: the MeshcatVisualizer, or None.
        meshcat: the Meshcat, or None.
        sensor: the BallSensor feeding a re-planning source, or None.
    """

    diagram: Diagram
    scene: BaleroScene
    control_plant: MultibodyPlant
    source: TemplateSource
    controller: InverseDynamicsController
    correction: JacobianTransposeCorrection | None
    detector: CatchDetector | None
    loggers: dict = field(default_factory=dict)
    visualizer: MeshcatVisualizer | None = None
    meshcat: Meshcat | None = None
    sensor: BallSensor | None = None

    @property
    def config(self) -> BaleroConfig:
        return self.scene.config

    def CreateSimulator(self) -> Simulator:
        """A Simulator set up for this diagram: the controller's (constant, ki = 0) integral state is advanced by
        explicit Euler at the plant step, instead of an error-controlled integrator that would cut the steps."""
        simulator = Simulator(self.diagram)
        ApplySimulatorConfig(SimulatorConfig(integration_scheme="explicit_euler",
                                             max_step_size=self.config.time_step, use_error_control=False,
                                             target_realtime_rate=0.0, publish_every_time_step=False),
                             simulator)
        return simulator


def _as_source(template, config: BaleroConfig, seed) -> System:
    if (isinstance(template, System) and hasattr(template, "get_desired_state_output_port")
            and hasattr(template, "get_desired_acceleration_output_port")):
        return template  # a source of the caller's own with the same two ports (e.g. the benchmark's C++ variant)
    return TemplateSource.of(template, random_state=seed, what="template", other_forms=(
        ", or a System with get_desired_state_output_port() and get_desired_acceleration_output_port()"))


def MakeBaleroDiagram(config: BaleroConfig | None = None, template=None, *, correction: bool = True,
                      meshcat: Meshcat | None = None, seed=0, log: bool = True,
                      catch_detector: bool = True) -> BaleroDiagram:
    """Builds the Balero diagram: scene, template source, inverse dynamics, correction, saturation, detector.

    ::

        template_source --desired_state/acceleration--> controller --+--> torque_adder --> torque_saturation --> plant
        plant --arm state--> controller, correction, catch_detector            ^
        plant --string state--> ball_position --> correction ------------------+
                                              \\--> catch_detector
        plant --string state--> ball_state --> ball_sensor [--> ball_estimator] --> template_source
                                                                    (a re-planning source only; the estimator
                                                                     with a sensor that is not ideal)
        plant --arm state--> template_source                                    (a re-planning source only)
        ball_push --> plant's applied spatial force                              (with config.ball_push)

    Args:
        config: the configuration; default ``BaleroConfig()``.
        template: the reference: a TemplateSource, a PiecewisePolynomial of 7 angles (rad), ``(times, q)`` with q
            of shape (T, 7) or (T, 14), or a learned ``(model, component)`` pair. Default ``scripted_catch()``.
            Any other System with ``get_desired_state_output_port()`` (14) and
            ``get_desired_acceleration_output_port()`` (7) is wired in as given; one that also has
            ``get_observed_ball_state_input_port()`` (a ``balero.sim.replanner.CatchReplanner``) gets the ball
            through a ``BallSensor`` of ``config.ball_sensor`` (and a ``BallStateEstimator``, unless the sensor
            is ideal) and the arm's state.
        correction: include the Jacobian-transpose correction. Default True.
        meshcat: draw live in this Meshcat (and allow recording). Default None (no visualisation).
        seed: seeds a learned template's sample. Default 0.
        log: log ``LOGGED_SIGNALS`` every step (C++ VectorLogSinks; ``simulate_episode`` needs them). Default True.
        catch_detector: include the catch detector. Default True (``simulate_episode`` needs it).

    Returns:
        The built diagram and handles.
    """
    config = config or BaleroConfig()
    if template is None:
        from balero.sim.scripted import scripted_catch

        template = scripted_catch()
    source = _as_source(template, config, seed)
    builder = DiagramBuilder()
    scene = AddBaleroScene(builder, config)
    plant = scene.plant
    control_plant = MakeControlPlant(config)

    builder.AddSystem(source)
    controller = builder.AddNamedSystem("controller", InverseDynamicsController(
        control_plant, kp=np.asarray(config.kp), ki=np.zeros(7), kd=np.asarray(config.kd),
        has_reference_acceleration=True))
    arm_state = plant.get_state_output_port(scene.arm)
    builder.Connect(arm_state, controller.get_input_port_estimated_state())
    builder.Connect(source.get_desired_state_output_port(), controller.get_input_port_desired_state())
    builder.Connect(source.get_desired_acceleration_output_port(),
                    controller.get_input_port_desired_acceleration())

    string_state = plant.get_state_output_port(scene.string)
    selector = np.zeros((3, string_state.size()))
    selector[np.arange(3), scene.ball_position_indices] = 1.0
    ball_position = builder.AddNamedSystem("ball_position", MatrixGain(selector))
    builder.Connect(string_state, ball_position.get_input_port())

    sensor = None
    if hasattr(source, "get_observed_ball_state_input_port"):
        # the ball's position and velocity, for a source that re-plans from what it sees
        ball_rows = np.zeros((6, string_state.size()))
        ball_rows[np.arange(6), np.concatenate([scene.ball_position_indices, scene.ball_velocity_indices])] = 1.0
        ball_state = builder.AddNamedSystem("ball_state", MatrixGain(ball_rows))
        builder.Connect(string_state, ball_state.get_input_port())
        sensor = builder.AddNamedSystem("ball_sensor", BallSensor(config.ball_sensor))
        builder.Connect(ball_state.get_output_port(), sensor.get_ball_state_input_port())
        seen, seen_at = sensor.get_observed_ball_state_output_port(), sensor.get_capture_time_output_port()
        if not config.ball_sensor.is_ideal:
            # a real sensor's frames are fused into one estimate before anything acts on them
            estimator = builder.AddNamedSystem("ball_estimator", BallStateEstimator(1.0 / config.ball_sensor.frame_rate))
            builder.Connect(seen, estimator.get_observed_ball_state_input_port())
            builder.Connect(seen_at, estimator.get_capture_time_input_port())
            builder.Connect(arm_state, estimator.get_arm_state_input_port())
            seen, seen_at = estimator.get_estimated_ball_state_output_port(), estimator.get_estimate_time_output_port()
        builder.Connect(seen, source.get_observed_ball_state_input_port())
        builder.Connect(seen_at, source.get_capture_time_input_port())
        builder.Connect(arm_state, source.get_arm_state_input_port())
    if config.ball_push is not None:
        push = builder.AddNamedSystem("ball_push", BallPush(plant.GetBodyByName("ball"), config.ball_push))
        builder.Connect(push.get_output_port(), plant.get_applied_spatial_force_input_port())

    torque = controller.get_output_port_control()
    corrector = None
    if correction:
        corrector = builder.AddNamedSystem("correction", JacobianTransposeCorrection(
            control_plant, config.correction_gain, config.correction_radius, config.correction_target))
        builder.Connect(arm_state, corrector.get_plant_state_input_port())
        builder.Connect(ball_position.get_output_port(), corrector.get_ball_position_input_port())
        adder = builder.AddNamedSystem("torque_adder", Adder(2, 7))
        builder.Connect(torque, adder.get_input_port(0))
        builder.Connect(corrector.get_generalized_force_output_port(), adder.get_input_port(1))
        torque = adder.get_output_port()
    commanded = torque
    if config.saturate_torque:
        saturation = builder.AddNamedSystem("torque_saturation", Saturation(-TORQUE_LIMITS, TORQUE_LIMITS))
        builder.Connect(torque, saturation.get_input_port())
        torque = saturation.get_output_port()
    builder.Connect(torque, plant.get_actuation_input_port(scene.arm))

    detector = None
    if catch_detector:
        detector = builder.AddNamedSystem("catch_detector", CatchDetector(
            control_plant, config.catch_hold_time, config.catch_check_period))
        builder.Connect(arm_state, detector.get_plant_state_input_port())
        builder.Connect(ball_position.get_output_port(), detector.get_ball_position_input_port())

    signals = {"desired_state": source.get_desired_state_output_port(), "arm_state": arm_state,
               "ball_position": ball_position.get_output_port(), "commanded_torque": commanded}
    if corrector is not None:
        signals["correction_torque"] = corrector.get_generalized_force_output_port()
    loggers = {}
    for name, port in (signals if log else {}).items():
        logger = builder.AddNamedSystem(f"log_{name}", VectorLogSink(port.size(), config.time_step))
        builder.Connect(port, logger.get_input_port())
        loggers[name] = logger

    visualizer = None
    if meshcat is not None:
        visualizer = MeshcatVisualizer.AddToBuilder(builder, scene.scene_graph, meshcat,
                                                    MeshcatVisualizerParams(prefix="balero/scene"))
        visualizer.set_name("meshcat_visualizer")
        frame_scene(meshcat)  # live: open on the arm, cup, string and ball, not Meshcat's far default view
        strings = builder.AddNamedSystem("string_visualizer", StringVisualizer(meshcat, control_plant))
        builder.Connect(arm_state, strings.get_input_port(0))
        builder.Connect(ball_position.get_output_port(), strings.get_input_port(1))

    diagram = builder.Build()
    diagram.set_name("balero")
    return BaleroDiagram(diagram=diagram, scene=scene, control_plant=control_plant, source=source,
                         controller=controller, correction=corrector, detector=detector, loggers=loggers,
                         visualizer=visualizer, meshcat=meshcat, sensor=sensor)
