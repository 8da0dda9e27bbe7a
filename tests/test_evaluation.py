"""Scoring functions of the study against hand-computed cases and brute force."""

import itertools

import numpy as np
import pytest

from balero.evaluation import clustering_agreement, dtw_distance_matrix, recognition_rate, resemblance, spread


def _rand_index_brute_force(a, b):
    pairs = list(itertools.combinations(range(len(a)), 2))
    agree = sum((a[i] == a[j]) == (b[i] == b[j]) for i, j in pairs)
    return agree / len(pairs)


def test_identical_partitions_up_to_relabelling_score_one():
    truth = np.array([0, 0, 1, 1, 2, 2, 2])
    pred = np.array([2, 2, 0, 0, 1, 1, 1])
    a = clustering_agreement(truth, pred)
    assert a.ari == pytest.approx(1.0)
    assert a.nmi == pytest.approx(1.0)
    assert a.purity == 1.0
    assert a.n_templates == 3 and a.n_styles == 3
    np.testing.assert_array_equal(a.style_of_template, [1, 2, 0])


def test_confusion_counts_and_purity_of_a_split_cluster():
    truth = np.array([0, 0, 0, 0, 1, 1])
    pred = np.array([0, 0, 1, 1, 2, 2])
    a = clustering_agreement(truth, pred)
    np.testing.assert_array_equal(a.confusion, [[2, 2, 0], [0, 0, 2]])
    assert a.purity == 1.0  # a split keeps purity; ARI sees it
    assert a.ari < 1.0
    # every template holds one style (homogeneity 1); style 0 is two templates: completeness, by hand, is
    # 1 - H(template | style) / H(template) with H(template | style) = (4/6) log 2
    assert a.homogeneity == pytest.approx(1.0)
    H_template = -sum(p * np.log(p) for p in (2 / 6, 2 / 6, 2 / 6))
    assert a.completeness == pytest.approx(1.0 - (4 / 6) * np.log(2) / H_template)
    # The unadjusted Rand index by enumeration of pairs bounds ARI from above here.
    assert _rand_index_brute_force(truth, pred) > a.ari


def test_table_lists_every_style():
    a = clustering_agreement([0, 1, 1], [0, 1, 1])
    table = a.table(["sideways", "drop"])
    assert "sideways" in table and "drop" in table and table.count("\n") == 3


def test_agreement_rejects_mismatched_lengths():
    with pytest.raises(ValueError, match="equally long"):
        clustering_agreement([0, 1], [0])


def test_dtw_of_a_sequence_with_itself_is_zero_and_with_a_shift_small():
    t = np.linspace(0, 2 * np.pi, 200)
    x = np.stack([np.sin(t), np.cos(t)], axis=1)
    shifted = np.stack([np.sin(t - 0.2), np.cos(t - 0.2)], axis=1)
    other = np.stack([np.sin(3 * t), -np.cos(2 * t)], axis=1)
    d = dtw_distance_matrix([x], [x, shifted, other], scale=np.ones(2), stride=5)
    assert d[0, 0] == pytest.approx(0.0, abs=1e-12)
    assert d[0, 1] < d[0, 2]


def test_dtw_matches_brute_force_recursion_without_band():
    rng = np.random.default_rng(0)
    a, b = rng.normal(size=(7, 3)), rng.normal(size=(9, 3))
    # Textbook DTW with squared Euclidean local cost, sqrt at the end (dtaidistance's convention).
    cost = ((a[:, None, :] - b[None, :, :]) ** 2).sum(-1)
    acc = np.full((8, 10), np.inf)
    acc[0, 0] = 0
    for i in range(1, 8):
        for j in range(1, 10):
            acc[i, j] = cost[i - 1, j - 1] + min(acc[i - 1, j], acc[i, j - 1], acc[i - 1, j - 1])
    d = dtw_distance_matrix([a], [b], scale=np.ones(3), stride=1, window=1.0)
    assert d[0, 0] == pytest.approx(np.sqrt(acc[7, 9]))


def test_resemblance_finds_own_members_nearest():
    t = np.linspace(0, 1, 100)[:, None]
    demos = [np.hstack([t + 0.01 * i, -t]) for i in range(3)] + [np.hstack([t ** 3, t]) for i in range(3)]
    templates = np.array([0, 0, 0, 1, 1, 1])
    generated = [np.hstack([t + 0.005, -t]), np.hstack([t - 0.005, -t])]
    r = resemblance(generated, demos, templates, 0, scale=np.ones(2), stride=2)
    assert r.nearest_is_own == 1.0
    assert np.all(r.to_own < r.to_other)
    with pytest.raises(ValueError, match="no member"):
        resemblance(generated, demos, templates, 5, scale=np.ones(2))


def test_recognition_rate_counts_matching_predictions():
    class Stub:
        def predict(self, X):
            return np.array([0, 1, 1, 1])

    assert recognition_rate(Stub(), np.zeros((4, 3, 2)), 1) == 0.75


def test_spread_against_brute_force():
    rng = np.random.default_rng(0)
    mean = rng.normal(size=(30, 14))
    generated = [mean + 0.3 * rng.normal(size=(30, 14)) for _ in range(4)]
    members = [mean[:25] + 0.1 * rng.normal(size=(25, 14)) for _ in range(3)] + [mean + 0.1 * rng.normal(size=(30, 14))]
    out = spread(generated, mean, members)
    L = 25
    g = np.array([x[:L, :7] - mean[:L, :7] for x in generated])
    avg = np.mean([m[:L, :7] for m in members], axis=0)
    m = np.array([x[:L, :7] - avg for x in members])
    assert out.samples == pytest.approx(np.sqrt((g ** 2).mean()))
    assert out.members == pytest.approx(np.sqrt((m ** 2).mean()))
    assert out.mean_to_member_average == pytest.approx(np.sqrt(((mean[:L, :7] - avg) ** 2).mean()))
    assert 2.0 < out.samples / out.members < 4.5
    with pytest.raises(ValueError, match="at least one member"):
        spread(generated, mean, [])
