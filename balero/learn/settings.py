"""The estimator's arguments checked and turned into the engine's :class:`~balero.learn.engine.Settings`.

Every check raises ``ValueError`` with a message that names the argument; nothing here fits anything.
"""

from __future__ import annotations

import numbers

import numpy as np

from balero.learn import engine
from balero.learn.parameters import Priors


def as_int(name: str, value, minimum: int) -> int:
    """``value`` as an int >= ``minimum`` (bools refused)."""
    if isinstance(value, bool) or not isinstance(value, numbers.Integral) or value < minimum:
        raise ValueError(f"{name} must be an integer >= {minimum}, got {value!r}")
    return int(value)


def as_float(name: str, value, minimum: float, strict: bool = True) -> float:
    """``value`` as a finite float > ``minimum`` (>= with ``strict=False``)."""
    try:
        x = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a number, got {value!r}") from None
    if not np.isfinite(x) or (x <= minimum if strict else x < minimum):
        raise ValueError(f"{name} must be a finite number {'>' if strict else '>='} {minimum}, got {value!r}")
    return x


INIT_METHODS = ("mixed", "kmeans", "kmeans10", "random")
"""The named starts of ``init_params`` (``BayesianLGSSMMixture``'s docstring)."""


def _init_setting(value):
    """``init_params`` validated: one of the method names, or (N,) integer labels as an int64 array."""
    if isinstance(value, str):
        if value not in INIT_METHODS:
            raise ValueError(f"init_params must be one of {', '.join(map(repr, INIT_METHODS))} or an array of labels, "
                             f"got {value!r}")
        return value
    try:
        labels = np.asarray(value)
    except Exception:  # noqa: BLE001 - anything numpy cannot read is a bad argument
        labels = None
    if labels is None or labels.ndim != 1 or labels.size == 0 or labels.dtype.kind not in "iu":
        got = f"an array of shape {labels.shape} and dtype {labels.dtype}" if labels is not None else repr(value)
        raise ValueError(f"init_params must be one of {', '.join(map(repr, INIT_METHODS))} or a 1-D array of "
                         f"integer labels (one per sequence), got {got}")
    if labels.min() < 0:
        raise ValueError("init_params labels must be integers >= 0")
    return labels.astype(np.int64)


def _choice(name, value, allowed):
    if not isinstance(value, str) or value not in allowed:
        raise ValueError(f"{name} must be one of {', '.join(repr(a) for a in allowed)}, got {value!r}")
    return value


def fit_settings(est) -> engine.Settings:
    """The validated, picklable settings of one fit of ``est`` (a ``BayesianLGSSMMixture``), shared by every
    restart; ``n_threads`` is :data:`balero.learn.engine.FIT_THREADS` (a fit with ``n_jobs`` > 1 lowers it to 1)."""
    init_params = _init_setting(est.init_params)
    if est.assignment_update not in ("exact", "second_order"):
        raise ValueError(f"assignment_update must be 'exact' or 'second_order', got {est.assignment_update!r}")
    if est.mu_mode not in ("free", "bayes", "zero"):
        raise ValueError(f"mu_mode must be 'free', 'bayes' or 'zero', got {est.mu_mode!r}")
    pairs = {}
    for name in ("hidden_noise_prior", "obs_noise_prior", "initial_noise_prior"):
        val = getattr(est, name)
        if np.shape(val) != (2,):
            raise ValueError(f"{name} must be a (shape, rate) pair, got {val!r}")
        pairs[name] = tuple(as_float(f"{name}[{i}]", x, 0.0) for i, x in enumerate(val))
    return engine.Settings(
        hidden_dim=as_int("hidden_dim", est.hidden_dim, 1),
        max_iter=as_int("max_iter", est.max_iter, 1),
        tol=as_float("tol", est.tol, 0.0, strict=False),
        init_params=init_params,
        assignment_update=est.assignment_update,
        priors=Priors(
            a_H=pairs["hidden_noise_prior"][0],
            b_H=pairs["hidden_noise_prior"][1],
            a_V=pairs["obs_noise_prior"][0],
            b_V=pairs["obs_noise_prior"][1],
            a_1=pairs["initial_noise_prior"][0],
            b_1=pairs["initial_noise_prior"][1],
            mu_mode=est.mu_mode,
            learn_mu_precision=bool(est.learn_mu_precision),
        ),
        mu_precision=as_float("mu_precision", est.mu_precision, 0.0),
        mu_burn_in=as_int("mu_burn_in", est.mu_burn_in, 0),
        mu_refine_iter=as_int("mu_refine_iter", est.mu_refine_iter, 0),
        initial_mean_precision=as_float("initial_mean_precision", est.initial_mean_precision, 0.0),
        learn_initial_mean_precision=bool(est.learn_initial_mean_precision),
        concentration=as_float("concentration", est.concentration, 0.0),
        learn_concentration=bool(est.learn_concentration),
        learn_ard=bool(est.learn_ard),
        n_threads=engine.FIT_THREADS,
        refine_restarts=_choice("refine_restarts", est.refine_restarts, ("kept", "all")),
        component_batch_size=as_int("component_batch_size", est.component_batch_size, 1),
        merge_moves=as_int("merge_moves", est.merge_moves, 0),
        merge_iter=as_int("merge_iter", est.merge_iter, 1),
        merge_tol=as_float("merge_tol", est.merge_tol, 0.0, strict=False),
        steady_state_tol=as_float("steady_state_tol", est.steady_state_tol, 0.0, strict=False),
        evidence_frames=None if est.evidence_frames is None else as_float("evidence_frames", est.evidence_frames, 0.0),
        power=_power(est.likelihood_power),
        hold_assignments=as_int("hold_assignments", est.hold_assignments, 0),
    )


def _power(value) -> float:
    power = as_float("likelihood_power", value, 0.0)
    if power > 1.0:
        raise ValueError(f"likelihood_power must be in (0, 1], got {power!r}: a power above 1 would count frames twice")
    return power


def phase_grid(est) -> int | None:
    """The number of phase frames of ``est`` (``time_base="phase"``), or None for time-indexed templates."""
    time_base = _choice("time_base", est.time_base, ("phase", "time"))
    if time_base == "time":
        return None
    return as_int("phase_frames", est.phase_frames, 2)


def velocity_index(value, obs_dim: int) -> np.ndarray:
    """``velocity_columns`` (None or distinct column indices in 0..obs_dim-1) as a sorted int array."""
    if value is None:
        return np.zeros(0, dtype=int)
    if isinstance(value, (str, bytes)) or not hasattr(value, "__iter__"):
        raise ValueError(f"velocity_columns must be None or a sequence of column indices, got {value!r:.100}")
    values = list(value)
    for v in values:
        if isinstance(v, bool) or not isinstance(v, numbers.Integral):
            raise ValueError(f"velocity_columns must hold integer column indices, got {v!r:.100}")
        if not 0 <= int(v) < obs_dim:
            raise ValueError(f"velocity_columns holds {int(v)}, outside the {obs_dim} columns (0..{obs_dim - 1})")
    idx = np.array(sorted(int(v) for v in values), dtype=int)
    if np.any(np.diff(idx) == 0):
        raise ValueError(f"velocity_columns repeats a column: {values!r:.100}")
    return idx


def n_components_list(value) -> list[int]:
    """``n_components`` (an int or a sequence of ints >= 1) as a list."""
    if isinstance(value, numbers.Integral) and not isinstance(value, bool):
        values = [value]
    else:
        try:
            values = list(value)
        except TypeError:
            raise ValueError(f"n_components must be an int or a sequence of ints, got {value!r}") from None
        if not values:
            raise ValueError("n_components is an empty sequence")
    return [as_int("n_components", v, 1) for v in values]


def check_init_labels(labels: np.ndarray, n_sequences: int, Ks: list[int]) -> None:
    """Refuse starting labels that are not one per sequence or not below every ``n_components``."""
    if labels.size != n_sequences:
        raise ValueError(f"init_params has {labels.size} labels, expected {n_sequences} (one per sequence)")
    if labels.max() >= min(Ks):
        raise ValueError(f"init_params labels go up to {labels.max()}, but n_components={min(Ks)} has only "
                         f"{min(Ks)} components (labels must be < n_components)")


def component_index(value, n: int, name: str = "component") -> int:
    """``value`` as an index in 0..n-1 of a component (or of a template, with ``name="template"``)."""
    if isinstance(value, bool) or not isinstance(value, numbers.Integral) or not 0 <= value < n:
        raise ValueError(f"{name} must be an int in [0, {n - 1}], got {value!r}")
    return int(value)


def restart_seeds(random_state, n_restarts: int) -> list[int]:
    """The seed of each of ``n_restarts`` restarts (each seeds its own ``np.random.Generator``): spawned from
    :func:`seed_sequence`, so they do not depend on ``n_jobs``."""
    return [int(c.generate_state(1, np.uint64)[0]) for c in seed_sequence(random_state).spawn(n_restarts)]


def seed_sequence(random_state) -> np.random.SeedSequence:
    """The ``np.random.SeedSequence`` that every restart's seed is spawned from."""
    if random_state is None:
        return np.random.SeedSequence()
    if isinstance(random_state, np.random.Generator):
        return np.random.SeedSequence(int(random_state.integers(2**63)))
    if isinstance(random_state, numbers.Integral) and not isinstance(random_state, bool) and random_state >= 0:
        return np.random.SeedSequence(int(random_state))
    raise ValueError(f"random_state must be None, a non-negative int or a numpy Generator, got {random_state!r}")


TEMPLATE_RULES = ("tree", "components")


def template_request(n_templates, template_rule):
    """``(rule, exact, bounds)`` from the estimator's ``n_templates`` and ``template_rule`` (docs/math.md §16).

    ``exact`` is the number of templates a user asked for (an int) or None; ``bounds`` a user's (lo, hi) range for
    the automatic cut, or None.
    """
    rule = _choice("template_rule", template_rule, TEMPLATE_RULES)
    if n_templates is None:
        return rule, None, None
    if isinstance(n_templates, (tuple, list)) and len(n_templates) == 2:
        lo, hi = (as_int("n_templates (lo, hi)", v, 1) for v in n_templates)
        if lo > hi:
            raise ValueError(f"n_templates range (lo, hi) needs lo <= hi, got {tuple(n_templates)!r}")
        exact, bounds = (lo, None) if lo == hi else (None, (lo, hi))
    else:
        if isinstance(n_templates, bool) or not isinstance(n_templates, numbers.Integral) or n_templates < 1:
            raise ValueError(f"n_templates must be None, an integer >= 1 or a (lo, hi) pair of them, got "
                             f"{n_templates!r}")
        exact, bounds = int(n_templates), None
    if rule == "components":
        raise ValueError("n_templates needs template_rule='tree' (with 'components' every component the bound keeps "
                         "is a template)")
    return rule, exact, bounds
