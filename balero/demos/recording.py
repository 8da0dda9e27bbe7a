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
   trial starts ``PREROLL`` = 0.10 s before it (so it starts at rest, before the slow first part of the
   movement the detector cannot see) and ends ``TAIL`` = 0.40 s after the declared catch (0.7 s after the
   ball entered the cup). Lengths therefore differ from trial to trial, as a lab's cut recordings do.

   Why aligned at the onset and not jittered (balero's first dataset drew the pre-roll uniformly in
   0.10-0.30 s): a template is a generative model indexed by time since its start, so a random offset of up to
   0.2 s between its members smears their average and the template's mean movement misses the ball; a lab
   cuts at the detected onset, and the detection's own jitter (noise, each style's speed profile) remains.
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
PREROLL = 0.10
"""Kept before the detected onset (s)."""
TAIL = 0.40
"""Kept after the declared catch (s)."""


@dataclasses.dataclass
class Recording:
    """One recorded trial.

    Attributes:
        sequence: (T, 14) noisy angles (rad), then estimated velocities (rad/s).
        cup_path: (T, 3) cup position in the world (m), as simulated.
        ball_path: (T, 3) ball centre in the world (m), as simulated.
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
           rng: np.random.Generator, catch_time: float) -> Recording:
    """Records one simulated trial.

    Args:
        times: (N,) episode times of the simulation steps (s), uniformly spaced, dividing 1/SAMPLE_RATE.
        q: (N, 7) true joint angles (rad).
        p_cup: (N, 3) cup positions (m, world).
        p_ball: (N, 3) ball positions (m, world).
        rng: draws the noise SD and the noise.
        catch_time: when the catch was declared (episode time, s); the trial ends ``TAIL`` after it.

    Returns:
        The Recording.

    Raises:
        ValueError: if the episode does not hold the window, the catch is not after the onset, or the arm never
            moves.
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
    start, stop = cut_window(t200, float(t200[onset]), float(catch_time))
    if start < SAVGOL_WINDOW // 2 or stop > len(t200) - SAVGOL_WINDOW // 2:
        raise ValueError(f"episode of {times[-1]:.2f} s is too short for a window from {t200[max(start, 0)]:.2f} s "
                         f"to {catch_time + TAIL:.2f} s")
    window = slice(start, stop)
    return Recording(sequence=np.hstack([angles[window], velocities[window]]),
                     cup_path=p_cup[::stride][window].copy(), ball_path=p_ball[::stride][window].copy(),
                     window_start=float(t200[start]), onset_time=float(t200[onset]),
                     preroll=float(t200[onset] - t200[start]), noise_deg=noise_deg)


def cut_window(frame_times: np.ndarray, onset_time: float, catch_time: float) -> tuple[int, int]:
    """The cut rule: frame indices [start, stop) from ``PREROLL`` before the onset up to ``TAIL`` after the catch.

    Args:
        frame_times: (F,) episode times of the 200 Hz frames (s).
        onset_time: detected movement onset (s), one of ``frame_times``.
        catch_time: declared catch (s).

    Raises:
        ValueError: if the catch is not after the onset.
    """
    if not catch_time > onset_time:
        raise ValueError(f"catch at {catch_time:.3f} s is not after the movement onset at {onset_time:.3f} s")
    start = int(np.searchsorted(frame_times, onset_time - PREROLL - 0.25 / SAMPLE_RATE))
    stop = int(np.searchsorted(frame_times, catch_time + TAIL - 0.25 / SAMPLE_RATE))
    return start, stop
