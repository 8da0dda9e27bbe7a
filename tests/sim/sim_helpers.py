"""Shared helpers of the balero.sim tests: a smooth joint motion and a stand-in for a learned template model."""

import numpy as np

from balero.sim import DEFAULT_Q0

RATE = 200.0
"""Frame rate of template samples (Hz)."""


def smooth_motion(t):
    """A smooth joint motion around DEFAULT_Q0 and its exact velocity: (T, 7) each."""
    w = 2 * np.pi * np.array([0.5, 0.7, 0.9, 1.1, 1.3, 1.5, 1.7])
    a = np.array([0.3, 0.2, 0.2, 0.4, 0.3, 0.2, 0.1])
    return DEFAULT_Q0 + a * np.sin(np.outer(t, w)), a * w * np.cos(np.outer(t, w))


class StandInTemplateModel:
    """Stand-in for a balero.learn model: ``sample`` returns (X, y), X of shape (n, T, 14), noisy like a template."""

    def __init__(self, n_timesteps=300):
        self.n_timesteps = n_timesteps
        self.calls = 0

    def sample(self, n_samples, component=0, n_timesteps=None, random_state=None, noise=True):
        assert isinstance(random_state, np.random.Generator)
        self.calls += 1
        T = n_timesteps or self.n_timesteps
        t = np.arange(T) / RATE
        X = np.empty((n_samples, T, 14))
        for n in range(n_samples):
            phase = random_state.uniform(0, 2 * np.pi)
            q, v = smooth_motion(t + phase + component)
            X[n] = np.hstack([q, v])
            if noise:
                X[n, :, :7] += random_state.normal(0, 0.005, (T, 7))
                X[n, :, 7:] += random_state.normal(0, 0.05, (T, 7))
        return X, np.full(n_samples, component)
