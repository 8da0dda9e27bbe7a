"""A saved template library loads back exactly, and a damaged one is refused with a clear message."""

import json
import sys

import numpy as np
import pytest

from balero.learn import BayesianLGSSMMixture
from balero.library import FORMAT_VERSION, TemplateLibrary


def _two_dynamics(rng, n_each=4, T=40):
    """Sequences from two clearly different 2-D linear systems (a slow rotation and a fast decay)."""
    seqs, labels = [], []
    for label, (A, noise) in enumerate([(np.array([[0.98, -0.15], [0.15, 0.98]]), 0.05),
                                         (np.array([[0.5, 0.0], [0.0, -0.6]]), 0.3)]):
        for _ in range(n_each):
            h = rng.normal(size=2)
            x = []
            for _ in range(T):
                h = A @ h + noise * rng.normal(size=2)
                x.append(np.concatenate([h, h[:1] - h[1:]]) + 0.01 * rng.normal(size=3))
            seqs.append(np.array(x))
            labels.append(label)
    return seqs, np.array(labels)


@pytest.fixture(scope="module")
def fitted():
    seqs, labels = _two_dynamics(np.random.default_rng(0))
    model = BayesianLGSSMMixture(n_components=4, hidden_dim=3, max_iter=30, random_state=0).fit(seqs)
    return TemplateLibrary.from_fit(model, seqs, sample_rate=100.0, obs_names=("a", "b", "c"),
                                    info={"data": "two dynamics"}), seqs


def test_members_partition_the_training_sequences(fitted):
    library, seqs = fitted
    members = sorted(n for m in library.members for n in m)
    assert members == list(range(len(seqs)))
    assert len(library.members) == library.n_templates


def test_save_load_round_trip_is_exact(fitted, tmp_path):
    library, seqs = fitted
    library.save(tmp_path / "lib")
    again = TemplateLibrary.load(tmp_path / "lib")
    assert again.sample_rate == 100.0 and again.obs_names == ("a", "b", "c")
    assert again.members == library.members and again.info["data"] == "two dynamics"
    np.testing.assert_array_equal(again.model.predict_proba(seqs), library.model.predict_proba(seqs))
    for k in range(library.n_templates):
        x1, _ = again.sample(2, component=k, random_state=np.random.default_rng(5))
        x2, _ = library.sample(2, component=k, random_state=np.random.default_rng(5))
        np.testing.assert_array_equal(x1, x2)


def test_saving_over_an_existing_library_replaces_it_whole(fitted, tmp_path):
    library, _ = fitted
    library.save(tmp_path / "lib")
    (tmp_path / "lib" / "stale.txt").write_text("from an older save")
    library.save(tmp_path / "lib")
    assert not (tmp_path / "lib" / "stale.txt").exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["lib"]  # no temp or backup directories left


def test_a_failed_save_leaves_the_old_library_intact(fitted, tmp_path, monkeypatch):
    library, seqs = fitted
    library.save(tmp_path / "lib")
    before = (tmp_path / "lib" / "library.json").read_text()

    def broken_save(path):
        raise OSError("disk full")

    monkeypatch.setattr(library.model, "save", broken_save)
    with pytest.raises(OSError, match="disk full"):
        library.save(tmp_path / "lib")
    assert (tmp_path / "lib" / "library.json").read_text() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["lib"]
    TemplateLibrary.load(tmp_path / "lib")


@pytest.mark.parametrize("damage, message", [
    (lambda d: (d / "library.json").write_text("{truncated"), "corrupt"),
    (lambda d: (d / "library.json").write_text(json.dumps({"format": "something-else"})), "not a balero library"),
    (lambda d: _rewrite(d, version=FORMAT_VERSION + 1), "format version"),
    (lambda d: _rewrite(d, drop="members"), "missing 'members'"),
    (lambda d: _rewrite(d, n_templates=99), "inconsistent"),
])
def test_damaged_libraries_are_refused_clearly(fitted, tmp_path, damage, message):
    library, _ = fitted
    library.save(tmp_path / "lib")
    damage(tmp_path / "lib")
    with pytest.raises(ValueError, match=message):
        TemplateLibrary.load(tmp_path / "lib")


def test_a_truncated_model_file_is_refused(fitted, tmp_path):
    library, _ = fitted
    library.save(tmp_path / "lib")
    model_file = tmp_path / "lib" / "model.npz"
    model_file.write_bytes(model_file.read_bytes()[:200])
    with pytest.raises(ValueError):
        TemplateLibrary.load(tmp_path / "lib")


def _rewrite(directory, drop=None, **changes):
    meta = json.loads((directory / "library.json").read_text())
    meta.update(changes)
    if drop:
        del meta[drop]
    (directory / "library.json").write_text(json.dumps(meta))


def test_template_reference_and_bad_index(fitted):
    library, _ = fitted
    assert library.template(0) == (library, 0)
    with pytest.raises(ValueError, match="does not exist"):
        library.template(library.n_templates)


def test_describe_lists_every_template(fitted):
    library, _ = fitted
    text = library.describe()
    assert f"{library.n_templates} templates" in text
    assert len([line for line in text.splitlines() if line.strip()[:1].isdigit()]) == library.n_templates


def test_library_module_does_not_import_drake():
    assert "balero.library" in sys.modules
    import subprocess

    code = "import sys, balero.library; assert 'pydrake' not in sys.modules, 'pydrake imported'"
    assert subprocess.run([sys.executable, "-c", code]).returncode == 0


def test_sampling_without_observation_noise_is_the_hidden_path_read_out_exactly(fitted, monkeypatch):
    library, _ = fitted
    model = library.model
    mean, _ = library.sample(1, component=0, noise=False)
    var_H, var_V, var_1 = model._noise_covariances(0)
    # With the hidden noise switched off, observation_noise=False leaves exactly the noise-free mean...
    monkeypatch.setattr(model, "_noise_covariances", lambda k: (0.0 * var_H, var_V, 0.0 * var_1))
    quiet, _ = library.sample(2, component=0, random_state=1, observation_noise=False)
    np.testing.assert_allclose(quiet, np.repeat(mean, 2, axis=0), rtol=0, atol=1e-12)
    # ...and the default (the paper's generation) still adds the observation noise.
    noisy, _ = library.sample(2, component=0, random_state=1)
    assert np.abs(noisy - mean).max() > 1e-3
    # observation_noise has no effect without noise.
    np.testing.assert_array_equal(library.sample(1, component=0, noise=False, observation_noise=True)[0], mean)


def test_a_saved_library_is_readable_by_others(fitted, tmp_path):
    """Atomic writes go through private temp files; the library that lands is shared like any other file."""
    lib, _ = fitted
    path = lib.save(tmp_path / "lib")
    for p in [path, *path.iterdir()]:
        assert p.stat().st_mode & 0o044 == 0o044, f"{p.name} is not readable by group and others"
