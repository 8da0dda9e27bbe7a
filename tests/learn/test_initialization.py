"""The named starts of a fit (balero.learn.initialization)."""

import numpy as np
from sklearn.cluster import KMeans

from balero.learn import BayesianLGSSMMixture
from balero.learn.data import fit_standardisation, pack_sequences
from balero.learn.initialization import initial_responsibilities, sequence_features


def three_groups(rng, n=6, T=30):
    t = np.linspace(0, 1, T)[:, None]
    shapes = [np.c_[np.sin(2 * np.pi * t), t], np.c_[t ** 2, -t], np.c_[np.cos(3 * t), 0.5 + 0 * t]]
    return [s + 0.05 * rng.standard_normal(s.shape) for s in shapes for _ in range(n)]


def test_kmeans10_is_scikit_learns_best_of_ten_seeded_from_the_generator():
    seqs = three_groups(np.random.default_rng(0))
    data, _ = pack_sequences(seqs, fit_standardisation(seqs))
    r = initial_responsibilities(data, 3, "kmeans10", np.random.default_rng(7))
    seed = int(np.random.default_rng(7).integers(2**31 - 1))  # the generator's first draw seeds scikit-learn
    expected = KMeans(3, n_init=10, random_state=seed).fit(sequence_features(data)).labels_
    assert np.array_equal(np.argmax(r, axis=1), expected)
    np.testing.assert_allclose(r.sum(axis=1), 1.0)
    assert np.isclose(r.max(), 0.9 + 0.1 / 3)  # softened as the one-start k-means is


def test_kmeans10_starts_a_fit_and_the_groups_come_apart():
    seqs = three_groups(np.random.default_rng(1))
    model = BayesianLGSSMMixture(n_components=3, hidden_dim=2, max_iter=15, init_params="kmeans10",
                                 random_state=0).fit(seqs)
    labels = model.predict_components(seqs)
    assert all(np.unique(labels[i * 6:(i + 1) * 6]).size == 1 for i in range(3))
    assert np.unique(labels).size == 3  # and each group a component of its own
