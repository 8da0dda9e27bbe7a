"""balero.learn: a library of motion templates from unlabelled time series (numpy + scipy only, no Drake).

The estimator :class:`BayesianLGSSMMixture` ([CKP08] §2, derived in MATH.md) clusters sequences by their
dynamics with a variational-Bayes Dirichlet mixture of Bayesian LGSSMs and keeps a generative model per cluster.
Inference kernels are pure functions in their own modules:

- :mod:`balero.learn.smoother`: augmented Kalman filter / RTS smoother (shared covariances, batched means).
- :mod:`balero.learn.assignments`: q(z) (exact Poisson-binomial or second order) and the concentration.
- :mod:`balero.learn.parameters`: q(Theta), its KL, ARD / mu / omega updates.
- :mod:`balero.learn.statistics`: r-weighted sufficient statistics.
- :mod:`balero.learn.persistence`: the on-disk format.
"""

from balero.learn.mixture import BayesianLGSSMMixture, ConvergenceWarning

__all__ = ["BayesianLGSSMMixture", "ConvergenceWarning"]
