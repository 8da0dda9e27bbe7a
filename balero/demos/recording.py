"""Recording a simulated trial like a motion-capture pipeline (VICON-style, 200 Hz).

From the simulated arm's true joint angles (balero.sim's per-step records at 1 kHz):

1. **Sampling**: every 5th step, i.e. 200 Hz (``SAMPLE_RATE``).
2. **Sensor noise**: white noise on every angle, with a per-trial SD drawn uniformly in
   [``NOISE_DEG_RANGE``] = [0.3, 0.5] degrees (marker jitter through the kinematic fit).
3. **Velocities are estimated**, never copied: a Savitzky-Golay derivative (quadratic, 11 samples = 55 ms window,
   ``scipy.signal.savgol_filter``) of the noisy angles, as a lab would do.
4. **Cut rule** (documented in ``balero/demos/__init__.py``): movement onset is detected in the recording
   itself, as the first frame where any joint speed, estimated with a longer Savitzky-Golay window
   (``ONSET_WINDOW`` = 41 samples, 205 ms; noise SD ~0.02 rad/s), exceeds ``ONSET_SPEED`` (0.3 rad/s); the
   window starts a random pre-roll (uniform in
   [``PREROLL_RANGE``] = [0.10, 0.30] s) before it and lasts ``WINDOW`` = 3.0 s (600 frames), whatever the
   style. Every trial thus has the same length T = 600 (the paper's v_{1:T}), its start is jittered so the
   alignment does not give the style away, and the window holds the whole movement, the catch and a quiet
   hold with the ball in the cup.
"""

from __future__ import annotations

import dataclasses

import numpy as np
from scipy.signal import savgol_filter

SAMPLE_RATE = 200.0
"""Recording rate (Hz)."""
NOISE_DEG_RANGE = (0.3, 0.5)
"""Range of the per-trial angle-noise SD (degrees)."""
SAVGOL_WINDOW = 11
"""Savitzky-Golay window (samples at 200 Hz: 55 ms)."""
SAVGOL_ORDER = 2
"""Quadratic: for the first derivative it equals the local linear fit, with 2.6x less noise gain than cubic."""
ONSET_SPEED = 0.3
"""Movement onset: first frame where a joint speed (smoothed over ``ONSET_WINDOW``) exceeds this (rad/s)."""
ONSET_WINDOW = 41
"""Savitzky-Golay window of the onset detector (samples): the 11-sample estimate's noise (SD ~0.17 rad/s at
0.5 degrees) would trigger it."""
PREROLL_RANGE = (0.10, 0.30)
"""Pre-roll before the onset kept in the window (s), uniform."""
WINDOW = 3.0
"""Length of every recorded trial (s)."""
N_FRAMES = int(round(WINDOW * SAMPLE_RATE))


@dataclasses.dataclass
class Recording:
    """One recorded trial.

    Attributes:
        sequence: (N_FRAMES, 14) noisy angles (rad), then estimated velocities (rad/s).
        cup_path: (N_FRAMES, 3) cup position in the world (m), as simulated.
        ball_path: (N_FRAMES, 3) ball centre in the world (m), as simulated.
        window_start: episode time of frame 0 (s).
        onset_time: detected movement onset, episode time (s).
        preroll: onset_time - window_start (s).
        noise_deg: the angle-noise SD used (degrees).
    """

    sequence: np.ndarray
    cup_path: np.ndarray
    ball_path: np.ndarray
    window_start: float
    onset_time: float
    preroll: float
    noise_deg: float


def estimate_velocities(angles: np.ndarray, sample_rate: float = SAMPLE_RATE) -> np.ndarray:
    """Savitzky-Golay velocity estimate (T, 7) in rad/s from angles (T, 7) in rad."""
    return savgol_filter(angles, SAVGOL_WINDOW, SAVGOL_ORDER, deriv=1, delta=1.0 / sample_rate, axis=0)


def detect_onset(angles: np.ndarray, sample_rate: float = SAMPLE_RATE, threshold: float = ONSET_SPEED) -> int:
    """Index of the first frame where any joint speed, smoothed over ``ONSET_WINDOW``, exceeds `threshold`.

    Args:
        angles: (T, 7) recorded (noisy) angles (rad).
        sample_rate: (Hz).
        threshold: (rad/s).

    Raises:
        ValueError: if the arm never moves.
    """
    velocities = savgol_filter(angles, ONSET_WINDOW, 2, deriv=1, delta=1.0 / sample_rate, axis=0)
    moving = np.flatnonzero(np.abs(velocities).max(axis=1) > threshold)
    if moving.size == 0:
        raise ValueError(f"no movement onset: no joint speed above {threshold} rad/s")
    return int(moving[0])


def record(times: np.ndarray, q: np.ndarray, p_cup: np.ndarray, p_ball: np.ndarray,
           rng: np.random.Generator) -> Recording:
    """Records one simulated trial.

    Args:
        times: (N,) episode times of the simulation steps (s), uniformly spaced, dividing 1/SAMPLE_RATE.
        q: (N, 7) true joint angles (rad).
        p_cup: (N, 3) cup positions (m, world).
        p_ball: (N, 3) ball positions (m, world).
        rng: draws the noise SD, the noise and the pre-roll.

    Returns:
        The Recording.

    Raises:
        ValueError: if the episode is too short for the window, or has no movement.
    """
    times = np.asarray(times, dtype=float)
    step = float(np.median(np.diff(times)))
    stride = int(round(1.0 / (SAMPLE_RATE * step)))
    if stride < 1 or abs(stride * step * SAMPLE_RATE - 1.0) > 1e-6:
        raise ValueError(f"simulation step {step} s does not divide the {SAMPLE_RATE} Hz recording period")
    t200 = times[::stride]
    noise_deg = float(rng.uniform(*NOISE_DEG_RANGE))
    angles = q[::stride] + np.radians(noise_deg) * rng.standard_normal(q[::stride].shape)
    velocities = estimate_velocities(angles)
    onset = detect_onset(angles)
    preroll_frames = int(round(rng.uniform(*PREROLL_RANGE) * SAMPLE_RATE))
    start = onset - preroll_frames
    if start < SAVGOL_WINDOW // 2 or start + N_FRAMES > len(t200) - SAVGOL_WINDOW // 2:
        raise ValueError(f"episode of {times[-1]:.2f} s is too short for a {WINDOW} s window starting at "
                         f"{t200[max(start, 0)]:.2f} s")
    window = slice(start, start + N_FRAMES)
    return Recording(sequence=np.hstack([angles[window], velocities[window]]),
                     cup_path=p_cup[::stride][window].copy(), ball_path=p_ball[::stride][window].copy(),
                     window_start=float(t200[start]), onset_time=float(t200[onset]),
                     preroll=preroll_frames / SAMPLE_RATE, noise_deg=noise_deg)
