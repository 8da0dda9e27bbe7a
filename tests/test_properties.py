"""Property-based tests (issue 13): whatever the input, the learner, the dataset loader, the library loader and
simulate_episode's reference check end in a result or a ValueError with a message, never another exception.

Derandomised and bounded (``max_examples``) so that the suite is reproducible and stays within CI's budget; the
learner fits are tiny (max_iter=2, hidden_dim=2, a few short sequences).
"""

import json
import shutil
import warnings

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from balero.learn import BayesianLGSSMMixture
from balero.library import TemplateLibrary

SETTINGS = dict(derandomize=True, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture,
                                                                         HealthCheck.too_slow])


def _result_or_value_error(call):
    """Runs ``call``; a ValueError must carry a message. Anything else propagates and fails the test."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # convergence and numpy warnings are not the property
        try:
            return call()
        except ValueError as err:
            assert str(err).strip(), "a ValueError without a message"
            return err


# ------------------------------------------------------------------------------------------------ learner
_special = st.sampled_from([0.0, 1.0, -1.0, np.nan, np.inf, -np.inf, 1e300, -1e300, 1e154, 1e-300, 5e-324])
_values = st.one_of(st.floats(allow_nan=True, allow_infinity=True, width=64), _special)


@st.composite
def _sequences(draw):
    """A list of 0-4 arrays of random shape (0-3 dims), dtype and values, or one 3-D array."""
    dtype = draw(st.sampled_from(["float64", "float32", "int64", "bool", "object", "complex128", "U3"]))
    obs_dim = draw(st.integers(0, 3))
    n = draw(st.integers(0, 4))
    seqs = []
    rng = np.random.default_rng(draw(st.integers(0, 2 ** 16)))
    for _ in range(n):
        shape = draw(st.sampled_from([(draw(st.integers(0, 6)), obs_dim), (draw(st.integers(0, 6)),),
                                      (2, 2, obs_dim), (draw(st.integers(1, 6)), draw(st.integers(0, 3)))]))
        arr = rng.normal(size=shape)
        for _ in range(draw(st.integers(0, 2))):  # plant a few special values
            if arr.size:
                arr.flat[draw(st.integers(0, arr.size - 1))] = draw(_values)
        if dtype == "U3":
            arr = arr.astype("U3")
        elif dtype == "object":
            arr = arr.astype(object)
            if arr.size and draw(st.booleans()):
                arr.flat[0] = draw(st.sampled_from([None, "x", [1, 2]]))
        else:
            with np.errstate(invalid="ignore", over="ignore"):
                arr = arr.astype(dtype)
        seqs.append(arr)
    if draw(st.booleans()) and n and len({a.shape for a in seqs}) == 1 and seqs[0].ndim == 2:
        return np.stack(seqs)
    return seqs


def _tiny_model():
    return BayesianLGSSMMixture(n_components=2, hidden_dim=2, max_iter=2, random_state=0, verbose=0)


@pytest.fixture(scope="module")
def fitted_model():
    rng = np.random.default_rng(0)
    return _result_or_value_error(lambda: _tiny_model().fit([rng.normal(size=(8, 2)) for _ in range(3)]))


@settings(max_examples=60, **SETTINGS)
@given(_sequences())
def test_fit_gives_a_model_or_a_value_error(sequences):
    result = _result_or_value_error(lambda: _tiny_model().fit(sequences))
    if not isinstance(result, ValueError):
        assert np.all(np.isfinite(result.scale_)) and np.isfinite(result.lower_bound_)


@settings(max_examples=60, **SETTINGS)
@given(_sequences(), st.sampled_from(["predict", "score_samples", "predict_proba"]))
def test_inference_gives_finite_answers_or_a_value_error(fitted_model, sequences, method):
    result = _result_or_value_error(lambda: getattr(fitted_model, method)(sequences))
    if not isinstance(result, ValueError):
        assert np.all(np.isfinite(np.asarray(result, dtype=float)))


@settings(max_examples=40, **SETTINGS)
@given(st.one_of(st.integers(-3, 10 ** 12), st.floats(), st.none(), st.booleans()),
       st.one_of(st.integers(-3, 10 ** 12), st.floats(), st.none()),
       st.one_of(st.integers(-2, 3), st.none(), st.floats(), st.text(max_size=2)))
def test_sample_gives_movements_or_a_value_error(fitted_model, n_samples, n_timesteps, component):
    result = _result_or_value_error(lambda: fitted_model.sample(n_samples, component=component,
                                                                n_timesteps=n_timesteps, random_state=0))
    if not isinstance(result, ValueError):
        assert np.all(np.isfinite(result[0]))


# ---------------------------------------------------------------------------------------- byte damage
@st.composite
def _damage(draw, size):
    """A list of edits of a file of ``size`` bytes: byte flips, a truncation, appended garbage."""
    edits = draw(st.lists(st.tuples(st.integers(0, max(size - 1, 0)), st.integers(1, 255)), max_size=4))
    truncate = draw(st.one_of(st.none(), st.integers(0, size)))
    tail = draw(st.binary(max_size=8))
    return edits, truncate, tail


def _apply(data: bytes, damage) -> bytes:
    edits, truncate, tail = damage
    out = bytearray(data)
    for position, xor in edits:
        if position < len(out):
            out[position] ^= xor
    if truncate is not None:
        out = out[:truncate]
    return bytes(out) + tail


class _Blob(bytes):
    """A file's bytes, with a short repr in hypothesis' reports."""

    def __repr__(self):
        return f"<{len(self)} bytes>"


# ----------------------------------------------------------------------------------------- dataset loader
@pytest.fixture(scope="module")
def dataset_bytes(tmp_path_factory):
    from balero import demos

    path = tmp_path_factory.mktemp("dataset") / "two.npz"
    demos.save(demos.load_default().subset([0, 1]), path)
    return _Blob(path.read_bytes())


@settings(max_examples=80, **SETTINGS)
@given(damage=st.data())
def test_a_damaged_dataset_loads_or_is_refused(dataset_bytes, tmp_path, damage):
    from balero import demos

    path = tmp_path / "damaged.npz"
    path.write_bytes(_apply(dataset_bytes, damage.draw(_damage(len(dataset_bytes)))))
    _result_or_value_error(lambda: demos.load(path))


@settings(max_examples=20, **SETTINGS)
@given(st.binary(max_size=64))
def test_an_arbitrary_file_as_dataset_is_refused(tmp_path, content):
    from balero import demos

    path = tmp_path / "arbitrary.npz"
    path.write_bytes(content)
    assert isinstance(_result_or_value_error(lambda: demos.load(path)), ValueError)


# ----------------------------------------------------------------------------------------- library loader
@pytest.fixture(scope="module")
def saved_library(tmp_path_factory):
    rng = np.random.default_rng(0)
    seqs = [np.cumsum(rng.normal(size=(8, 2)), axis=0) for _ in range(3)]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        model = _tiny_model().fit(seqs)
    path = tmp_path_factory.mktemp("library") / "lib"
    TemplateLibrary.from_fit(model, seqs, sample_rate=100.0, obs_names=("a", "b")).save(path)
    return path


def _copy(saved_library, tmp_path):
    target = tmp_path / "lib"
    if target.exists():
        shutil.rmtree(target)
    shutil.copytree(saved_library, target)
    return target


@settings(max_examples=60, **SETTINGS)
@given(which=st.sampled_from(["library.json", "model.npz"]), damage=st.data())
def test_a_damaged_library_loads_or_is_refused(saved_library, tmp_path, which, damage):
    path = _copy(saved_library, tmp_path)
    data = (path / which).read_bytes()
    (path / which).write_bytes(_apply(data, damage.draw(_damage(len(data)))))
    _result_or_value_error(lambda: TemplateLibrary.load(path))


_json = st.recursive(st.one_of(st.none(), st.booleans(), st.integers(-10 ** 20, 10 ** 20), st.floats(),
                               st.text(max_size=4)),
                     lambda children: st.one_of(st.lists(children, max_size=3),
                                                st.dictionaries(st.text(max_size=3), children, max_size=3)),
                     max_leaves=8)


@settings(max_examples=60, **SETTINGS)
@given(key=st.sampled_from(["sample_rate", "obs_names", "members", "n_templates", "info", "version", "format"]),
       value=_json)
def test_any_json_value_in_library_json_loads_or_is_refused(saved_library, tmp_path, key, value):
    path = _copy(saved_library, tmp_path)
    meta = json.loads((path / "library.json").read_text())
    meta[key] = value
    (path / "library.json").write_text(json.dumps(meta))
    result = _result_or_value_error(lambda: TemplateLibrary.load(path))
    if not isinstance(result, ValueError):
        assert result.sample_rate > 0 and len(result.obs_names) == result.obs_dim
        result.describe()


# ------------------------------------------------------------------------------------ episode reference
class _DoorOnly:
    """Stands in for the cached EpisodeRunner: runs simulate_episode's reference checks, not the simulation."""

    def run(self, reference, *, seed=0, **kwargs):
        from balero.sim.template_source import joint_trajectory
        from balero.sim.template_source import _Reference

        _Reference.of(joint_trajectory(reference, random_state=seed)[0])
        return "accepted"


@st.composite
def _references(draw):
    """(times, samples) of random length, columns, time scale and values around the default posture."""
    from balero.sim.config import DEFAULT_Q0

    T = draw(st.integers(0, 40))
    columns = draw(st.sampled_from([7, 14, 6, 0]))
    rng = np.random.default_rng(draw(st.integers(0, 2 ** 16)))
    scale = draw(st.sampled_from([1.0, 1e-3, 1000.0, 1e6]))
    times = scale * np.sort(rng.uniform(0, 2.0, T)) if draw(st.booleans()) else scale * np.arange(T) / 200.0
    samples = np.zeros((T, columns))
    if columns >= 7:
        samples[:, :7] = np.asarray(DEFAULT_Q0) + draw(st.sampled_from([0.0, 0.05, 0.5, 3.0])) * rng.normal(
            size=(T, 7))
    for _ in range(draw(st.integers(0, 2))):
        if samples.size:
            samples.flat[draw(st.integers(0, samples.size - 1))] = draw(_values)
    if T and draw(st.booleans()):
        times[draw(st.integers(0, T - 1))] = draw(_values)
    return times, samples


@settings(max_examples=150, **SETTINGS)
@given(_references())
def test_simulate_episode_accepts_or_refuses_any_reference(monkeypatch, reference):
    from balero.sim import episode

    monkeypatch.setattr(episode, "_cached_runner", lambda config, correction: _DoorOnly())
    _result_or_value_error(lambda: episode.simulate_episode(reference, correction=False))
