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


# ------------------------------------------------------------------------- plain recordings (issue 21)
def _one_line_refusal(path, call):
    """Runs ``call``: a result, or a ValueError of one line naming ``path`` and never advising pickle."""
    result = _result_or_value_error(call)
    if isinstance(result, ValueError):
        message = str(result)
        assert "\n" not in message and str(path) in message, message
        assert "pickle" not in message.lower(), message
    return result


_BENIGN = ("none", "bom_crlf", "blank_lines", "semicolon_decimal_comma", "quoted", "spaces")
_DEFECTS = ("extra_field", "missing_field", "nul", "latin1", "clock_jump", "repeated_header", "text_value")


@st.composite
def _csv_cases(draw):
    """(values (T, D), with a time column, defect, the data row it is in (1-based), the column it is in)."""
    n_rows, n_cols = draw(st.integers(4, 12)), draw(st.integers(1, 4))
    values = draw(hnp.arrays(np.float64, (n_rows, n_cols),
                             elements=st.floats(-1e6, 1e6, allow_nan=False, allow_infinity=False, width=64)))
    with_time = draw(st.booleans())
    defect = draw(st.sampled_from(_BENIGN + _DEFECTS))
    if defect == "clock_jump" and not with_time:
        defect = "none"
    if defect == "missing_field" and n_cols + with_time < 2:
        defect = "extra_field"
    row = draw(st.integers(2 if defect == "clock_jump" else 1, n_rows))
    return values, with_time, defect, row, draw(st.integers(0, n_cols - 1)), draw(st.integers(0, 10 ** 6))


def _write_case(path, values, with_time, defect, row, column, where):
    """Writes the table with its defect; returns the expected (values, rate) for benign cases."""
    names = (["time"] if with_time else []) + [f"c{d}" for d in range(values.shape[1])]
    delimiter, newline = (";", "\n") if defect == "semicolon_decimal_comma" else (",", "\r\n" if defect == "bom_crlf"
                                                                                  else "\n")
    times = np.arange(len(values)) / 100.0
    if defect == "clock_jump":
        times[row - 1:] += 1000.0
    lines = [names]
    for t, x in zip(times, values):
        fields = ([repr(float(t))] if with_time else []) + [repr(float(v)) for v in x]
        if defect == "semicolon_decimal_comma":
            fields = [f.replace(".", ",") for f in fields]
        lines.append(fields)
    k = row  # lines[k] is data row `row`
    if defect == "extra_field":
        lines[k] = lines[k] + ["0"]
    elif defect == "missing_field":
        lines[k] = lines[k][:-1]
    elif defect == "text_value":
        lines[k][column + with_time] = "abc"
    quote = '"' if defect == "quoted" else ""
    space = " " if defect == "spaces" else ""
    text = [(delimiter + space).join(f"{quote}{f}{quote}" for f in fields) for fields in lines]
    if defect == "repeated_header":
        text.insert(k, text[0])
    if defect == "blank_lines":
        text.insert(k, "")
    data = (newline.join(text) + newline).encode()
    if defect == "bom_crlf":
        data = b"\xef\xbb\xbf" + data
    if defect in ("nul", "latin1"):
        lines_b = data.split(b"\n")
        line = lines_b[k]
        at = where % (len(line) + 1)
        lines_b[k] = line[:at] + (b"\x00" if defect == "nul" else b"\xe9") + line[at:]
        data = b"\n".join(lines_b)
    path.write_bytes(data)
    return values, 100.0 if with_time else 200.0


@settings(max_examples=150, **SETTINGS)
@given(_csv_cases())
def test_a_csv_file_is_read_exactly_or_refused_at_its_row(tmp_path, case):
    from balero.recordings import load_recordings

    values, with_time, defect, row, column, where = case
    folder = tmp_path / "csv"
    shutil.rmtree(folder, ignore_errors=True)
    folder.mkdir()
    expected, rate = _write_case(folder / "t.csv", values, with_time, defect, row, column, where)
    result = _one_line_refusal(folder / "t.csv", lambda: load_recordings(folder))
    if defect in _BENIGN:
        assert not isinstance(result, ValueError), result
        np.testing.assert_array_equal(result.sequences[0], expected)  # exactly what was written
        assert result.sample_rate == rate and result.columns == tuple(f"c{d}" for d in range(values.shape[1]))
        return
    assert isinstance(result, ValueError), f"{defect} was read: {result.describe()}"
    message = str(result)
    assert f"row {row}" in message, message
    if defect == "text_value":
        assert f"column 'c{column}': not a number: 'abc'" in message
    elif defect == "clock_jump":
        assert "column 'time'" in message and "median step" in message
    elif defect == "nul":
        assert "NUL" in message
    elif defect == "latin1":
        assert "0xE9" in message


@st.composite
def _parquet_cases(draw):
    n = draw(st.integers(3, 10))
    time_kind = draw(st.sampled_from(["none", "float", "datetime", "datetime_tz", "timedelta", "int_s", "string_s",
                                      "bool", "text", "nat"]))
    data_kind = draw(st.sampled_from(["float64", "float32", "int64", "uint8", "Float64", "string_number", "bool",
                                      "category", "datetime", "list", "text", "missing"]))
    return n, time_kind, data_kind, draw(st.integers(0, 2 ** 16))


@settings(max_examples=100, **SETTINGS)
@given(_parquet_cases())
def test_a_parquet_file_is_read_exactly_or_refused(tmp_path, case):
    import pandas as pd

    from balero.recordings import load_recordings

    n, time_kind, data_kind, seed = case
    rng = np.random.default_rng(seed)
    x = np.round(rng.normal(size=n), 3)
    data = {"float64": x, "float32": x.astype(np.float32), "int64": (100 * x).astype(np.int64),
            "uint8": np.abs(10 * x).astype(np.uint8), "Float64": pd.array(x, dtype="Float64"),
            "string_number": [repr(float(v)) for v in x], "bool": x > 0, "category": pd.Categorical(x > 0),
            "datetime": pd.Timestamp("2024-01-01") + pd.to_timedelta(np.arange(n), unit="s"), "list": [[v] for v in x],
            "text": ["a"] * n, "missing": np.r_[x[:-1], np.nan]}[data_kind]
    stamps = pd.Timestamp("2024-05-01 12:00") + pd.to_timedelta(np.arange(n) * 10, unit="ms")
    time = {"float": np.arange(n) / 100.0, "datetime": stamps, "datetime_tz": stamps.tz_localize("UTC"),
            "timedelta": pd.to_timedelta(np.arange(n) * 10, unit="ms"), "int_s": np.arange(n),
            "string_s": [repr(k / 100.0) for k in range(n)], "bool": np.arange(n) % 2 == 0, "text": ["x"] * n,
            "nat": pd.Series(stamps).where(np.arange(n) != 1)}.get(time_kind)
    frame = pd.DataFrame({"trial": "T", **({} if time is None else {"time": time}), "a": data})
    path = tmp_path / "long.parquet"
    frame.to_parquet(path)
    result = _one_line_refusal(path, lambda: load_recordings(path))
    readable = time_kind in ("none", "float", "datetime", "datetime_tz", "timedelta", "int_s", "string_s") and \
        data_kind in ("float64", "float32", "int64", "uint8", "Float64", "string_number")
    assert isinstance(result, ValueError) != readable, result if isinstance(result, ValueError) else data_kind
    if readable:
        want = np.asarray(pd.Series(data).astype(float))
        np.testing.assert_array_equal(result.sequences[0][:, 0], want)
        assert result.sample_rate == {"none": 200.0, "int_s": 1.0}.get(time_kind, 100.0)


_member_arrays = st.sampled_from(["float64", "float32", "int16", "bool", "complex", "U3", "object", "datetime64"])


@st.composite
def _npz_cases(draw):
    members = {}
    for i in range(draw(st.integers(0, 3))):
        shape = draw(st.sampled_from([(draw(st.integers(0, 6)), draw(st.integers(0, 3))), (4,), (),
                                      (draw(st.integers(0, 3)), draw(st.integers(0, 5)), draw(st.integers(0, 3)))]))
        members[f"m{i}"] = (draw(_member_arrays), shape)
    extras = draw(st.lists(st.sampled_from(["columns", "labels", "text member", "format"]), max_size=2, unique=True))
    damage = draw(st.one_of(st.none(), _damage(400)))
    return members, extras, damage, draw(st.integers(0, 2 ** 16))


@settings(max_examples=120, **SETTINGS)
@given(_npz_cases())
def test_an_npz_of_any_members_is_read_exactly_or_refused(tmp_path, case):
    import zipfile

    from balero.recordings import load_training_data

    members, extras, damage, seed = case
    rng = np.random.default_rng(seed)
    arrays = {}
    for name, (dtype, shape) in members.items():
        a = rng.normal(size=shape)
        arrays[name] = (a.astype(object) if dtype == "object" else a.astype("U3") if dtype == "U3" else
                        (a * 1e9).astype("datetime64[ns]") if dtype == "datetime64" else a.astype(dtype))
    if "columns" in extras:
        arrays["columns"] = np.array(["a", "b"]) if rng.random() < 0.5 else np.zeros(2)
    if "labels" in extras:
        arrays["labels"] = np.arange(len(members))
    if "format" in extras:
        arrays["format"] = np.array("something")
    path = tmp_path / "data.npz"
    np.savez(path, **arrays)
    if "text member" in extras:
        with zipfile.ZipFile(path, "a") as archive:
            archive.writestr("notes.txt", "hello")
    if damage is not None:
        path.write_bytes(_apply(path.read_bytes(), damage))
    result = _one_line_refusal(path, lambda: load_training_data(path))
    if isinstance(result, ValueError) or damage is not None or "format" in extras:
        return
    trials = [a for k, a in arrays.items() if k not in ("columns", "labels")]
    if len(trials) == 1 and trials[0].ndim == 3:
        trials = list(trials[0])
    assert len(result.sequences) == len(trials)
    for got, want in zip(result.sequences, trials):
        np.testing.assert_array_equal(got, want.astype(float))  # exactly the arrays


@st.composite
def _array_edits(draw):
    """An edit of one model.npz array whose checksum is then recomputed: what a hand edit or another tool does."""
    name = draw(st.sampled_from(["post.A", "post.A_cov", "post.B", "post.a_V", "post.kappa", "hyper.mu",
                                 "hyper.alpha", "mean_", "scale_", "weights_", "responsibilities_", "n_timesteps_",
                                 "active_components_", "duration_law_"]))
    how = draw(st.sampled_from(["drop_row", "add_row", "drop_axis", "add_axis", "nan", "inf", "int", "bool",
                                "complex", "text", "empty"]))
    return name, how


@settings(max_examples=80, **SETTINGS)
@given(_array_edits())
def test_a_model_with_edited_arrays_loads_and_works_or_is_refused(saved_library, tmp_path, edit):
    from balero.learn import persistence

    path = _copy(saved_library, tmp_path)
    name, how = edit
    with np.load(path / "model.npz") as npz:
        arrays = {k: npz[k] for k in npz.files}
    a = arrays[name]
    arrays[name] = {
        "drop_row": lambda: a[:-1] if a.ndim else a, "add_row": lambda: np.concatenate([a, a[:1]]) if a.ndim else a,
        "drop_axis": lambda: a[0] if a.ndim and len(a) else a, "add_axis": lambda: a[None],
        "nan": lambda: np.full(a.shape, np.nan), "inf": lambda: np.full(a.shape, np.inf),
        "int": lambda: a.astype(np.int64), "bool": lambda: a.astype(bool), "complex": lambda: a.astype(complex),
        "text": lambda: a.astype("U4"), "empty": lambda: np.zeros((0,) + a.shape[1:], a.dtype)}[how]()
    meta = json.loads(arrays["__metadata__"].tobytes())
    meta["arrays"] = {k: dict(shape=list(v.shape), dtype=str(v.dtype), sha256=persistence._sha256(v))
                      for k, v in arrays.items() if k != "__metadata__"}
    arrays["__metadata__"] = np.frombuffer(json.dumps(meta).encode(), dtype=np.uint8)
    with open(path / "model.npz", "wb") as fh:
        np.savez(fh, **arrays)
    rng = np.random.default_rng(0)

    def load_and_use():
        library = TemplateLibrary.load(path)
        library.describe()
        seqs = [np.cumsum(rng.normal(size=(8, 2)), axis=0) for _ in range(2)]
        return library.model.predict(seqs), library.sample(1, random_state=0)
    _one_line_refusal(path, load_and_use)
