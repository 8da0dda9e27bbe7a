"""TemplateSource: a learned motion template (or a given joint trajectory) as a smooth desired state.

Smoothing choice. Template samples and recordings are noisy: angles carry sensor-like noise and velocities are
estimates. An interpolating spline through them would pass the noise on, amplified twice, into the reference
acceleration. Instead ``smooth_joint_trajectory`` fits, per joint, one least-squares quintic B-spline with knots
every ``knot_spacing`` seconds (default 25 ms, i.e. a ~20 Hz bandwidth, well above human arm motion) to the angles
and, when they are given, to the velocities at the same time (velocity residuals weighted by
``position_noise / velocity_noise``). The velocity reference is the fitted spline's derivative, so it is exactly
consistent with the position reference. The least-squares problem is banded (a quintic B-spline basis function
overlaps 5 neighbours), so it is solved through its banded normal equations: memory linear in the number of samples
and knots, never a dense (knots x knots) matrix. The fit is then resampled at the input times into a C^2 cubic
``PiecewisePolynomial``, whose value and (precomputed) derivative trajectories ``TemplateSource`` evaluates in C++
(fast, and its derivatives are exact).

``TemplateSource`` itself is a LeafSystem that keeps its reference in an abstract parameter of its context (see its
docstring for why and how).
"""

from __future__ import annotations

import inspect
from dataclasses import dataclass
from typing import Any

import numpy as np
import scipy.linalg
import scipy.sparse
import scipy.sparse.linalg
from pydrake.common.value import Value
from pydrake.systems.framework import AbstractParameterIndex, Context, LeafSystem
from pydrake.trajectories import PiecewisePolynomial, Trajectory
from scipy.interpolate import BSpline

from balero.sim import reference_checks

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
    reference_checks.check_times(times)
    return times, samples


def check_reference_samples(times, samples) -> tuple[np.ndarray, np.ndarray]:
    """Checks samples that are to be executed: their form, then the arm's joint limits and speeds.

    ``smooth_joint_trajectory`` itself checks the form only: it is also applied, as a linear map, to directions
    that are no movement (``balero.conditioning``).

    Args:
        times: (T,) s. samples: (T, 7) angles (rad) or (T, 14) angles then velocities (rad/s).

    Returns:
        (times, samples) as float arrays.

    Raises:
        ValueError: see ``balero.sim.reference_checks``.
    """
    times, samples = _validate_samples(times, samples)
    reference_checks.check_angles(times, samples[:, :7])
    if samples.shape[1] == 14:
        reference_checks.check_velocities(times, samples[:, 7:], "reference velocity samples")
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
    rows, rhs = [_design_matrix(times, knots, degree) / position_noise], [q / position_noise]
    if samples.shape[1] == 14:
        rows.append(_design_matrix(times, knots, degree, derivative=True) / velocity_noise)
        rhs.append(samples[:, 7:] / velocity_noise)
    coef = _banded_least_squares(scipy.sparse.vstack(rows).tocsr(), np.vstack(rhs), degree)  # (n_coef, 7)
    fit = BSpline(knots, coef, degree)
    q_fit = fit(times)
    v_fit = fit.derivative()(times)
    return PiecewisePolynomial.CubicWithContinuousSecondDerivatives(
        times, q_fit.T, v_fit[0].reshape(7, 1), v_fit[-1].reshape(7, 1))


class SmoothingOperator:
    """``smooth_joint_trajectory`` of (T, 14) samples as the linear map it is, for samples that change often.

    The fit treats every joint alike and is linear in its data, so one set of matrices serves all joints and any
    number of sample sets: ``angles, slopes = operator(q, v)`` gives, for angles q and velocities v of shape
    (..., T, 7), the smoothed angles at ``times`` (..., T, 7) and the spline's end slopes (..., 2, 7), what
    ``smooth_joint_trajectory(times, samples)`` evaluates at ``times`` and at its ends. The map is kept as the
    spline's coefficients (n_coef x T each for angles and velocities, n_coef about T / 5) and its basis at the
    times, a few times cheaper to apply than the (T x T) matrices it factors.

    Attributes:
        Kq, Kv: (T, T) the smoothed angles' matrices (angles = Kq q + Kv v), formed when asked for.
        Sq, Sv: (2, T) the end slopes' (slopes = Sq q + Sv v).
    """

    def __init__(self, times, *, knot_spacing: float = DEFAULT_KNOT_SPACING,
                 position_noise: float = DEFAULT_POSITION_NOISE, velocity_noise: float = DEFAULT_VELOCITY_NOISE):
        times = np.asarray(times, dtype=float)
        _validate_samples(times, np.zeros((len(times), 14)))
        T = len(times)
        t0, t1 = times[0], times[-1]
        degree = 5
        n_intervals = int(np.floor((t1 - t0) / knot_spacing))
        if n_intervals < 2:  # interpolated, with zero end slopes (as smooth_joint_trajectory)
            self._basis = scipy.sparse.identity(T, format="csr")
            self._coef_q, self._coef_v = np.eye(T), np.zeros((T, T))
            self.Sq, self.Sv = np.zeros((2, T)), np.zeros((2, T))
            return
        interior = np.linspace(t0, t1, n_intervals + 1)[1:-1]
        knots = np.concatenate([[t0] * (degree + 1), interior, [t1] * (degree + 1)])
        Dq = _design_matrix(times, knots, degree)
        Dv = _design_matrix(times, knots, degree, derivative=True)
        rows = scipy.sparse.vstack([Dq / position_noise, Dv / velocity_noise]).tocsr()
        rhs = scipy.sparse.block_diag([scipy.sparse.identity(T) / position_noise,
                                       scipy.sparse.identity(T) / velocity_noise]).toarray()
        coef = _banded_least_squares(rows, rhs, degree)                              # (n_coef, 2T)
        self._basis = Dq
        self._coef_q, self._coef_v = coef[:, :T], coef[:, T:]
        slopes = Dv[[0, T - 1]] @ coef                                              # (2, 2T)
        self.Sq, self.Sv = slopes[:, :T], slopes[:, T:]

    def __call__(self, q: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        coef = self._coef_q @ q + self._coef_v @ v                                  # (..., n_coef, 7)
        n, j = coef.shape[-2:]
        flat = np.moveaxis(coef, -2, 0).reshape(n, -1)
        angles = np.moveaxis(np.asarray(self._basis @ flat).reshape((-1,) + coef.shape[:-2] + (j,)), 0, -2)
        return angles, self.Sq @ q + self.Sv @ v

    @property
    def Kq(self) -> np.ndarray:
        return np.asarray(self._basis @ self._coef_q)

    @property
    def Kv(self) -> np.ndarray:
        return np.asarray(self._basis @ self._coef_v)


def _design_matrix(times, knots, degree, derivative=False) -> scipy.sparse.csr_matrix:
    """The B-spline basis (or its derivative) at ``times``, sparse (T, n_coef), ``degree + 1`` nonzeros a row.

    The derivative uses d/dt B_j,k = k / (t_j+k - t_j) B_j,k-1 - k / (t_j+k+1 - t_j+1) B_j+1,k-1, the degree k-1
    basis on the knots without their first and last entry.
    """
    if not derivative:
        return BSpline.design_matrix(times, knots, degree).tocsr()
    lower = BSpline.design_matrix(times, knots[1:-1], degree - 1)  # (T, n_coef - 1)
    n_coef = len(knots) - degree - 1
    w = degree / (knots[degree + 1:degree + n_coef] - knots[1:n_coef])  # (n_coef - 1,), knots distinct here
    D = scipy.sparse.diags([-w, w], [0, 1], shape=(n_coef - 1, n_coef))
    return (lower @ D).tocsr()


def _banded_least_squares(A: scipy.sparse.csr_matrix, b: np.ndarray, bandwidth: int) -> np.ndarray:
    """The least-squares solution of A x = b for a matrix whose normal matrix A^T A has the given bandwidth.

    Solved by a banded Cholesky factorisation of the normal equations (memory O(n_coef * bandwidth)). Where A is
    rank deficient or nearly so (too few samples for the knots), the minimum-norm solution instead, by sparse LSQR,
    which is what a dense ``lstsq`` returns there.

    Args:
        A: (rows, n) sparse. b: (rows, m). bandwidth: the number of superdiagonals of A^T A.

    Returns:
        x of shape (n, m).
    """
    N = (A.T @ A).todia()
    n = N.shape[0]
    ab = np.zeros((bandwidth + 1, n))  # upper banded form for cholesky_banded: ab[u - d, d:] = diag(N, d)
    for offset, data in zip(N.offsets, N.data):
        if 0 <= offset <= bandwidth:
            ab[bandwidth - offset, offset:] = data[offset:]
    rhs = np.asarray(A.T @ b)
    try:
        factor = scipy.linalg.cholesky_banded(ab, lower=False)
        diag = factor[-1]
        if diag.min() > 1e-6 * diag.max():  # condition of A below ~1e6: the normal equations keep ~4 digits less
            return scipy.linalg.cho_solve_banded((factor, False), rhs)
    except np.linalg.LinAlgError:
        pass
    return np.column_stack([scipy.sparse.linalg.lsqr(A, b[:, j], atol=1e-14, btol=1e-14, iter_lim=50 * n)[0]
                            for j in range(b.shape[1])])


def sample_template(template, *, random_state, sample_rate: float = 200.0, noise: bool = True,
                    n_timesteps: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Draws one joint trajectory from a learned template.

    Args:
        template: ``(model, k)``, where ``model.sample(n_samples, template=k, n_timesteps=...,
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
    # balero's models and libraries take the template as ``template=``; a model of the older contract (or a user's
    # stand-in) that knows only ``component=`` gets it there
    which = "template" if "template" in inspect.signature(model.sample).parameters else "component"
    X, _ = model.sample(1, n_timesteps=n_timesteps, random_state=rng, noise=noise, **{which: component})
    X = np.asarray(X, dtype=float)
    if X.ndim != 3 or X.shape[0] != 1 or X.shape[2] != 14:
        raise ValueError(f"template sample must have shape (1, T, 14), got {X.shape}")
    return np.arange(X.shape[1]) / float(sample_rate), X[0]


def is_template(reference) -> bool:
    """Whether ``reference`` is a learned ``(model, component)`` pair (its model has a ``sample`` method)."""
    return isinstance(reference, tuple) and len(reference) == 2 and hasattr(reference[0], "sample")


def _unpack_template(template) -> tuple[Any, int]:
    if not is_template(template):
        raise ValueError("a template must be a (model, component) pair whose model has a sample(...) method")
    return template[0], int(template[1])


REFERENCE_FORMS = ("(times, q) with q of shape (T, 7) or (T, 14), a PiecewisePolynomial of 7 angles, a "
                   "TemplateSource, or a learned (model, component) pair")
"""The forms of a reference that :func:`joint_trajectory` converts, in words (for error messages)."""


def joint_trajectory(reference, *, random_state=0, what: str = "reference",
                     other_forms: str = "") -> tuple[Trajectory, tuple[np.ndarray, np.ndarray] | None]:
    """The one converter from any reference to the joint trajectory the arm is asked to follow.

    Args:
        reference: ``(times, q)`` with times (s) of shape (T,) and q of shape (T, 7) angles (rad) or (T, 14)
            angles then velocities (rad/s), smoothed by :func:`smooth_joint_trajectory` after
            ``reference_checks.check_reference_samples``; a 7x1 ``PiecewisePolynomial`` of angles (rad), as it is;
            a ``TemplateSource``, its default trajectory; or a learned ``(model, component)`` pair, one sample
            (:func:`sample_template`, 200 Hz, with noise) smoothed as samples are.
        random_state: seeds a learned template's sample. Default 0.
        what: what the reference is called in error messages. Default "reference".
        other_forms: further forms the caller accepts itself, for the error message (e.g. ", or a System ...").

    Returns:
        (the 7x1 trajectory of angles (rad), the ``(times, X)`` samples it was smoothed from, or None).

    Raises:
        ValueError: on any other object, a trajectory that is not 7x1, or samples that fail the reference checks.
    """
    if isinstance(reference, TemplateSource):
        return reference.trajectory, reference.samples
    if isinstance(reference, PiecewisePolynomial):
        if reference.rows() != 7 or reference.cols() != 1:
            raise ValueError(f"a {what} trajectory must be 7x1, got {reference.rows()}x{reference.cols()}")
        return reference, None
    if is_template(reference):
        reference = sample_template(reference, random_state=random_state)
    elif not (isinstance(reference, tuple) and len(reference) == 2):
        raise ValueError(f"{what} must be {REFERENCE_FORMS}{other_forms}; got {type(reference).__name__}")
    times, X = check_reference_samples(*reference)
    return smooth_joint_trajectory(times, X), (np.asarray(times, dtype=float), np.asarray(X, dtype=float))



def _validate_trajectory(trajectory) -> Trajectory:
    """Checks the type, shape and time span of a trajectory (its values are checked in ``_Reference.of``)."""
    if not isinstance(trajectory, Trajectory):
        raise ValueError("trajectory must be a pydrake Trajectory (e.g. a PiecewisePolynomial) of the 7 angles, got "
                         f"{type(trajectory).__name__}")
    if trajectory.rows() != 7 or trajectory.cols() != 1:
        raise ValueError(f"trajectory must be 7x1, got {trajectory.rows()}x{trajectory.cols()}")
    if not trajectory.has_derivative():
        raise ValueError(f"trajectory must be differentiable (a {type(trajectory).__name__} is not)")
    if not (np.isfinite(trajectory.start_time()) and np.isfinite(trajectory.end_time())):
        raise ValueError(f"trajectory must span a finite time interval, got [{trajectory.start_time()}, "
                         f"{trajectory.end_time()}]")
    return trajectory


@dataclass(frozen=True, eq=False)
class _Reference:
    """One reference as a context's parameter holds it, ready for a cheap calc.

    Attributes:
        position: q_d(t), the 7 angles (rad): a copy of the trajectory given.
        velocity, acceleration: its first and second derivative trajectories (rad/s, rad/s^2), built once here so a
            calc only evaluates polynomials in C++.
        start_time, end_time: the interval (s) on which the derivatives are reported.
        state_before, state_after: [q_d; 0] held before the start and after the end, shape (14,), read-only.
    """

    position: Trajectory
    velocity: Trajectory
    acceleration: Trajectory
    start_time: float
    end_time: float
    state_before: np.ndarray
    state_after: np.ndarray

    @classmethod
    def of(cls, trajectory) -> _Reference:
        # A copy, as Drake's TrajectorySource keeps: the caller may change their trajectory in place later
        # (shiftRight, setPolynomialMatrixBlock, ...), which must not change a context behind its caches.
        trajectory = _validate_trajectory(trajectory).Clone()
        velocity = trajectory.MakeDerivative(1)
        reference_checks.check_trajectory(trajectory, velocity)
        t0, t1 = float(trajectory.start_time()), float(trajectory.end_time())
        before = np.concatenate([trajectory.value(t0)[:, 0], np.zeros(7)])
        after = np.concatenate([trajectory.value(t1)[:, 0], np.zeros(7)])
        before.setflags(write=False)
        after.setflags(write=False)
        return cls(trajectory, velocity, velocity.MakeDerivative(1), t0, t1, before, after)

    def __deepcopy__(self, memo) -> _Reference:
        # Drake clones a Value[object] parameter with copy.deepcopy on every context allocation, reset and Clone; an
        # immutable reference can be shared instead of copying its splines.
        return self


class _DefaultReference:
    """The parameter's model value: stands for the source's *current* default reference.

    Drake fills a context's parameter (when the context is allocated, and on ``SetDefaultContext``) with a clone,
    ``copy.deepcopy``, of the model value; this object's clone is the current default ``_Reference``, which is how
    ``UpdateTrajectory`` changes the default (pydrake does not let a Python system override
    ``SetDefaultParameters``). While the parameter is declared, Drake clones the given value into the model; then the
    clone is this object itself, so the model stays this proxy. No context ever holds the proxy.
    """

    def __init__(self, reference: _Reference):
        self.reference = reference
        self.declaring = False

    def __deepcopy__(self, memo):
        return self if self.declaring else self.reference


class TemplateSource(LeafSystem):
    """Outputs the desired arm state and acceleration of one motion template or joint trajectory.

    .. pydrake_system::

        name: TemplateSource
        output_ports:
        - desired_state
        - desired_acceleration

    ``desired_state`` is [q_d (7, rad); v_d (7, rad/s)] with v_d = dq_d/dt; ``desired_acceleration`` is
    dv_d/dt (7, rad/s^2). Before the reference's start both hold its first posture with zero velocity and
    acceleration; after its end, its final posture with zero velocity and acceleration.

    Where the reference lives. In an abstract *parameter* of the context (Drake's place for data that stays fixed
    during a simulation but may change between runs, as ``ConstantVectorSource`` keeps its value), not in a member
    of the system and not in state (nothing evolves it). So the calcs are pure functions of (time, parameter), a
    context or its ``Clone`` replays exactly what it holds, and re-using a built diagram for another reference sets
    it in that diagram's context with ``SetTrajectory(context, trajectory)`` (``EpisodeRunner`` does this per
    episode). Drake's C++ ``TrajectorySource`` instead keeps its trajectory as a member, and its
    ``UpdateTrajectory`` changes every live context at once. Here ``UpdateTrajectory`` changes only the system's
    *default*, which contexts receive when they are allocated or reset (``SetDefaultContext``).

    Cost. The parameter holds the angle trajectory and its two derivative trajectories, built once per reference,
    so a step evaluates polynomials in C++ and its Python work is a parameter read, one branch and two copies (about
    8 us per step for both outputs, see ``benchmarks/bench_sim.py``). Each output depends on time and on the
    parameter only (the system has no state and no inputs), so Drake computes it once per step and caches it for
    every reader.

    A template's stochastic sample is drawn once, at construction, from a generator seeded by ``random_state``;
    calcs draw nothing.

    Args:
        trajectory: a differentiable pydrake Trajectory (e.g. a PiecewisePolynomial) of the 7 angles (rad), 7x1; or
            None when ``template`` or ``samples`` is given.
        template: ``(model, component)`` of a learned template (see ``sample_template``).
        samples: ``(times, X)`` with times (s) of shape (T,) and X of shape (T, 7) angles (rad) or (T, 14) angles
            then velocities (rad/s), smoothed by ``smooth_joint_trajectory``.
        random_state: seeds the template's sample (``int``, ``None`` or ``np.random.Generator``). Default 0.
        sample_rate: the template's frame rate (Hz). Default 200.
        noise: passed to the template's ``sample``. Default True.
        smoothing: keyword arguments for ``smooth_joint_trajectory``. Default None (its defaults).

    Attributes:
        samples: the raw ``(times, X)`` the default trajectory was fitted to, or None.

    Raises:
        ValueError: unless exactly one of ``trajectory``, ``template`` and ``samples`` is given, or on malformed
            input.
    """

    def __init__(self, trajectory: Trajectory | None = None, *, template=None, samples=None,
                 random_state=0, sample_rate: float = 200.0, noise: bool = True, smoothing: dict | None = None):
        super().__init__()
        given = [x is not None for x in (trajectory, template, samples)]
        if sum(given) != 1:
            raise ValueError("give exactly one of trajectory, template or samples")
        if template is not None:
            samples = sample_template(template, random_state=random_state, sample_rate=sample_rate, noise=noise)
        if samples is not None:
            times, X = check_reference_samples(*samples)
            trajectory = smooth_joint_trajectory(times, X, **(smoothing or {}))
            self.samples = (np.asarray(times, dtype=float), np.asarray(X, dtype=float))
        else:
            self.samples = None
        self._default = _DefaultReference(_Reference.of(trajectory))
        self._default.declaring = True
        try:
            index = self.DeclareAbstractParameter(Value[object](self._default))
        finally:
            self._default.declaring = False
        self._reference_index = index
        # Time and the reference only: the outputs are cached across everything else that changes in a step.
        prerequisites = {self.time_ticket(), self.abstract_parameter_ticket(AbstractParameterIndex(index))}
        self._desired_state_output = self.DeclareVectorOutputPort(
            "desired_state", 14, self._calc_desired_state, prerequisites_of_calc=prerequisites)
        self._desired_acceleration_output = self.DeclareVectorOutputPort(
            "desired_acceleration", 7, self._calc_desired_acceleration, prerequisites_of_calc=prerequisites)
        self.set_name("template_source")

    @classmethod
    def of(cls, reference, *, random_state=0, what: str = "reference", other_forms: str = "") -> "TemplateSource":
        """A TemplateSource of any reference :func:`joint_trajectory` converts (a TemplateSource is returned as is).

        ``samples`` is kept as :func:`joint_trajectory` returns it.
        """
        if isinstance(reference, TemplateSource):
            return reference
        trajectory, samples = joint_trajectory(reference, random_state=random_state, what=what,
                                               other_forms=other_forms)
        source = cls(trajectory)
        source.samples = samples
        return source

    def _reference(self, context: Context) -> _Reference:
        return context.get_abstract_parameter(self._reference_index).get_value()

    # The two calcs run once per step each, so they are kept to a parameter read, one branch and C++ evaluations.
    def _calc_desired_state(self, context: Context, output) -> None:
        reference = context.get_abstract_parameter(self._reference_index).get_value()
        t = context.get_time()
        if t < reference.start_time:
            output.SetFromVector(reference.state_before)
        elif t > reference.end_time:
            output.SetFromVector(reference.state_after)
        else:
            x = output.get_mutable_value()  # (14,) view of the output's storage
            x[:7] = reference.position.value(t)[:, 0]
            x[7:] = reference.velocity.value(t)[:, 0]

    def _calc_desired_acceleration(self, context: Context, output) -> None:
        reference = context.get_abstract_parameter(self._reference_index).get_value()
        t = context.get_time()
        if reference.start_time <= t <= reference.end_time:
            output.SetFromVector(reference.acceleration.value(t))  # (7, 1)
        else:
            output.SetZero()

    @property
    def trajectory(self) -> Trajectory:
        """The default angle trajectory (7x1, rad): what a new or reset context holds."""
        return self._default.reference.position

    @property
    def start_time(self) -> float:
        """Start of the default reference (s); its first posture is held before."""
        return self._default.reference.start_time

    @property
    def end_time(self) -> float:
        """End of the default reference (s); its final posture is held afterwards."""
        return self._default.reference.end_time

    def get_desired_state_output_port(self):
        """The ``desired_state`` output port, [q_d (rad); v_d (rad/s)] (14)."""
        return self._desired_state_output

    def get_desired_acceleration_output_port(self):
        """The ``desired_acceleration`` output port (7, rad/s^2)."""
        return self._desired_acceleration_output

    def GetTrajectory(self, context: Context) -> Trajectory:
        """The angle trajectory (7x1, rad) that ``context`` (this system's own context) holds."""
        self._validate_context(context)
        return self._reference(context).position

    def SetTrajectory(self, context: Context, trajectory: Trajectory) -> None:
        """Sets the reference in ``context`` (this system's own; from a diagram's root context use
        ``source.GetMyMutableContextFromRoot(root_context)``). Outputs evaluated afterwards follow it.

        Args:
            context: this system's context.
            trajectory: a differentiable Trajectory of the 7 angles (rad), 7x1.

        Raises:
            ValueError: on a malformed trajectory or a context that is not this system's.
        """
        self._validate_context(context)
        context.get_mutable_abstract_parameter(self._reference_index).set_value(_Reference.of(trajectory))

    def UpdateTrajectory(self, trajectory: Trajectory) -> None:
        """Replaces the default reference: what contexts allocated or reset (``SetDefaultContext``) from now on hold.

        Live contexts keep their reference (set one with ``SetTrajectory``). ``samples`` becomes None.

        Args:
            trajectory: a differentiable Trajectory of the 7 angles (rad), 7x1.

        Raises:
            ValueError: on a malformed trajectory.
        """
        self._default.reference = _Reference.of(trajectory)
        self.samples = None

    def _validate_context(self, context: Context) -> None:
        try:
            self.ValidateContext(context)
        except RuntimeError as error:
            raise ValueError(f"not a context of this TemplateSource: {error}") from error
