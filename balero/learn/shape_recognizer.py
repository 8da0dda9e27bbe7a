"""The streaming recogniser under the templates' shape laws (docs/math.md §18): ``model.recognizer(law="shape")``.

It has the interface of :class:`~balero.learn.streaming.TemplateRecognizer` (the pure methods a Drake system
calls, and the stream of the object), so :class:`~balero.sim.recognizer_system.TemplateRecognizerSystem` and
``balero recognize`` use either. Under the shape law a template is its own "component": ``template_of`` is the
identity.

One frame adds its whitened basis vector to the statistics of every candidate duration and, for those the
movement can still have, carries the rank-one change into A^-1, log |A| and the products with A^-1 that the
evidence reads
(:func:`~balero.learn.shape_law.add_frame_evidence`, O(C V B (B + q + K) + C V q (q + K))); the posterior
integrates the weights out when asked with one (q + K)-square Cholesky factorisation per candidate and no product
with A^-1 (O(C (q + K)^3)); the predicted rest, under the coarsened posterior, reassembles its
factors from the statistics (docs/math.md §18.5).
"""

from __future__ import annotations

import numpy as np

from balero.learn import shape_law as sl
from balero.learn.streaming import TemplateRecognizer, logsumexp


class ShapeRecognizer(TemplateRecognizer):
    """Recognise a movement while it unfolds under the templates' shape laws (docs/math.md §18).

    After ``t`` frames the posterior over templates is ``model.recognize_proba`` of those ``t`` frames
    (``ended=False``): the duration is unknown and summed over a grid of candidates, each at least ``t`` frames.
    :meth:`finish` is the posterior once the movement is known to have ended (``ended=True``).

    Args:
        model: a fitted :class:`~balero.learn.BayesianLGSSMMixture` that kept its shape data (fitted by this
            version of balero).
        coarsening: alpha of the predicted rest's coarsened posterior (docs/math.md §18.4; default
            :data:`~balero.learn.shape_law.COARSENING`); None (or inf) for the model's exact conditional mean.
            The posterior over templates is never coarsened.

    Raises:
        sklearn.exceptions.NotFittedError: before ``model.fit``.
        ValueError: for a model without shape data, or a coarsening that is not positive.
    """

    def __init__(self, model, coarsening: float | None = sl.COARSENING):
        model._check_fitted()
        self.coarsening = sl.check_coarsening(coarsening)  # refused now, not at the first predicted rest
        self.model = model
        self.law = model.shape_law()
        self.n_templates = self.law.n_templates
        self.n_components = self.n_templates
        self.template_of = np.arange(self.n_templates)
        self.obs_dim = self.law.obs_dim
        self._log_weights = self.law.log_weights
        self._training_length = np.inf  # no mu_t to run out of: the base's update never warns
        self.reset()

    @property
    def is_phase(self) -> bool:
        """True: the posterior of a prefix marginalises the unknown duration (:meth:`finish` knows it)."""
        return True

    @property
    def durations(self) -> np.ndarray:
        """(C,) the candidate durations (frames)."""
        return self.law.durations.copy()

    def initial_state(self) -> sl.RunningEvidence:
        return sl.initial_evidence(self.law)

    def advance(self, state: sl.RunningEvidence, frame) -> sl.RunningEvidence:
        """The state after one more recorded frame (V,), in recorded units; ``state`` is not modified."""
        y = self.check_frame(frame)
        with np.errstate(over="ignore"):
            z = (y - self.law.mean) / self.law.scale
        if not np.all(np.isfinite(z)):
            raise ValueError(f"frame overflows once standardised with the fitted mean and scale (column "
                             f"{int(np.nonzero(~np.isfinite(z))[0][0])})")
        return sl.add_frame_evidence(self.law, state, z)

    def component_loglik_of(self, state) -> np.ndarray:
        """(n_templates,) log p(frames seen, T >= t | template), the weights and the duration integrated out."""
        return sl.prefix_loglik(self.law, state)

    def template_posterior_of(self, state) -> np.ndarray:
        """(n_templates,) q(template | frames seen) (a template is its own component here)."""
        return sl.posterior(self.law, sl.prefix_loglik(self.law, state))

    def duration_posterior_of(self, state) -> np.ndarray:
        """(n_templates, C) q(T_c | frames seen, template)."""
        return np.exp(sl.template_loglik(self.law, state)[1])

    def expected_duration_of(self, state) -> np.ndarray:
        return self.duration_posterior_of(state) @ self.law.durations

    def predict_rest_of(self, state, n_frames: int, components=None) -> np.ndarray:
        """(n_templates, n_frames, V) E[frames t .. t + n_frames - 1 | frames seen] under each template, recorded
        units (docs/math.md §18.4); ``components`` (templates here) selects rows."""
        from balero.learn.settings import as_int

        return sl.predict_rest(self.law, state, as_int("n_frames", n_frames, 0), components,
                               coarsening=self.coarsening)

    def finish(self) -> np.ndarray:
        """(n_templates,) the posterior once the movement is known to have ended after the frames seen: its
        duration is then t (``model.recognize_proba(..., ended=True)``)."""
        if self._state.t < 2:
            raise ValueError(f"finish needs at least 2 frames, got {self._state.t}")
        Z = (self.frames() - self.law.mean) / self.law.scale
        lw = sl.ended_loglik(self.law, Z) + self._log_weights
        return np.exp(lw - logsumexp(lw))
