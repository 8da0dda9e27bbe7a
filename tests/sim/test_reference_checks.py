"""Issue 13, cases 5 and 6: references are checked at the door of simulate_episode and TemplateSource (joint
limits, velocities, times and their spacing), and the smoothing solves a banded system, never a dense N x N one."""

import numpy as np
import pytest
from pydrake.trajectories import PiecewisePolynomial
from scipy.interpolate import BSpline

from balero.sim import TemplateSource, simulate_episode, smooth_joint_trajectory
from balero.sim import reference_checks
from balero.sim.config import DEFAULT_Q0, JOINT_NAMES, POSITION_UPPER_LIMITS, VELOCITY_LIMITS
from sim_helpers import RATE, smooth_motion


def _old_dense_coefficients(times, samples, knot_spacing=0.025, position_noise=0.01, velocity_noise=0.1):
    """The smoothing's coefficients as balero computed them before issue 13 (dense basis, lstsq)."""
    q = samples[:, :7]
    t0, t1, degree = times[0], times[-1], 5
    n_intervals = int(np.floor((t1 - t0) / knot_spacing))
    interior = np.linspace(t0, t1, n_intervals + 1)[1:-1]
    knots = np.concatenate([[t0] * (degree + 1), interior, [t1] * (degree + 1)])
    n_coef = len(knots) - degree - 1
    basis = BSpline(knots, np.eye(n_coef), degree, extrapolate=False)
    B = np.nan_to_num(basis(times))
    rows, rhs = [B / position_noise], [q / position_noise]
    if samples.shape[1] == 14:
        rows.append(np.nan_to_num(basis.derivative()(times)) / velocity_noise)
        rhs.append(samples[:, 7:] / velocity_noise)
    coef, *_ = np.linalg.lstsq(np.vstack(rows), np.vstack(rhs), rcond=None)
    return BSpline(knots, coef, degree)


def _values(trajectory, times):
    return np.asarray(trajectory.vector_values(times)).T


@pytest.mark.parametrize("columns", [7, 14])
@pytest.mark.parametrize("irregular", [False, True])
def test_banded_smoothing_equals_the_old_dense_formula(columns, irregular):
    rng = np.random.default_rng(1)
    t = np.arange(120) / RATE
    if irregular:
        t = np.sort(t + rng.uniform(-0.4, 0.4, t.size) / RATE)
    q, v = smooth_motion(t)
    X = np.hstack([q + rng.normal(0, 0.005, q.shape), v + rng.normal(0, 0.05, v.shape)])[:, :columns]
    old = _old_dense_coefficients(t, X)
    new = smooth_joint_trajectory(t, X)
    # The result is the cubic through the fit's values at the samples, clamped to the fit's end slopes.
    np.testing.assert_allclose(_values(new, t), old(t), rtol=0, atol=1e-9)
    ends = t[[0, -1]]
    np.testing.assert_allclose(_values(new.derivative(1), ends), old.derivative()(ends), rtol=0, atol=1e-7)


def test_an_underdetermined_smoothing_gives_the_dense_minimum_norm_fit():
    t = np.linspace(0.0, 0.3, 9)  # 37.5 ms apart, knots every 25 ms: fewer samples than coefficients
    q, _ = smooth_motion(t)
    np.testing.assert_allclose(_values(smooth_joint_trajectory(t, q), t), _old_dense_coefficients(t, q)(t),
                               rtol=0, atol=1e-6)


def test_the_smoothing_memory_is_bounded(monkeypatch):
    """60 s at 1 kHz (60001 samples, 2405 coefficients) would need a 46 MB dense basis; the banded solve never
    forms anything of size coefficients x coefficients."""
    real = np.eye

    def no_big_identity(n, *args, **kwargs):
        assert n < 1000, f"a dense {n} x {n} matrix"
        return real(n, *args, **kwargs)

    monkeypatch.setattr(np, "eye", no_big_identity)
    t = np.arange(60001) / 1000.0
    q, v = smooth_motion(t)
    fit = smooth_joint_trajectory(t, np.hstack([q, v]))
    np.testing.assert_allclose(_values(fit, t[::997]), q[::997], atol=1e-3)


# ------------------------------------------------------------------------------------ case 6: the time unit
@pytest.mark.parametrize("span", [1500.0, 1e4])
def test_times_in_milliseconds_are_refused_with_a_hint_at_the_unit(span):
    t = np.linspace(0.0, span, 301 if span < 5e3 else 4)
    q = np.tile(DEFAULT_Q0, (t.size, 1))
    with pytest.raises(ValueError, match=r"a reference must end by, and span at most, 60 s.*(milliseconds|seconds)"):
        TemplateSource(samples=(t, q))
    with pytest.raises(ValueError, match="span at most"):
        simulate_episode((t, q), correction=False)


def test_sample_spacing_is_checked():
    q = np.tile(DEFAULT_Q0, (5, 1))
    with pytest.raises(ValueError, match=r"samples 1 and 2 are 1e-06 s apart.*at least 0.0001 s"):
        TemplateSource(samples=(np.array([0.0, 0.1, 0.100001, 0.2, 0.3]), q))
    with pytest.raises(ValueError, match=r"samples 2 and 3 are 2 s apart.*at most 0.5 s"):
        TemplateSource(samples=(np.array([0.0, 0.1, 0.2, 2.2, 2.3]), q))


# ------------------------------------------------------------------------------------ case 5: joint limits
def test_an_elbow_past_its_limit_is_refused_naming_the_joint():
    t, q = np.arange(200) / RATE, np.tile(DEFAULT_Q0, (200, 1))
    q[100:, 3] = POSITION_UPPER_LIMITS[3] + 0.5
    pattern = (rf"joint eb \(angle column 3\) is {POSITION_UPPER_LIMITS[3] + 0.5:.4g} rad at t = 0.5 s, beyond "
               rf"its upper limit {POSITION_UPPER_LIMITS[3]:.4f} rad")
    with pytest.raises(ValueError, match=pattern):
        simulate_episode((t, q), correction=False)
    with pytest.raises(ValueError, match="joint eb"):
        TemplateSource(samples=(t, q))


def test_ten_radians_everywhere_is_refused():
    t = np.arange(100) / RATE
    with pytest.raises(ValueError, match=r"joint sfe .* is 10 rad"):
        simulate_episode((t, np.full((100, 7), 10.0)), correction=False)


def test_a_trajectory_past_the_limits_is_refused_too():
    q = np.array(DEFAULT_Q0) + np.array([0, 0, 0, 0, 0, 0, 3.0])
    reference = PiecewisePolynomial.ZeroOrderHold([0.0, 1.0], np.column_stack([q, q]))
    with pytest.raises(ValueError, match=r"reference trajectory: joint waa"):
        simulate_episode(reference, correction=False)
    with pytest.raises(ValueError, match="joint waa"):
        TemplateSource(reference)


def test_within_the_margin_is_accepted():
    t, q = np.arange(100) / RATE, np.tile(DEFAULT_Q0, (100, 1))
    q[:, 3] = POSITION_UPPER_LIMITS[3] + 0.5 * reference_checks.LIMIT_MARGIN
    TemplateSource(samples=(t, q))


def test_velocities_beyond_the_bound_are_refused():
    t, q = np.arange(100) / RATE, np.tile(DEFAULT_Q0, (100, 1))
    v = np.zeros_like(q)
    v[40, 4] = 5 * VELOCITY_LIMITS[4]
    with pytest.raises(ValueError, match=rf"joint {JOINT_NAMES[4]} moves at {5 * VELOCITY_LIMITS[4]:g} rad/s"):
        TemplateSource(samples=(t, np.hstack([q, v])))
    jump = q.copy()
    jump[50:, 0] += 1.5  # within the limits, but 1.5 rad in 5 ms
    with pytest.raises(ValueError, match=r"reference trajectory: joint sfe moves at"):
        TemplateSource(PiecewisePolynomial.FirstOrderHold(t, jump.T))
