"""Rolling a template's LGSSM forward (docs/math.md §10): the one recursion behind ``BayesianLGSSMMixture.sample``
and the catch-conditioned search (``balero.conditioning``)."""

from __future__ import annotations

import numpy as np


def rollout(A: np.ndarray, B: np.ndarray, mu: np.ndarray | None, h1: np.ndarray, n_timesteps: int,
            hidden_noise: np.ndarray | None = None) -> np.ndarray:
    """Observations B h_t of h_t = A h_{t-1} + mu_t + eta^h_t, for P starts at once (standardised units).

    Args:
        A: (H, H) dynamics.
        B: (V, H) emission.
        mu: (T_mu, H) hidden-noise means (row 0 unused, mu_t = 0 beyond T_mu), or None for none.
        h1: (H,) or (H, P) initial states.
        n_timesteps: T.
        hidden_noise: None, or (T, H) hidden noise eta^h_t (row 0 unused), the same for every start.

    Returns:
        (T, V) when ``h1`` is (H,), else (T, V, P); no observation noise (add it to the result).
    """
    H = A.shape[0]
    single = np.ndim(h1) == 1
    h = np.array(h1, dtype=float, copy=True).reshape(H, -1)
    out = np.empty((n_timesteps, B.shape[0], h.shape[1]))
    for t in range(n_timesteps):
        if t > 0:
            h = A @ h
            if mu is not None and t < mu.shape[0]:
                h = h + mu[t][:, None]
            if hidden_noise is not None:
                h = h + hidden_noise[t][:, None]
        out[t] = B @ h
    return out[:, :, 0] if single else out
