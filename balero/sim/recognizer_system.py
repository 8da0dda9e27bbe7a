"""TemplateRecognizerSystem: which template a watched movement belongs to, while it unfolds (docs/math.md §17)."""

from __future__ import annotations

import numpy as np
from pydrake.common.value import Value
from pydrake.systems.framework import BasicVector, Context, EventStatus, LeafSystem, State

DEFAULT_SAMPLE_RATE = 200.0
"""The recordings' rate (Hz) of the shipped demonstrations: one recogniser update per frame."""
DEFAULT_HORIZON = 100
"""Frames of the predicted rest of the movement on ``predicted_rest`` (0.5 s at 200 Hz)."""


class _Stream:
    """The recogniser's state in the context: an immutable NamedTuple of arrays, shared rather than copied when
    Drake clones a context (every update makes a new one)."""

    def __init__(self, state):
        self.state = state

    def __deepcopy__(self, memo):
        return self


class TemplateRecognizerSystem(LeafSystem):
    """Watches a movement and outputs the posterior over a fitted model's templates and the predicted rest of it.

    Every ``1 / sample_rate`` seconds, starting at t = 0, a periodic update reads ``observed_state`` as one
    recorded frame and updates the recogniser's state: the prefix's statistics under the templates' shape laws
    (:class:`balero.learn.shape_recognizer.ShapeRecognizer`, docs/math.md §18), or one streaming-filter step per
    component (``law="lgssm"``, :class:`balero.learn.streaming.TemplateRecognizer`, docs/math.md §17); the outputs
    are functions of that state only.

    .. pydrake_system::

        name: TemplateRecognizerSystem
        input_ports:
        - observed_state
        output_ports:
        - template_posterior
        - predicted_rest

    ``observed_state`` is one frame in the units the model was fitted in (obs_dim; on balero's arm the 14 of
    [q (rad); v (rad/s)], the recorded joint state); ``template_posterior`` is q(template | frames seen)
    (n_templates; the mixture weights before the first update); ``predicted_rest`` is the conditional mean of the
    next ``horizon`` frames under the most probable template (under the shape laws, that of the coarsened posterior,
    docs/math.md §18.4), frames concatenated (horizon * obs_dim, the input's
    units; the first frame is the one after the last seen).

    Abstract state: the recogniser's state (frames seen, the prefix's statistics per candidate duration and the
    inverse blocks of its evidence; or the filtered means and running log-likelihoods).

    Args:
        model: a fitted :class:`~balero.learn.BayesianLGSSMMixture` (or a :class:`~balero.library.TemplateLibrary`,
            whose model is used).
        sample_rate: the rate (Hz) the model's recordings were taken at, the update rate. Default 200.
        horizon: frames of ``predicted_rest`` (>= 0). Default 100.
        **recognizer_kwargs: passed to ``model.recognizer()``: ``law`` (``"shape"``, the templates' shape laws,
            docs/math.md §18, the default for a model that has them; or ``"lgssm"``), for ``"shape"``
            ``coarsening`` (the predicted rest's, docs/math.md §18.4), and for ``"lgssm"`` ``n_durations``,
            ``durations``, ``max_frames``.

    Raises:
        ValueError: on a non-positive ``sample_rate`` or a negative ``horizon``; NotFittedError on an unfitted model.
    """

    def __init__(self, model, sample_rate: float = DEFAULT_SAMPLE_RATE, horizon: int = DEFAULT_HORIZON,
                 **recognizer_kwargs):
        super().__init__()
        model = getattr(model, "model", model)  # a TemplateLibrary
        if not (np.isfinite(sample_rate) and sample_rate > 0):
            raise ValueError(f"sample_rate must be a positive rate in Hz, got {sample_rate!r}")
        if int(horizon) != horizon or horizon < 0:
            raise ValueError(f"horizon must be a number of frames >= 0, got {horizon!r}")
        self._recognizer = model.recognizer(**recognizer_kwargs)
        self._horizon = int(horizon)
        self._period = 1.0 / float(sample_rate)
        V = self._recognizer.obs_dim
        self._state_input = self.DeclareVectorInputPort("observed_state", V)
        self._stream_index = self.DeclareAbstractState(Value[object](_Stream(self._recognizer.initial_state())))
        self.DeclarePeriodicUnrestrictedUpdateEvent(self._period, 0.0, self._update)
        self._posterior_output = self.DeclareVectorOutputPort(
            "template_posterior", BasicVector(self._recognizer.n_templates), self._calc_template_posterior,
            prerequisites_of_calc={self.all_state_ticket()})
        self._rest_output = self.DeclareVectorOutputPort(
            "predicted_rest", BasicVector(self._horizon * V), self._calc_predicted_rest,
            prerequisites_of_calc={self.all_state_ticket()})

    @property
    def recognizer(self):
        """The :class:`~balero.learn.streaming.TemplateRecognizer` whose pure methods this system calls."""
        return self._recognizer

    @property
    def period(self) -> float:
        """The update period (s)."""
        return self._period

    @property
    def horizon(self) -> int:
        return self._horizon

    def get_observed_state_input_port(self):
        return self._state_input

    def get_template_posterior_output_port(self):
        return self._posterior_output

    def get_predicted_rest_output_port(self):
        return self._rest_output

    def stream_state(self, context: Context):
        """The streaming filter's state in ``context`` (``recognizer`` methods take it)."""
        return context.get_abstract_state(int(self._stream_index)).get_value().state

    def frames_seen(self, context: Context) -> int:
        return int(self.stream_state(context).t)

    def _update(self, context: Context, state: State) -> EventStatus:
        frame = self._state_input.Eval(context)
        try:
            new = self._recognizer.advance(self.stream_state(context), frame)
        except ValueError as err:  # the simulator stops with this error, naming the port and the time
            raise ValueError(f"observed_state at t = {context.get_time():.4f} s: {err}") from None
        state.get_mutable_abstract_state(int(self._stream_index)).set_value(_Stream(new))
        return EventStatus.Succeeded()

    def _calc_template_posterior(self, context: Context, output) -> None:
        output.SetFromVector(self._recognizer.template_posterior_of(self.stream_state(context)))

    def _calc_predicted_rest(self, context: Context, output) -> None:
        rec, s = self._recognizer, self.stream_state(context)
        comp = rec.component_posterior_of(s)
        template = int(np.argmax(np.bincount(rec.template_of, weights=comp, minlength=rec.n_templates)))
        members = np.nonzero(rec.template_of == template)[0]
        rest = rec.predict_rest_of(s, self._horizon, components=members)  # (len(members), horizon, V)
        w = comp[members] / comp[members].sum()
        output.SetFromVector(np.einsum("k,knv->nv", w, rest).ravel())


def recognize_movement(model, movement, every: int = 1) -> np.ndarray:
    """(T, n_templates) the posterior over templates after every frame of ``movement`` (T, obs_dim), in the
    model's recorded units (``model.recognizer()``).

    Args:
        every: read the posterior after every this many frames (and after the last), holding it in between: a
            read of the shape laws' posterior costs about twice a frame's step (docs/math.md §18.5). Default 1,
            every frame.
    """
    every = int(every)
    if every < 1:
        raise ValueError(f"every must be a number of frames >= 1, got {every!r}")
    recognizer = model.recognizer()
    frames = np.asarray(movement, dtype=float)
    out = np.zeros((len(frames), recognizer.n_templates))
    for t, frame in enumerate(frames):
        recognizer.update(frame, posterior=False)
        out[t] = recognizer.template_posterior() if t % every == 0 or t == len(frames) - 1 else out[t - 1]
    return out


def recognition_caption(template_posterior: np.ndarray, sample_rate: float = DEFAULT_SAMPLE_RATE, *,
                        names=None, start_time: float = 0.0) -> str:
    """A replay caption naming the recognised template as it changes, e.g. "recognised: T3 from 0.00 s, T1 from
    0.41 s (final posterior 0.99)".

    Args:
        template_posterior: (T, n_templates) the posterior after every frame (``TemplateRecognizer.update``'s).
        sample_rate: frames per second (Hz). Default 200.
        names: optional name per template (default "T<k>").
        start_time: the time (s) of the first frame in the replay. Default 0.
    """
    P = np.asarray(template_posterior, dtype=float)
    if P.ndim != 2 or P.shape[0] == 0:
        raise ValueError(f"template_posterior must be (T, n_templates) with T >= 1, got shape {P.shape}")
    best = np.argmax(P, axis=1)
    changes = np.concatenate([[0], np.nonzero(np.diff(best))[0] + 1])
    label = (lambda k: str(names[k])) if names is not None else (lambda k: f"T{k}")
    parts = [f"{label(best[i])} from {start_time + (i + 1) / sample_rate:.2f} s" for i in changes]
    return f"recognised: {', '.join(parts)} (final posterior {P[-1, best[-1]]:.2f})"
