"""balero.learn: a library of motion templates from unlabelled time series (numpy, scipy, sklearn's base; no Drake).

The estimator :class:`BayesianLGSSMMixture` ([CKP08] §2, derived in docs/math.md) clusters sequences by their
dynamics with a variational-Bayes Dirichlet mixture of Bayesian LGSSMs and keeps a generative model per cluster.
The estimator (:mod:`balero.learn.mixture`) holds no arithmetic; it validates its arguments
(:mod:`balero.learn.settings`), runs restarts and keeps one. Everything else is pure functions in their own
modules:

- :mod:`balero.learn.engine`: one restart: the E-step, the bound F, the outer VB iteration (:class:`RestartState`).
- :mod:`balero.learn.merges`: merge moves at the end of template selection; :mod:`balero.learn.pool`: restarts in
  worker processes.
- :mod:`balero.learn.smoother`: augmented Kalman filter / RTS smoother (shared covariances, batched means).
- :mod:`balero.learn.assignments`: q(z) (exact Poisson-binomial or second order) and the concentration.
- :mod:`balero.learn.parameters`: q(Theta), its KL, ARD / mu / omega updates.
- :mod:`balero.learn.statistics`: r-weighted sufficient statistics.
- :mod:`balero.learn.data`: validation, standardisation, padding; :mod:`balero.learn.initialization`: restarts'
  starting points.
- :mod:`balero.learn.phase`: phase-indexed templates (the phase grid, each template's duration law).
- :mod:`balero.learn.persistence`: the on-disk format.
- :mod:`balero.learn.templates`: templates as groups of components (the merge tree and its cut, docs/math.md §16).
- Recognition: :mod:`balero.learn.shape_law` (each template's shape law, built from its members, docs/math.md §18)
  and :mod:`balero.learn.shape_recognizer` (its streaming recogniser, ``model.recognizer()``);
  :mod:`balero.learn.streaming` (the LGSSMs' own, ``law="lgssm"``, §17).

:data:`LEARNERS` names three settings of the estimator, to compare on the same data: ``"time"`` (the defaults:
time-indexed, the full likelihood, mu_t = 0 while templates are chosen, then refined free), ``"paper"``
([CKP08]'s model: time-indexed, the full likelihood, free mu_t) and ``"phase"`` (phase-indexed templates with
duration laws and free mu_t, docs/math.md §15). The coarsened and the tempered likelihood (``evidence_frames``, ``likelihood_power``) combine with any.

Example::

    from balero.learn import BayesianLGSSMMixture
    model = BayesianLGSSMMixture(n_components=[20, 30], hidden_dim=35, n_init=2, random_state=0, n_jobs=2)
    labels = model.fit_predict(sequences)          # list of (n_timesteps_i, 14) arrays
    P = model.recognize_proba(new_recordings)      # (N, n_templates_) under the templates' shape laws
    X, y = model.sample(5, template=0, noise=False, random_state=1)   # (5, template_n_timesteps_[0], 14), your units
    model.save("library.npz"); same = BayesianLGSSMMixture.load("library.npz")
"""

from balero.learn.mixture import BayesianLGSSMMixture, ConvergenceWarning

LEARNERS = {
    "time": dict(time_base="time", evidence_frames=None, likelihood_power=1.0, mu_mode="zero"),
    "paper": dict(time_base="time", evidence_frames=None, likelihood_power=1.0, mu_mode="free", template_rule="components"),
    "phase": dict(time_base="phase", evidence_frames=None, likelihood_power=1.0, mu_mode="free"),
}

__all__ = ["BayesianLGSSMMixture", "ConvergenceWarning", "LEARNERS"]
