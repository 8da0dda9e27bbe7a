"""TemplateSource: a learned motion template (or a given joint trajectory) as a smooth desired state.

Smoothing choice. Template samples and recordings are noisy: angles carry sensor-like noise and velocities are
estimates. An interpolating spline through them would pass the noise on, amplified twice, into the reference
acceleration. Instead ``smooth_joint_trajectory`` fits, per joint, one least-squares quintic B-spline with knots
every ``knot_spacing`` seconds (default 25 ms, i.e. a ~20 Hz bandwidth, well above human arm motion) to the angles
and, when they are given, to the velocities at the same time (velocity residuals weighted by
``position_noise / velocity_noise``). The velocity reference is the fitted spline's derivative, so it is exactly
consistent with the position reference. The fit is then resampled at the input times into a C^2 cubic
``PiecewisePolynomial`` that Drake's ``TrajectorySource`` evaluates in C++ (fast, and its derivatives are exact).
"""

from __future__ import annotations

from typing import Any

import numpy as np
from pydrake.systems.framework import Diagram, DiagramBuilder
from pydrake.systems.primitives import Demultiplexer, TrajectorySource
from pydrake.trajectories import PiecewisePolynomial
from scipy.interpolate import BSpline

DEFAULT_KNOT_SPACING = 0.025
"""Knot spacing of the smoothing spline (s)."""
DEFAULT_POSITION_NOISE = 0.01
"""Assumed angle noise (rad) when fusing angles and velocities."""
DEFAULT_VELOCITY_NOISE = 0.1
"""Assumed velocity-estimate noise (rad/s) when fusing angles and velocities."""


def _validate_samples(times, samples) -> tuple[np.ndarray, np.ndarray]:
    times = np.asarray(times, dtype=float)
    samples = np.asarray(samples, dtype=float)
    if times.ndim != 1:
        raise ValueError(f"times must be 1-D, got shape {times.shape}")
    if samples.ndim != 2 or samples.shape[1] not in (7, 14):
        raise ValueError(f"joint samples must have shape (T, 7) or (T, 14), got {samples.shape}")
    if samples.shape[0] != times.shape[0]:
        raise ValueError(f"times has {times.shape[0]} entries but the samples have {samples.shape[0]} rows")
    if times.shape[0] < 4:
        raise ValueError(f"a joint trajectory needs at least 4 samples, got {times.shape[0]}")
    if not np.all(np.diff(times) > 0):
        raise ValueError("times must be strictly increasing")
    if not (np.all(np.isfinite(times)) and np.all(np.isfinite(samples))):
        raise ValueError("times and joint samples must be finite")
    return times, samples


def smooth_joint_trajectory(times, samples, *, knot_spacing: float = DEFAULT_KNOT_SPACING,
                            position_noise: float = DEFAULT_POSITION_NOISE,
                            velocity_noise: float = DEFAULT_VELOCITY_NOISE) -> PiecewisePolynomial:
    """Fits a smooth, self-consistent joint trajectory to (possibly noisy) samples.

    Args:
        times: sample times (s), shape (T,), strictly increasing; the trajectory keeps them as its time base.
        samples: shape (T, 7) joint angles (rad), or (T, 14) angles then velocities (rad/s).
        knot_spacing: spacing of the quintic B-spline's knots (s); smaller follows faster detail. Default 0.025.
            A trajectory shorter than two knot spacings is interpolated instead.
        position_noise: angle noise (rad) used to weight angle residuals. Default 0.01.
        velocity_noise: velocity noise (rad/s) used to weight velocity residuals (14 columns only). Default 0.1.

    Returns:
        A C^2 cubic PiecewisePolynomial of the 7 angles (rad) with breaks at ``times``.

    Raises:
        ValueError: on malformed input.
    """
    times, samples = _validate_samples(times, samples)
    if not knot_spacing > 0:
        raise ValueError(f"knot_spacing must be positive, got {knot_spacing}")
    q = samples[:, :7]
    t0, t1 = times[0], times[-1]
    degree = 5
    n_intervals = int(np.floor((t1 - t0) / knot_spacing))
    if n_intervals < 2:
        return PiecewisePolynomial.CubicWithContinuousSecondDerivatives(times, q.T, np.zeros((7, 1)),
                                                                        np.zeros((7, 1)))
    interior = np.linspace(t0, t1, n_intervals + 1)[1:-1]
    knots = np.concatenate([[t0] * (degree + 1), interior, [t1] * (degree + 1)])
    n_coef = len(knots) - degree - 1
    basis = BSpline(knots, np.eye(n_coef), degree, extrapolate=False)
    B = np.nan_to_num(basis(times))  # (T, n_coef)
    rows, rhs = [B / position_noise], [q / position_noise]
    if samples.shape[1] == 14:
        dB = np.nan_to_num(basis.derivative()(times))
        rows.append(dB / velocity_noise)
        rhs.append(samples[:, 7:] / velocity_noise)
    coef, *_ = np.linalg.lstsq(np.vstack(rows), np.vstack(rhs), rcond=None)  # (n_coef, 7)
    fit = BSpline(knots, coef, degree)
    q_fit = fit(times)
    v_fit = fit.derivative()(times)
    return PiecewisePolynomial.CubicWithContinuousSecondDerivatives(
        times, q_fit.T, v_fit[0].reshape(7, 1), v_fit[-1].reshape(7, 1))


def sample_template(template, *, random_state, sample_rate: float = 200.0, noise: bool = True,
                    n_timesteps: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Draws one joint trajectory from a learned template.

    Args:
        template: ``(model, component)``, where ``model.sample(n_samples, component=k, n_timesteps=...,
            random_state=rng, noise=bool)`` returns ``(X, y)`` with X of shape (n_samples, T, 14).
        random_state: ``int``, ``None`` or ``np.random.Generator``.
        sample_rate: the template's frame rate (Hz). Default 200.
        noise: passed to ``model.sample``. Default True.
        n_timesteps: passed to ``model.sample``; default the model's own length.

    Returns:
        ``(times, X)``: times (s), shape (T,), starting at 0, and X, shape (T, 14).
    """
    model, component = _unpack_template(template)
    rng = np.random.default_rng(random_state)
    X, _ = model.sample(1, component=component, n_timesteps=n_timesteps, random_state=rng, noise=noise)
    X = np.asarray(X, dtype=float)
    if X.ndim != 3 or X.shape[0] != 1 or X.shape[2] != 14:
        raise ValueError(f"template sample must have shape (1, T, 14), got {X.shape}")
    return np.arange(X.shape[1]) / float(sample_rate), X[0]


def _unpack_template(template) -> tuple[Any, int]:
    if not (isinstance(template, tuple) and len(template) == 2 and hasattr(template[0], "sample")):
        raise ValueError("a template must be a (model, component) pair whose model has a sample(...) method")
    return template[0], int(template[1])


class TemplateSource(Diagram):
    """Outputs the desired arm state and acceleration of one motion template or joint trajectory.

    The reference is fixed when the system is built: a template's stochastic sample is drawn once from a
    generator seeded by ``random_state`` (calcs draw nothing). Before the start the reference holds its first
    value; after its end it holds the final posture with zero velocity and acceleration. Implemented as a small
    Diagram around Drake's C++ ``TrajectorySource`` so a 1 ms step costs no Python.

    .. pydrake_system::

        name: TemplateSource
        output_ports:
        - desired_state
        - desired_acceleration

    ``desired_state`` is [q_d (7, rad); v_d (7, rad/s)]; ``desired_acceleration`` is (7, rad/s^2).

    Args:
        trajectory: a PiecewisePolynomial of the 7 angles (rad); or None when ``template`` or ``samples`` is given.
        template: ``(model, component)`` of a learned template (see ``sample_template``).
        samples: ``(times, X)`` with X of shape (T, 7) or (T, 14), smoothed by ``smooth_joint_trajectory``.
        random_state: seeds the template's sample. Default 0.
        sample_rate: the template's frame rate (Hz). Default 200.
        noise: passed to the template's ``sample``. Default True.
        smoothing: keyword arguments for ``smooth_joint_trajectory``.

    Attributes:
        trajectory: the angle trajectory in use (PiecewisePolynomial, 7 rows).
        samples: the raw ``(times, X)`` it was fitted to, or None.
    """

    def __init__(self, trajectory: PiecewisePolynomial | None = None, *, template=None, samples=None,
                 random_state=0, sample_rate: float = 200.0, noise: bool = True, smoothing: dict | None = None):
        super().__init__()
        given = [x is not None for x in (trajectory, template, samples)]
        if sum(given) != 1:
            raise ValueError("give exactly one of trajectory, template or samples")
        if template is not None:
            samples = sample_template(template, random_state=random_state, sample_rate=sample_rate, noise=noise)
        if samples is not None:
            times, X = samples
            trajectory = smooth_joint_trajectory(times, X, **(smoothing or {}))
            self.samples = (np.asarray(times, dtype=float), np.asarray(X, dtype=float))
        else:
            self.samples = None
        if trajectory.rows() != 7 or trajectory.cols() != 1:
            raise ValueError(f"trajectory must be 7x1, got {trajectory.rows()}x{trajectory.cols()}")
        self.trajectory = trajectory
        builder = DiagramBuilder()
        self._source = builder.AddNamedSystem(
            "trajectory", TrajectorySource(trajectory, output_derivative_order=2, zero_derivatives_beyond_limits=True))
        split = builder.AddNamedSystem("split", Demultiplexer([14, 7]))
        builder.Connect(self._source.get_output_port(), split.get_input_port())
        builder.ExportOutput(split.get_output_port(0), "desired_state")
        builder.ExportOutput(split.get_output_port(1), "desired_acceleration")
        builder.BuildInto(self)
        self.set_name("template_source")

    @property
    def start_time(self) -> float:
        """Start of the reference (s)."""
        return float(self.trajectory.start_time())

    @property
    def end_time(self) -> float:
        """End of the reference (s); the final posture is held afterwards."""
        return float(self.trajectory.end_time())

    def get_desired_state_output_port(self):
        """The ``desired_state`` output port, [q_d; v_d] (14)."""
        return self.GetOutputPort("desired_state")

    def get_desired_acceleration_output_port(self):
        """The ``desired_acceleration`` output port (7, rad/s^2)."""
        return self.GetOutputPort("desired_acceleration")

    def UpdateTrajectory(self, trajectory: PiecewisePolynomial) -> None:
        """Replaces the reference (for re-using a built diagram across episodes)."""
        if trajectory.rows() != 7 or trajectory.cols() != 1:
            raise ValueError(f"trajectory must be 7x1, got {trajectory.rows()}x{trajectory.cols()}")
        self.trajectory = trajectory
        self._source.UpdateTrajectory(trajectory)
