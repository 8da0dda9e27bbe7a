"""Phase-indexed templates: recordings on a common phase grid, and each template's duration law (docs/math.md §15).

With ``time_base="phase"`` every sequence is resampled to ``phase_frames`` frames, evenly spaced from its first to
its last frame, before the mixture sees it, so that a template's time index is the phase of the movement and
members of different tempo are compared point for point. The duration a sequence took is modelled separately: per
template, its log-duration (in frames) is Normal with unknown mean and precision under a Normal-Gamma prior,
fitted to the template's members weighted by q(z). Generation draws a phase trajectory and plays it back at a
duration; recognition adds the duration's log-predictive to the phase-trajectory evidence.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from scipy.special import gammaln


def resampling_matrix(n_from: int, n_to: int) -> np.ndarray:
    """(n_to, n_from) linear interpolation from ``n_from`` evenly spaced samples of [0, 1] to ``n_to`` of them.

    Row i holds the weights of the two neighbours of u_i = i (n_from - 1) / (n_to - 1); rows sum to 1, and
    n_from == n_to gives the identity. Linear in the samples, so a linear-Gaussian trajectory stays one.
    """
    if n_from < 1 or n_to < 1:
        raise ValueError(f"resampling needs at least one sample at each end, got {n_from} -> {n_to}")
    R = np.zeros((n_to, n_from))
    if n_from == 1:
        R[:, 0] = 1.0
        return R
    u = np.linspace(0.0, n_from - 1.0, n_to)
    lo = np.minimum(np.floor(u).astype(int), n_from - 2)
    frac = u - lo
    R[np.arange(n_to), lo] = 1.0 - frac
    R[np.arange(n_to), lo + 1] += frac
    return R


def to_phase(sequences: list[np.ndarray], phase_frames: int) -> list[np.ndarray]:
    """Each (T_n, V) sequence resampled to (phase_frames, V) on the phase grid (module docstring)."""
    cache: dict[int, np.ndarray] = {}
    out = []
    for seq in sequences:
        T = seq.shape[0]
        if T not in cache:
            cache[T] = resampling_matrix(T, phase_frames)
        out.append(cache[T] @ seq)
    return out


class DurationLaw(NamedTuple):
    """q(m_k, tau_k) of each template's log-duration law: tau ~ Gamma(a, b), m | tau ~ N(m, 1 / (kappa tau)).

    Attributes:
        m, kappa, a, b: (K,) arrays; log-durations are in log frames.
    """

    m: np.ndarray
    kappa: np.ndarray
    a: np.ndarray
    b: np.ndarray

    def as_array(self) -> np.ndarray:
        """(K, 4) columns m, kappa, a, b (the on-disk form)."""
        return np.stack([self.m, self.kappa, self.a, self.b], axis=1)

    @classmethod
    def from_array(cls, arr: np.ndarray) -> "DurationLaw":
        arr = np.asarray(arr, dtype=float).reshape(-1, 4)
        return cls(*(arr[:, i].copy() for i in range(4)))

    def nominal_frames(self) -> np.ndarray:
        """(K,) the duration each template plays back at by default: exp of its posterior mean log-duration (the
        members' geometric mean duration), in frames, at least 2."""
        return np.maximum(2, np.rint(np.exp(self.m))).astype(np.int64)

    def _predictive_scale2(self) -> np.ndarray:
        """(K,) squared scale of the Student-t predictive, b (kappa + 1) / (a kappa)."""
        return self.b * (self.kappa + 1.0) / (self.a * self.kappa)

    def log_predictive(self, log_durations: np.ndarray) -> np.ndarray:
        """(N, K) log density of each log-duration under each template's posterior predictive (a Student t with
        2a degrees of freedom, location m, squared scale b (kappa + 1) / (a kappa))."""
        x = np.asarray(log_durations, dtype=float)[:, None]
        nu = 2.0 * self.a
        s2 = self._predictive_scale2()
        z2 = (x - self.m) ** 2 / s2
        return (gammaln((nu + 1) / 2) - gammaln(nu / 2) - 0.5 * np.log(nu * np.pi * s2)
                - (nu + 1) / 2 * np.log1p(z2 / nu))

    def sample(self, components: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """Durations in frames (at least 2) drawn from the predictive of each listed template."""
        k = np.asarray(components)
        x = self.m[k] + np.sqrt(self._predictive_scale2()[k]) * rng.standard_t(2.0 * self.a[k])
        return np.maximum(2, np.rint(np.exp(x))).astype(np.int64)


def fit_duration_law(r: np.ndarray, log_durations: np.ndarray) -> DurationLaw:
    """The conjugate posterior of every template's log-duration law from q(z) (docs/math.md §15).

    The prior is centred on the data: m0 the mean log-duration of all sequences, kappa0 = 1, a0 = 1 and
    b0 = a0 times their variance (at least 1e-4, a 1 % spread), so that a template with few members keeps a
    broad, data-scaled law.

    Args:
        r: (N, K) responsibilities.
        log_durations: (N,) log of each sequence's number of frames.
    """
    x = np.asarray(log_durations, dtype=float)
    m0, kappa0, a0 = float(x.mean()), 1.0, 1.0
    b0 = a0 * max(float(x.var()), 1e-4)
    R = r.sum(axis=0)
    xbar = (r * x[:, None]).sum(axis=0) / np.maximum(R, 1e-300)
    ss = (r * (x[:, None] - xbar) ** 2).sum(axis=0)
    kappa = kappa0 + R
    m = (kappa0 * m0 + R * xbar) / kappa
    a = a0 + 0.5 * R
    b = b0 + 0.5 * ss + 0.5 * kappa0 * R * (xbar - m0) ** 2 / kappa
    return DurationLaw(m=m, kappa=kappa, a=a, b=b)
