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
    rec = recording.record(t, q, np.zeros((t.size, 3)), np.zeros((t.size, 3)), np.random.default_rng(0), 2.5)
    n = len(rec.sequence)
    assert rec.sequence.shape == (n, 14)
    frames = np.round((rec.window_start + np.arange(n) / recording.SAMPLE_RATE) * 1000).astype(int)
    angle_err = rec.sequence[:, :7] - q[frames]
    assert 0.7 * np.radians(rec.noise_deg) < angle_err.std() < 1.3 * np.radians(rec.noise_deg)
    vel_err = rec.sequence[:, 7:] - qdot[frames]
    # The Savitzky-Golay derivative of white noise has SD = sigma * rate * |filter coefficients|.
    gain = np.linalg.norm(savgol_coeffs(recording.SAVGOL_WINDOW, recording.SAVGOL_ORDER, deriv=1))
    expected = np.radians(rec.noise_deg) * recording.SAMPLE_RATE * gain
    assert vel_err.std() < 1.5 * expected
    assert vel_err.std() > 0.7 * expected  # the velocities are estimated, not copied from the simulator


def test_cut_rule_from_onset_minus_preroll_to_catch_plus_tail():
    t, q, _ = _episode(onset=0.9)
    for seed, catch_time in ((0, 2.0), (1, 2.0), (2, 2.73), (3, 3.1)):
        rec = recording.record(t, q, np.zeros((t.size, 3)), np.zeros((t.size, 3)), np.random.default_rng(seed),
                               catch_time)
        assert abs(rec.onset_time - 0.9) < 0.06  # detected in the noisy recording itself
        assert rec.preroll == pytest.approx(recording.PREROLL, abs=1e-9)
        np.testing.assert_allclose(rec.window_start, rec.onset_time - recording.PREROLL, atol=1e-9)
        last = rec.window_start + (len(rec.sequence) - 1) / recording.SAMPLE_RATE
        assert catch_time + recording.TAIL - 1.0 / recording.SAMPLE_RATE - 1e-9 <= last
        assert last < catch_time + recording.TAIL
        assert len(rec.cup_path) == len(rec.ball_path) == len(rec.sequence)


def test_cut_window_refuses_a_catch_before_the_onset():
    with pytest.raises(ValueError, match="not after the movement onset"):
        recording.cut_window(np.arange(100) / 200.0, 0.3, 0.2)


def test_too_short_or_still_episodes_are_refused():
    t, q, _ = _episode(duration=2.0)
    with pytest.raises(ValueError, match="too short"):
        recording.record(t, q, np.zeros((t.size, 3)), np.zeros((t.size, 3)), np.random.default_rng(0), 1.8)
    still = np.zeros_like(q)
    with pytest.raises(ValueError, match="no movement onset"):
        recording.detect_onset(still[::5])


def test_recut_is_the_cut_rule_and_refuses_a_window_that_is_too_short():
    import dataclasses

    import balero.demos
    from balero.demos.generate import recut

    data = balero.demos.load_default().subset(range(4))
    # Widen trial 0 by 7 frames at each end (as the first rule's windows were): recut restores the rule's window.
    wide = [np.vstack([np.repeat(s[:1], 7, 0), s, np.repeat(s[-1:], 7, 0)]) for s in
            (data.sequences[0], data.cup_paths[0], data.ball_paths[0])]
    meta = {k: v.copy() for k, v in data.metadata.items()}
    meta["window_start"][0] -= 7 / data.sample_rate
    widened = dataclasses.replace(data, sequences=[wide[0], *data.sequences[1:]],
                                  cup_paths=[wide[1], *data.cup_paths[1:]], ball_paths=[wide[2], *data.ball_paths[1:]],
                                  metadata=meta)
    again = recut(widened)
    for a, b in zip(again.sequences, data.sequences):
        np.testing.assert_array_equal(a, b)
    np.testing.assert_allclose(again.metadata["window_start"], data.metadata["window_start"], atol=1e-12)
    short = dataclasses.replace(data, sequences=[data.sequences[0][3:], *data.sequences[1:]],
                                cup_paths=[data.cup_paths[0][3:], *data.cup_paths[1:]],
                                ball_paths=[data.ball_paths[0][3:], *data.ball_paths[1:]],
                                metadata={**data.metadata, "window_start": data.metadata["window_start"] + np.array(
                                    [3 / data.sample_rate, 0, 0, 0])})
    with pytest.raises(ValueError, match="trial 0"):
        recut(short)
