"""The motion-capture style recording: rate, noise, velocity estimation, cut rule."""

import numpy as np
import pytest
from scipy.signal import savgol_coeffs

from balero.demos import recording


def _episode(duration=4.2, onset=0.8, dt=1e-3):
    t = np.arange(0.0, duration + 1e-9, dt)
    u = np.clip((t - onset) / 0.8, 0, 1)
    q = np.outer(np.sin(np.pi * u) ** 2, np.linspace(0.3, 1.2, 7))  # moves from onset, back by onset + 0.8
    qdot = np.outer(np.pi / 0.8 * np.sin(2 * np.pi * u) * ((t > onset) & (t < onset + 0.8)), np.linspace(0.3, 1.2, 7))
    return t, q, qdot


def test_velocities_are_estimated_to_noise_level():
    t, q, qdot = _episode()
    rec = recording.record(t, q, np.zeros((t.size, 3)), np.zeros((t.size, 3)), np.random.default_rng(0))
    assert rec.sequence.shape == (recording.N_FRAMES, 14)
    frames = np.round((rec.window_start + np.arange(recording.N_FRAMES) / recording.SAMPLE_RATE) * 1000).astype(int)
    angle_err = rec.sequence[:, :7] - q[frames]
    assert 0.7 * np.radians(rec.noise_deg) < angle_err.std() < 1.3 * np.radians(rec.noise_deg)
    vel_err = rec.sequence[:, 7:] - qdot[frames]
    # The Savitzky-Golay derivative of white noise has SD = sigma * rate * |filter coefficients|.
    gain = np.linalg.norm(savgol_coeffs(recording.SAVGOL_WINDOW, recording.SAVGOL_ORDER, deriv=1))
    expected = np.radians(rec.noise_deg) * recording.SAMPLE_RATE * gain
    assert vel_err.std() < 1.5 * expected
    assert vel_err.std() > 0.7 * expected  # the velocities are estimated, not copied from the simulator


def test_cut_rule_onset_minus_preroll_fixed_window():
    t, q, _ = _episode(onset=0.9)
    rngs = [np.random.default_rng(s) for s in range(5)]
    recs = [recording.record(t, q, np.zeros((t.size, 3)), np.zeros((t.size, 3)), r) for r in rngs]
    for rec in recs:
        assert rec.sequence.shape[0] == recording.N_FRAMES
        assert abs(rec.onset_time - 0.9) < 0.06  # detected in the noisy recording itself
        assert recording.PREROLL_RANGE[0] - 1e-9 <= rec.preroll <= recording.PREROLL_RANGE[1] + 1e-9
        np.testing.assert_allclose(rec.window_start, rec.onset_time - rec.preroll, atol=1e-9)
    assert len({round(r.window_start, 3) for r in recs}) > 1  # the start is jittered


def test_too_short_or_still_episodes_are_refused():
    t, q, _ = _episode(duration=2.0)
    with pytest.raises(ValueError, match="too short"):
        recording.record(t, q, np.zeros((t.size, 3)), np.zeros((t.size, 3)), np.random.default_rng(0))
    still = np.zeros_like(q)
    with pytest.raises(ValueError, match="no movement onset"):
        recording.detect_onset(still[::5])
