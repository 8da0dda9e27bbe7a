"""Recovery: the number of templates and the labels of data drawn from a few distinct random stable LGSSMs."""

import warnings

import numpy as np
import pytest
from learn_helpers import driven_clusters, lgssm_clusters
from sklearn.metrics import adjusted_rand_score

from balero.learn import LEARNERS, BayesianLGSSMMixture


@pytest.mark.parametrize(
    "n_clusters, seed, lengths",
    [(3, 0, None), (3, 1, [60, 45, 52, 38]), (4, 2, None), (4, 3, [60, 45, 52, 38]), (5, 4, None),
     (5, 5, [60, 45, 52, 38])],
)
def test_true_number_of_templates_and_labels_are_recovered(n_clusters, seed, lengths):
    rng = np.random.default_rng(100 + seed)
    seqs, labels = lgssm_clusters(rng, n_clusters=n_clusters, n_per=10, T=60, H=3, V=4, lengths=lengths)
    # balero's earlier default (LEARNERS["time"]): mu_mode="zero" selects the templates, restarts alternate k-means and random starts; the short
    # free-mu refinement does not change the selection
    model = BayesianLGSSMMixture(
        n_components=10, hidden_dim=4, n_init=4, max_iter=100, mu_refine_iter=10, random_state=seed,
        **LEARNERS["time"],
    )
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        model.fit(seqs)
    assert model.n_templates_ == n_clusters
    assert adjusted_rand_score(labels, model.predict(seqs)) >= 0.95
    # the recovered templates generate data on the scale of the training data
    X, _ = model.sample(2, component=0, random_state=seed)
    assert np.all(np.isfinite(X)) and X.std() < 10 * np.concatenate(seqs).std()


@pytest.mark.parametrize("mu_mode", ["zero", "bayes"])
def test_recovery_with_cluster_specific_mean_trajectories(mu_mode):
    """Each cluster has its own hidden drive mu_t, with either template-selection mode."""
    seqs, labels = driven_clusters(np.random.default_rng(202))
    model = BayesianLGSSMMixture(
        n_components=10, hidden_dim=4, n_init=4, max_iter=100, mu_mode=mu_mode, mu_refine_iter=10, random_state=2
    )
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        model.fit(seqs)
    assert model.n_templates_ == 3
    assert adjusted_rand_score(labels, model.predict(seqs)) >= 0.95
    # after the refinement every template has a free mean drive mu_t
    assert model.mu_refined_ and np.all(np.any(model.mu_ != 0.0, axis=(1, 2)))
