"""save / load: exact round trip, atomic write, refusal of corrupt, truncated and wrong-version files."""

import json
import os
import zipfile

import numpy as np
import pytest
from learn_helpers import lgssm_clusters

from balero.learn import BayesianLGSSMMixture, persistence


@pytest.fixture(scope="module")
def model_and_data():
    seqs, _ = lgssm_clusters(np.random.default_rng(3), n_clusters=2, n_per=4, T=20, H=2, V=3)
    model = BayesianLGSSMMixture(n_components=3, hidden_dim=2, max_iter=15, random_state=4).fit(seqs)
    return model, seqs


def _edit_metadata(path, edit):
    """Rewrites a saved model's metadata with ``edit(meta)`` (in place), leaving its arrays as they are."""
    with np.load(path) as npz:
        arrays = {k: npz[k] for k in npz.files}
    meta = json.loads(arrays["__metadata__"].tobytes())
    edit(meta)
    arrays["__metadata__"] = np.frombuffer(json.dumps(meta).encode(), dtype=np.uint8)
    with open(path, "wb") as fh:
        np.savez(fh, **arrays)


def test_round_trip_reproduces_predictions_and_samples(tmp_path, model_and_data):
    model, seqs = model_and_data
    path = tmp_path / "model.npz"
    model.save(path)
    assert sorted(os.listdir(tmp_path)) == ["model.npz"]  # no temporary file left behind
    loaded = BayesianLGSSMMixture.load(path)
    np.testing.assert_array_equal(loaded.predict_proba(seqs), model.predict_proba(seqs))
    np.testing.assert_array_equal(loaded.score_samples(seqs), model.score_samples(seqs))
    for kw in (dict(component=0), dict(component=None, n_timesteps=9), dict(component=0, noise=False)):
        a = model.sample(3, random_state=5, **kw)
        b = loaded.sample(3, random_state=5, **kw)
        np.testing.assert_array_equal(a[0], b[0])
        np.testing.assert_array_equal(a[1], b[1])
    assert loaded.n_templates_ == model.n_templates_
    assert loaded.lower_bounds_ == model.lower_bounds_
    assert loaded.restarts_ == model.restarts_
    assert loaded.bound_terms_ == model.bound_terms_ and loaded.bound_terms_["total"] == model.lower_bound_
    assert loaded.get_params()["hidden_dim"] == 2


def test_a_model_started_from_labels_round_trips(tmp_path, model_and_data):
    _, seqs = model_and_data
    labels = np.array([0, 0, 1, 1, 0, 1, 1, 0])
    model = BayesianLGSSMMixture(n_components=2, hidden_dim=2, max_iter=5, init_params=labels).fit(seqs)
    model.save(tmp_path / "m.npz")
    loaded = BayesianLGSSMMixture.load(tmp_path / "m.npz")
    assert list(loaded.get_params()["init_params"]) == labels.tolist()
    np.testing.assert_array_equal(loaded.predict_proba(seqs), model.predict_proba(seqs))
    refit = BayesianLGSSMMixture(**loaded.get_params()).fit(seqs)  # the loaded settings fit the same again
    assert refit.lower_bounds_ == model.lower_bounds_


def test_unfitted_model_cannot_be_saved(tmp_path):
    with pytest.raises(ValueError, match="not fitted"):
        BayesianLGSSMMixture().save(tmp_path / "x.npz")


def test_truncated_file_is_refused(tmp_path, model_and_data):
    model, _ = model_and_data
    path = tmp_path / "m.npz"
    model.save(path)
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    with pytest.raises(ValueError, match="corrupt or truncated"):
        BayesianLGSSMMixture.load(path)


def test_corrupted_array_is_refused(tmp_path, model_and_data):
    model, _ = model_and_data
    path = tmp_path / "m.npz"
    model.save(path)
    # rewrite one array with different values but keep the metadata: the checksum catches it
    with np.load(path) as npz:
        arrays = {k: npz[k] for k in npz.files}
    arrays["post.A"] = arrays["post.A"] + 1.0
    with open(path, "wb") as fh:
        np.savez(fh, **arrays)
    with pytest.raises(ValueError, match="checksum"):
        BayesianLGSSMMixture.load(path)
    # flip bytes in the middle of the zip: the zip CRC or the checksum catches it
    model.save(path)
    raw = bytearray(path.read_bytes())
    mid = len(raw) // 2
    raw[mid : mid + 8] = bytes(255 - b for b in raw[mid : mid + 8])
    path.write_bytes(bytes(raw))
    with pytest.raises(ValueError):
        BayesianLGSSMMixture.load(path)


def test_wrong_version_and_foreign_files_are_refused(tmp_path, model_and_data):
    model, _ = model_and_data
    path = tmp_path / "m.npz"
    model.save(path)
    _edit_metadata(path, lambda meta: meta.update(version=persistence.FORMAT_VERSION + 1))
    with pytest.raises(ValueError, match="format version"):
        BayesianLGSSMMixture.load(path)
    other = tmp_path / "other.npz"
    np.savez(other, x=np.zeros(3))
    with pytest.raises(ValueError, match="not a balero model file"):
        BayesianLGSSMMixture.load(other)
    text = tmp_path / "text.npz"
    text.write_text("hello")
    with pytest.raises(ValueError, match="corrupt or truncated"):
        BayesianLGSSMMixture.load(text)
    with pytest.raises(FileNotFoundError):
        BayesianLGSSMMixture.load(tmp_path / "missing.npz")
    assert zipfile.is_zipfile(path)


def test_a_file_written_before_bound_terms_existed_still_loads(tmp_path, model_and_data):
    model, seqs = model_and_data
    path = tmp_path / "m.npz"
    model.save(path)
    _edit_metadata(path, lambda meta: meta["fitted"].pop("bound_terms_"))
    loaded = BayesianLGSSMMixture.load(path)
    assert loaded.bound_terms_ is None
    np.testing.assert_array_equal(loaded.predict_proba(seqs), model.predict_proba(seqs))


def test_a_phase_model_round_trips_with_its_duration_laws(tmp_path, model_and_data):
    from balero.learn import LEARNERS

    _, seqs = model_and_data
    seqs = [s[: 12 + 2 * i] for i, s in enumerate(seqs)]  # durations that differ
    model = BayesianLGSSMMixture(n_components=2, hidden_dim=2, max_iter=5, random_state=0, phase_frames=10,
                                 **{**LEARNERS["phase"], "evidence_frames": 8.0},
                                 velocity_columns=range(1)).fit(seqs)  # any sequence of indices
    model.save(tmp_path / "m.npz")
    loaded = BayesianLGSSMMixture.load(tmp_path / "m.npz")
    np.testing.assert_array_equal(loaded.duration_law_.as_array(), model.duration_law_.as_array())
    np.testing.assert_array_equal(loaded.predict_proba(seqs), model.predict_proba(seqs))
    np.testing.assert_array_equal(loaded.sample(2, component=0, random_state=1)[0],
                                  model.sample(2, component=0, random_state=1)[0])
    np.testing.assert_array_equal(loaded.sample_durations(4, 0, random_state=2),
                                  model.sample_durations(4, 0, random_state=2))
    assert loaded.velocity_columns == [0]


def test_a_version_1_file_loads_as_the_time_indexed_model_it_was(tmp_path, model_and_data):
    """Version 1 predates time_base and evidence_frames: its params lack them, and it has no duration laws."""
    model, seqs = model_and_data
    path = tmp_path / "v1.npz"
    model.save(path)
    with np.load(path) as npz:
        arrays = {k: npz[k] for k in npz.files if k != "duration_law_"}
    meta = json.loads(arrays["__metadata__"].tobytes())
    meta["version"] = 1
    for name in ("time_base", "phase_frames", "evidence_frames"):
        del meta["params"][name]
    del meta["arrays"]["duration_law_"]
    # nor templates as groups: every component was a template
    meta["fitted"]["n_templates_"] = meta["fitted"].pop("n_components_")
    for name in ("template_of_", "template_tree_"):
        del meta["arrays"][name], arrays[name]
    arrays["__metadata__"] = np.frombuffer(json.dumps(meta).encode(), dtype=np.uint8)
    with open(path, "wb") as fh:
        np.savez(fh, **arrays)
    loaded = BayesianLGSSMMixture.load(path)
    assert loaded.time_base == "time" and loaded.evidence_frames is None and loaded.duration_law_ is None
    np.testing.assert_array_equal(loaded.predict_proba(seqs), model.predict_proba_components(seqs))


def test_a_version_2_file_loads_without_velocity_columns(tmp_path, model_and_data):
    """Version 2 predates velocity_columns and likelihood_power: it loads as fitted, with none and the full
    likelihood."""
    _, seqs = model_and_data
    model = BayesianLGSSMMixture(n_components=3, hidden_dim=2, max_iter=5, random_state=4, likelihood_power=1.0,
                                 template_rule="components").fit(seqs)  # as a version-2 model was fitted
    path = tmp_path / "v2.npz"
    model.save(path)
    _edit_metadata(path, lambda meta: (meta.update(version=2), meta["params"].pop("velocity_columns"),
                                       meta["params"].pop("likelihood_power")))
    loaded = BayesianLGSSMMixture.load(path)
    assert loaded.velocity_columns is None and loaded.likelihood_power == 1.0
    np.testing.assert_array_equal(loaded.predict_proba(seqs), model.predict_proba(seqs))


def _as_version_3(meta):
    """A version-4 file's metadata as version 3 wrote it: no templates, ``n_templates_`` counting components."""
    meta.update(version=3)
    for name in ("n_templates", "template_rule"):
        meta["params"].pop(name)
    meta["fitted"]["n_templates_"] = meta["fitted"].pop("n_components_")
    for name in ("template_of_", "template_tree_"):
        meta["arrays"].pop(name)


def test_a_version_3_file_loads_with_every_component_a_template(tmp_path, model_and_data):
    _, seqs = model_and_data
    model = BayesianLGSSMMixture(n_components=3, hidden_dim=2, max_iter=5, random_state=4,
                                 template_rule="components").fit(seqs)  # as a version-3 model was fitted
    path = tmp_path / "v3.npz"
    model.save(path)
    _edit_metadata(path, _as_version_3)
    loaded = BayesianLGSSMMixture.load(path)
    assert loaded.template_rule == "components" and loaded.n_templates is None
    assert loaded.n_components_ == loaded.n_templates_ == model.n_components_
    np.testing.assert_array_equal(loaded.template_of_, np.arange(model.n_components_))
    np.testing.assert_array_equal(loaded.predict_proba(seqs), model.predict_proba(seqs))
    with pytest.raises(ValueError, match="no merge tree"):
        loaded.recut(1)


def test_a_template_map_that_is_not_the_trees_cut_is_refused(tmp_path, model_and_data):
    model, _ = model_and_data
    path = tmp_path / "m.npz"
    model.save(path)

    def another_map(arrays):  # every component moved to the next template: a valid array, not the tree's cut
        of = arrays["template_of_"]
        arrays["template_of_"] = (of + 1) % max(int(of.max()) + 1, 2)

    _rewrite(path, another_map)
    with pytest.raises(ValueError, match="template_of_"):
        BayesianLGSSMMixture.load(path)


def _rewrite(path, edit):
    """Rewrites a saved model with ``edit(arrays)`` applied and every checksum recomputed (a deliberate edit)."""
    with np.load(path) as npz:
        arrays = {k: npz[k] for k in npz.files}
    edit(arrays)
    meta = json.loads(arrays["__metadata__"].tobytes())
    meta["arrays"] = {k: dict(shape=list(v.shape), dtype=str(v.dtype), sha256=persistence._sha256(v))
                      for k, v in arrays.items() if k != "__metadata__"}
    arrays["__metadata__"] = np.frombuffer(json.dumps(meta).encode(), dtype=np.uint8)
    with open(path, "wb") as fh:
        np.savez(fh, **arrays)


@pytest.mark.parametrize("edit, message", [
    (lambda a: a.update({"post.A": a["post.A"][:, :1]}),
     r"'post.A' has shape \(\d, 1, 2\), which disagrees with the other arrays \(H = 2"),
    (lambda a: a.update({"post.B": a["post.B"][:, :2]}),
     r"'post.B' has shape \(\d, 2, 2\), which disagrees with the other arrays \(V = 3"),
    (lambda a: a.update({"weights_": a["weights_"][:1]}), r"'weights_' has shape \(1,\), which disagrees"),
    (lambda a: a.update({"hyper.mu": a["hyper.mu"][0]}), r"'hyper.mu' has shape .* expected 3 dimensions"),
    (lambda a: a["post.B"].flat.__setitem__(0, np.nan), "array 'post.B' holds NaN or infinity"),
    (lambda a: a.update({"scale_": a["scale_"].astype(complex)}), "'scale_' has dtype complex128, not numbers"),
    (lambda a: a.pop("post.kappa"), "array 'post.kappa'"),
    (lambda a: a["shape_rho"].__setitem__(0, 1.5), "AR\\(1\\) coefficient outside"),
    (lambda a: a["shape_scale"].__setitem__(0, 0.0), "scale or variance <= 0"),
    (lambda a: a.update({"shape_weights": a["shape_weights"][1:]}), "shape data's arrays do not match"),
    (lambda a: a.pop("shape_var"), "array 'shape_var'"),
])
def test_arrays_that_disagree_with_each_other_are_refused_naming_the_field(tmp_path, model_and_data, edit, message):
    model, _ = model_and_data
    path = tmp_path / "m.npz"
    model.save(path)
    _rewrite(path, edit)
    with pytest.raises(ValueError, match=message) as info:
        BayesianLGSSMMixture.load(path)
    assert str(info.value).startswith(str(path))


def test_a_member_of_python_objects_is_refused_without_pickle_advice(tmp_path, model_and_data):
    model, _ = model_and_data
    path = tmp_path / "m.npz"
    model.save(path)
    with np.load(path) as npz:
        arrays = {k: npz[k] for k in npz.files}
    arrays["post.A"] = np.array([None, 1], dtype=object)
    with open(path, "wb") as fh:
        np.savez(fh, **arrays)
    with pytest.raises(ValueError) as info:
        BayesianLGSSMMixture.load(path)
    assert "holds Python objects" in str(info.value) and "pickle" not in str(info.value)
    raw = bytearray(tmp_path.joinpath("m.npz").read_bytes())
    header = raw.index(b"'descr': '<f8'")  # the first array's dtype, made 'O' in its header
    raw[header:header + 14] = b"'descr': '|O' "
    path.write_bytes(bytes(raw))
    with pytest.raises(ValueError) as info:
        BayesianLGSSMMixture.load(path)
    assert str(info.value).startswith(str(path)) and "pickle" not in str(info.value)


def test_a_version_4_file_loads_without_shape_data_and_recognises_by_its_lgssms(tmp_path, model_and_data):
    model, seqs = model_and_data
    path = tmp_path / "m.npz"
    model.save(path)

    def as_version_4(arrays):
        for name in [k for k in arrays if k.startswith("shape_")]:
            del arrays[name]
        meta = json.loads(arrays["__metadata__"].tobytes())
        meta["version"] = 4
        arrays["__metadata__"] = np.frombuffer(json.dumps(meta).encode(), dtype=np.uint8)

    _rewrite(path, as_version_4)
    back = BayesianLGSSMMixture.load(path)
    assert back.shape_data_ is None
    assert type(back.recognizer()).__name__ == "TemplateRecognizer"
    np.testing.assert_array_equal(back.predict_proba(seqs[:2]), model.predict_proba(seqs[:2]))
