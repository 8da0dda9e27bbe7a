"""Merge moves (``merge_moves``): a kept merge raises F; without a kept merge the fit is the plain fit."""

import warnings

import numpy as np
import pytest

from learn_helpers import lgssm_clusters

from balero.learn import LEARNERS, BayesianLGSSMMixture
from balero.learn.merges import merge_candidates


@pytest.fixture(scope="module")
def small_data():
    return lgssm_clusters(np.random.default_rng(7), n_clusters=2, n_per=5, T=25, H=2, V=3, lengths=[25, 18, 25, 21, 12])


@pytest.fixture(scope="module")
def one_style():
    """One presenter style (C2, 18 trials), shortened: VB from 5 components keeps it split."""
    from balero.demos import dataset

    data = dataset.load_default()
    return [data.sequences[i][:400:4] for i in np.flatnonzero(data.labels == 1)]


def _fit(seqs, **kw):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return BayesianLGSSMMixture(n_components=5, hidden_dim=10, max_iter=60, mu_refine_iter=0, random_state=0,
                                    **{**LEARNERS["time"], **kw}).fit(seqs)


def test_kept_merges_raise_the_bound_and_join_a_split_style(one_style):
    plain = _fit(one_style)
    merged = _fit(one_style, merge_moves=3)
    assert plain.merges_ == [] and plain.n_templates_ >= 4  # the split that VB alone keeps
    assert merged.merges_ and merged.n_templates_ < plain.n_templates_
    assert merged.selection_bound_ > plain.selection_bound_
    for m in merged.merges_:
        # judged against the unmerged fit given the same rounds, not against a less converged one
        assert m["bound_after"] > m["bound_unmerged"] > m["bound_before"]
    last = merged.merges_[-1]
    assert merged.lower_bounds_[last["iteration"]] == pytest.approx(last["bound_after"], rel=1e-12)
    b = np.asarray(merged.lower_bounds_)
    assert np.all(np.diff(b) >= -1e-9 * np.abs(b[1:]))  # F rises at a kept merge too
    assert merged.restarts_[0]["merges"] == len(merged.merges_) <= merged.restarts_[0]["merge_trials"]


def test_without_a_kept_merge_the_fit_is_the_plain_fit(small_data):
    seqs, _ = small_data
    # the full likelihood, under which no merge of this data raises the bound (at likelihood_power=0.2 one does)
    kw = dict(n_components=3, hidden_dim=3, max_iter=30, random_state=0, **LEARNERS["time"])
    plain = BayesianLGSSMMixture(**kw).fit(seqs)
    tried = BayesianLGSSMMixture(**kw, merge_moves=2).fit(seqs)
    assert tried.merges_ == [] and tried.lower_bounds_ == plain.lower_bounds_
    np.testing.assert_array_equal(tried.predict_proba(seqs), plain.predict_proba(seqs))


def test_candidates_put_the_split_pair_first():
    # components 0 and 2 explain each other's members almost as well as their own; 1 is far from both
    r = np.array([[1, 0, 0], [1, 0, 0], [0, 1, 0], [0, 1, 0], [0, 0, 1], [0, 0, 1]], float)
    L = np.array([[0, -50, -1], [0, -50, -2], [-40, 0, -45], [-40, 0, -45], [-3, -60, 0], [-2, -60, 0]], float)
    pairs = merge_candidates(L, r, 3)
    assert {pairs[0][0], pairs[0][1]} == {0, 2}
    assert len({frozenset(p) for p in pairs}) == 3  # each unordered pair once


def test_merge_settings_are_validated(small_data):
    seqs, _ = small_data
    with pytest.raises(ValueError, match="merge_moves"):
        BayesianLGSSMMixture(n_components=2, hidden_dim=2, merge_moves=-1).fit(seqs)
    with pytest.raises(ValueError, match="merge_iter"):
        BayesianLGSSMMixture(n_components=2, hidden_dim=2, merge_iter=0).fit(seqs)
