"""Templates as groups of components (balero.learn.templates, docs/math.md §16): the merge tree against brute
force, the cut, the estimator's n_templates, persistence and the rule's constants recomputed from the stated
procedure."""

from __future__ import annotations

import sys
import warnings
from pathlib import Path

import numpy as np
import pytest
from scipy.cluster.hierarchy import is_valid_linkage
from scipy.special import logsumexp

from balero.learn import BayesianLGSSMMixture
from balero.learn.templates import (
    DYNAMICS_THRESHOLD,
    MOVEMENT_THRESHOLD,
    MergeTree,
    automatic_n_templates,
    cut_at,
    dynamics_separation,
    group_loglik,
    identity_tree,
    merge_tree,
    movement_features,
    movement_summaries,
)

BENCHMARKS = Path(__file__).resolve().parents[2] / "benchmarks"


# ------------------------------------------------------------------------------------------------ the pieces


def test_group_loglik_is_the_mixture_of_its_components_by_weight():
    rng = np.random.default_rng(0)
    L, w = rng.normal(size=(5, 4)) * 30, rng.dirichlet(np.ones(4))
    comps = np.array([1, 3])
    brute = [np.log(sum(w[k] / w[comps].sum() * np.exp(L[n, k]) for k in comps)) for n in range(5)]
    np.testing.assert_allclose(group_loglik(L, np.log(w), comps), brute, rtol=1e-12)


def test_dynamics_separation_is_the_smaller_direction_and_skips_empty_groups():
    s1, s2 = np.array([1.0, 2.0, 0.0, 0.5]), np.array([0.0, 1.0, 1.0, 2.0])
    in1, in2 = np.array([True, True, False, False]), np.array([False, False, True, True])
    # group 1's members: (1 - 0 + 2 - 1) / 2 = 1; group 2's: (1 - 0 + 2 - 0.5) / 2 = 1.25
    assert dynamics_separation(s1, s2, in1, in2) == pytest.approx(1.0)
    assert dynamics_separation(s1, s2, in1, np.zeros(4, bool)) == pytest.approx(1.0)
    assert dynamics_separation(s1, s2, np.zeros(4, bool), np.zeros(4, bool)) == 0.0


def _toy(n_per=6, seed=0):
    """Four components: 0 and 1 are halves of one movement, 2 and 3 halves of another; every component's members
    are explained nearly as well by its twin as by itself, and far worse by the other movement's components."""
    rng = np.random.default_rng(seed)
    labels = np.repeat(np.arange(4), n_per)
    base = np.array([0.0, 0.0, 3.0, 3.0])
    shapes = base[labels][:, None] + 0.3 * rng.normal(size=(labels.size, 50)) + 0.05 * (labels % 2)[:, None]
    frames = np.full(labels.size, 100)
    L = np.empty((labels.size, 4))
    for n, k in enumerate(labels):
        for j in range(4):
            gap = 0.0 if j == k else (0.02 if j // 2 == k // 2 else 2.0)  # nats per frame and dimension
            L[n, j] = -(1.0 + gap) * 100 * 2 + rng.normal() * 0.1
    return L, frames, 2, np.full(4, 0.25), labels, shapes


def test_the_tree_joins_the_twins_first_and_is_a_valid_scipy_linkage():
    L, frames, V, w, labels, shapes = _toy()
    tree = merge_tree(L, frames, V, w, labels, shapes)
    assert is_valid_linkage(tree.linkage)
    assert {frozenset(map(int, tree.linkage[i, :2])) for i in range(2)} == {frozenset({0, 1}), frozenset({2, 3})}
    np.testing.assert_array_equal(cut_at(tree, 2), [0, 0, 1, 1])
    np.testing.assert_array_equal(cut_at(tree, 4), [0, 1, 2, 3])
    np.testing.assert_array_equal(cut_at(tree, 1), [0, 0, 0, 0])
    assert np.all(np.diff(tree.linkage[:, 2]) >= 0)  # heights: the running maximum
    assert automatic_n_templates(tree) == 2
    assert automatic_n_templates(tree, bounds=(3, 4)) == 3
    assert automatic_n_templates(tree, bounds=(1, 1)) == 1
    # the first merge's separations, by hand: dynamics 0.02 nats/frame/dim, movement in standard errors
    first = tree.linkage[0, :2].astype(int)
    means, ss = movement_summaries(shapes, labels, 4)
    a, b = first
    # the spread of every member around its own component's mean, pooled over the four components (6 members each)
    spread = np.sqrt(ss.sum() / ((labels.size - 4) * shapes.shape[1]))
    mov = np.sqrt(np.mean((means[a] - means[b]) ** 2)) / (spread * np.sqrt(2 / 6))
    assert tree.movement[0] == pytest.approx(mov, rel=1e-12)
    # the earlier scale: the spread of the two groups' own members
    pair = merge_tree(L, frames, V, w, labels, shapes, movement_scale="pair")
    c, d = pair.linkage[0, :2].astype(int)
    spread_cd = np.sqrt((ss[c] + ss[d]) / ((2 * 6 - 2) * shapes.shape[1]))
    mov_cd = np.sqrt(np.mean((means[c] - means[d]) ** 2)) / (spread_cd * np.sqrt(2 / 6))
    assert pair.movement[0] == pytest.approx(mov_cd, rel=1e-12)
    assert tree.dynamics[0] == pytest.approx(0.02, abs=0.002)
    assert tree.separations[0] == pytest.approx(max(tree.dynamics[0] / DYNAMICS_THRESHOLD,
                                                    mov / MOVEMENT_THRESHOLD))


def test_components_of_one_recording_each_are_judged_by_their_movements_alone():
    # sixteen recordings of one movement, each its own component that explains it far better than any other
    # (a memorising fit): the dynamics are no evidence, the movements say one template
    rng = np.random.default_rng(1)
    N = 16
    labels = np.arange(N)
    L = np.where(np.eye(N, dtype=bool), 0.0, -30.0 * 200 * 3) + rng.normal(size=(N, N))
    shapes = rng.normal(size=(N, 60))
    tree = merge_tree(L, np.full(N, 200), 3, np.full(N, 1 / N), labels, shapes, movement_threshold=2.0)
    assert np.all(tree.dynamics == 0.0)
    # iid movements: every merge's mean difference is about one standard error
    assert np.all(tree.movement < 2.0) and automatic_n_templates(tree) == 1


def test_cut_at_refuses_a_number_outside_the_components():
    tree = identity_tree(3)
    with pytest.raises(ValueError, match="1..3"):
        cut_at(tree, 4)
    assert automatic_n_templates(tree) == 3
    np.testing.assert_array_equal(MergeTree.from_array(tree.as_array()).linkage, tree.linkage)


# ------------------------------------------------------------------------------------------------ the estimator


def _two_shapes(n=10, T=100, seed=0):
    rng = np.random.default_rng(seed)
    t = np.linspace(0, 1, T)
    out = []
    for kind in (0, 1):
        for a in np.linspace(0.7, 1.4, n):
            x = (np.stack([a * np.sin(2 * np.pi * t), a * (1 - np.cos(2 * np.pi * t))], 1) if kind == 0 else
                 np.stack([a * 3 * t ** 2, -a * np.sin(3 * np.pi * t)], 1))
            out.append(x + rng.normal(0, 0.02, x.shape))
    return out, np.repeat([0, 1], n)


@pytest.fixture(scope="module")
def fitted():
    # q(z) free from the first round: the bound itself joins each shape's amplitudes (see the xfail test below)
    seqs, labels = _two_shapes()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        model = BayesianLGSSMMixture(n_components=4, hidden_dim=3, max_iter=40, random_state=0,
                                     hold_assignments=0).fit(seqs)
    return model, seqs, labels


@pytest.mark.xfail(strict=True, reason="a known limit of the movement view (docs/bound-analysis.md §13): held "
                   "assignments keep a shape's low and high amplitudes (0.7-1.4, noise 0.02) in two components, "
                   "whose mean movements are over 4 standard errors apart (the threshold: 3.17), and the rule keeps them "
                   "apart")
def test_two_shapes_with_a_wide_amplitude_range_give_two_templates_from_held_assignments():
    seqs, labels = _two_shapes()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        model = BayesianLGSSMMixture(n_components=4, hidden_dim=3, max_iter=40, random_state=0).fit(seqs)
    assert model.n_templates_ == 2


def test_two_distinct_shapes_give_two_templates(fitted):
    model, seqs, labels = fitted
    assert model.n_templates_ == 2
    pred = model.predict(seqs)
    assert len(set(pred[labels == 0])) == 1 and len(set(pred[labels == 1])) == 1 and pred[0] != pred[-1]


def test_template_posterior_sums_its_components(fitted):
    model, seqs, _ = fitted
    P = model.predict_proba_components(seqs)
    T = model.predict_proba(seqs)
    np.testing.assert_allclose(T.sum(axis=1), 1.0)
    for t in range(model.n_templates_):
        np.testing.assert_allclose(T[:, t], P[:, model.template_of_ == t].sum(axis=1))
    np.testing.assert_allclose(model.template_weights_.sum(), 1.0)


def test_n_templates_is_honoured_exactly_or_refused(fitted):
    model, seqs, labels = fitted
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        one = BayesianLGSSMMixture(n_components=4, hidden_dim=3, max_iter=40, random_state=0, n_templates=1,
                                   hold_assignments=0).fit(seqs)
        with pytest.raises(ValueError, match="more than the"):
            BayesianLGSSMMixture(n_components=4, hidden_dim=3, max_iter=40, random_state=0, hold_assignments=0,
                                 n_templates=model.n_components_ + 1).fit(seqs)
    assert one.n_templates_ == 1 and set(one.predict(seqs)) == {0}
    np.testing.assert_allclose(one.predict_proba(seqs), 1.0)
    for bad in (0, -1, 1.5, "2", (3, 2), (0, 2), True):
        with pytest.raises(ValueError, match="n_templates"):
            BayesianLGSSMMixture(n_templates=bad).fit(seqs)
    with pytest.raises(ValueError, match="template_rule"):
        BayesianLGSSMMixture(template_rule="bound").fit(seqs)


def test_a_template_samples_its_own_components(fitted):
    model, _, _ = fitted
    import copy

    merged = copy.deepcopy(model).recut(1)
    X, y = merged.sample(6, template=0, random_state=0, noise=False)
    assert X.shape == (6, merged.template_n_timesteps_[0], 2) and set(y) == {0}
    # noise-free: every movement is one of the components' noise-free means
    means = [model.sample(1, component=k, n_timesteps=X.shape[1], noise=False)[0][0]
             for k in range(model.n_components_)]
    for x in X:
        assert min(np.abs(x - m).max() for m in means) < 1e-9
    with pytest.raises(ValueError, match="not both"):
        model.sample(1, component=0, template=0)
    with pytest.raises(ValueError, match="template must be"):
        model.sample(1, template=model.n_templates_)


def test_recut_changes_the_templates_only_and_survives_save_and_load(fitted, tmp_path):
    import copy

    model, seqs, _ = fitted
    m = copy.deepcopy(model)
    L_before = m.predict_proba_components(seqs)
    m.recut(1)
    assert m.n_templates_ == 1
    np.testing.assert_allclose(m.predict_proba_components(seqs), L_before)  # the components are untouched
    m.recut(None)
    assert m.n_templates_ == model.n_templates_
    with pytest.raises(ValueError, match="n_templates must be"):
        m.recut(m.n_components_ + 1)
    model.save(tmp_path / "m.npz")
    loaded = BayesianLGSSMMixture.load(tmp_path / "m.npz")
    np.testing.assert_array_equal(loaded.template_of_, model.template_of_)
    np.testing.assert_array_equal(loaded.template_tree_.as_array(), model.template_tree_.as_array())
    for K in range(1, model.n_components_ + 1):
        a, b = copy.deepcopy(model).recut(K), copy.deepcopy(loaded).recut(K)
        np.testing.assert_array_equal(a.template_of_, b.template_of_)
        np.testing.assert_allclose(a.predict_proba(seqs), b.predict_proba(seqs))


def test_the_bounds_own_templates_stay_selectable(fitted):
    _, seqs, _ = fitted
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        m = BayesianLGSSMMixture(n_components=4, hidden_dim=3, max_iter=40, random_state=0,
                                 template_rule="components").fit(seqs)
    assert m.n_templates_ == m.n_components_
    np.testing.assert_array_equal(m.template_of_, np.arange(m.n_components_))
    np.testing.assert_array_equal(m.predict(seqs), m.predict_components(seqs))


def test_movement_features_resample_from_first_to_last_frame():
    seq = np.column_stack([np.linspace(0, 1, 7), np.linspace(2, 3, 7)])
    F = movement_features([seq], frames=5)
    np.testing.assert_allclose(F.reshape(5, 2), np.column_stack([np.linspace(0, 1, 5), np.linspace(2, 3, 5)]))


# ------------------------------------------------------------------------------------------------ the constants


def _template_rule():
    sys.path.insert(0, str(BENCHMARKS))
    import template_rule

    return template_rule


def test_the_rules_constants_come_from_leave_one_data_set_out_on_the_committed_measurements():
    rule = _template_rule()
    table = rule.ari_table(rule.load_measurements())
    _, (dynamics, movement, _) = rule.leave_one_out(table)
    assert (dynamics, movement) == (DYNAMICS_THRESHOLD, MOVEMENT_THRESHOLD)


def test_on_the_demonstrations_split_styles_are_joined_and_styles_kept_apart():
    """The shipped demonstrations' components, as measured (held assignments): every component holds one style, the
    bound splits styles over several, and under the shipped constants the components of two or more recordings of
    a style become one template, no two styles share one, and the cut has nine templates (ARI >= 0.95: a single
    recording fitted alone may join a neighbour)."""
    from sklearn.metrics import adjusted_rand_score

    rule = _template_rule()
    m = rule.load_measurements()["demos"]
    truth, members = m["truth"], m["labels"]
    K = int(m["n_components"])
    counts = np.array([np.bincount(truth[members == k], minlength=truth.max() + 1) for k in range(K)])
    assert np.all((counts > 0).sum(axis=1) == 1)  # pure components
    majority, size = counts.argmax(axis=1), counts.sum(axis=1)
    assert len(set(majority)) < K  # the bound split at least one style
    template = rule.automatic_labels(m, DYNAMICS_THRESHOLD, MOVEMENT_THRESHOLD)
    of_component = np.array([template[members == k][0] for k in range(K)])
    fitted = size >= 2
    for style in set(majority[fitted]):  # each style's components of two or more recordings: one template
        assert len(set(of_component[fitted & (majority == style)])) == 1
    assert len(set(of_component[fitted])) == len(set(majority[fitted]))  # and no two styles share one
    assert len(set(template)) == 9 and adjusted_rand_score(truth, template) >= 0.95


def test_the_pooled_movement_scale_cuts_the_split_demonstrations_into_their_styles_when_told_nine():
    """On the seeded two thirds of the demonstrations (about nine recordings per style over two or three components)
    a pair of small groups estimates its own spread from a few degrees of freedom; the spread pooled over every
    component (the default) orders the merges so that the tree cut at the nine styles finds them (docs/bound-analysis.md
    §14), where the pair's own spread joined three pairs of different styles first."""
    from sklearn.metrics import adjusted_rand_score

    from balero.learn.templates import merge_tree_from_summaries

    m = _template_rule().load_measurements()["demos-two-thirds"]
    args = (m["L"], m["frames"], int(m["obs_dim"]), m["weights"], m["labels"], m["means"], m["sums_of_squares"])
    told = {scale: adjusted_rand_score(m["truth"], cut_at(merge_tree_from_summaries(*args, movement_scale=scale),
                                                          9)[m["labels"]])
            for scale in ("pooled", "pair")}
    assert told["pooled"] >= 0.94 and told["pair"] < 0.8


def test_an_unknown_movement_scale_is_named():
    L, frames, V, w, labels, shapes = _toy()
    with pytest.raises(ValueError, match="movement_scale"):
        merge_tree(L, frames, V, w, labels, shapes, movement_scale="sd")


def test_each_styles_template_is_the_one_holding_most_of_its_recordings():
    """The held-out recognition benchmarks' second reading: a template that joins two styles is both styles'."""
    rule = _template_rule()
    labels = np.array([0, 0, 0, 1, 1, 2, 2, 2])
    assigned = np.array([4, 4, 1, 4, 4, 0, 3, 3])  # styles 0 and 1 joined in template 4
    np.testing.assert_array_equal(rule.style_templates(assigned, labels), [4, 4, 3])
    no_style_1 = np.array([0, 0, 0, 2, 2, 2, 2, 2])  # a style without recordings has none (-1)
    np.testing.assert_array_equal(rule.style_templates(np.array([4, 4, 1, 4, 4, 4, 3, 3]), no_style_1), [4, -1, 4])
