"""The learn stage's fit: the mixture on the demonstrations, wrapped as a TemplateLibrary."""

from __future__ import annotations

from balero.study.config import StudyConfig


def learn_library(dataset, config: StudyConfig, *, verbose=1):
    """Fit the mixture on the dataset's sequences and wrap it as a TemplateLibrary.

    The labels are never used unless ``config.learner_options`` passes them as ``init_params`` (``balero learn
    --init-from-labels``); the study itself never does.
    """
    from balero.arm import OBS_NAMES
    from balero.learn import LEARNERS, BayesianLGSSMMixture
    from balero.library import TemplateLibrary
    from balero.recordings import velocity_columns

    if config.learner not in LEARNERS:
        raise ValueError(f"unknown learner {config.learner!r}; choose one of {', '.join(LEARNERS)}")
    names = getattr(dataset, "columns", None)  # plain recordings name their columns; balero's dataset is the arm's
    model = BayesianLGSSMMixture(
        n_components=tuple(config.n_components) if len(config.n_components) > 1 else config.n_components[0],
        hidden_dim=config.hidden_dim,
        n_init=config.n_init,
        max_iter=config.max_iter,
        tol=config.tol,
        random_state=config.seed,
        n_jobs=config.jobs,
        verbose=verbose,
        # a phase template plays its velocities back per second at any duration (docs/math.md §15.4)
        **{"velocity_columns": velocity_columns(OBS_NAMES if names is None else names) or None,
           **LEARNERS[config.learner], **config.learner_options},
    )
    model.fit(dataset.sequences)
    info = {
        "data": str(config.data or "shipped default"),
        "n_sequences": len(dataset.sequences),
        "hidden_dim": config.hidden_dim,
        "n_components": list(config.n_components),
        "learner": config.learner,
        "restarts": _restarts(model),
    }
    return TemplateLibrary.from_fit(model, dataset.sequences, sample_rate=dataset.sample_rate, info=info,
                                    **({"obs_names": tuple(names)} if names is not None else {}))


def _restarts(model):
    from balero.library import to_jsonable

    return to_jsonable(getattr(model, "restarts_", []))
