"""Issue 13, cases 1, 2 and 7: saving never deletes what balero did not write, an overwrite interrupted at any
filesystem step leaves a complete library at the path, and library metadata is checked against the model."""

import json
import os
import shutil
import tempfile
from pathlib import Path

import numpy as np
import pytest

import balero.library as library_module
from balero.learn import BayesianLGSSMMixture
from balero.library import TemplateLibrary


@pytest.fixture(scope="module")
def fitted():
    rng = np.random.default_rng(0)
    seqs = [np.cumsum(rng.normal(size=(12, 3)), axis=0) for _ in range(4)]
    model = BayesianLGSSMMixture(n_components=2, hidden_dim=2, max_iter=2, random_state=0, verbose=0).fit(seqs)
    return model, seqs


def _library(model, sample_rate):
    return TemplateLibrary(model=model, sample_rate=sample_rate, obs_names=("a", "b", "c"))


# ------------------------------------------------------------------------------------- case 1: user files
def test_save_refuses_an_existing_folder_that_is_not_a_library(fitted, tmp_path):
    model, _ = fitted
    (tmp_path / "thesis").mkdir()
    (tmp_path / "thesis" / "thesis.tex").write_text("years of work")
    with pytest.raises(ValueError, match=r"refusing to save a library at .*thesis.*not a balero library"):
        _library(model, 100.0).save(tmp_path / "thesis")
    assert (tmp_path / "thesis" / "thesis.tex").read_text() == "years of work"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["thesis"]


def test_save_refuses_an_existing_regular_file(fitted, tmp_path):
    model, _ = fitted
    (tmp_path / "notes.txt").write_text("keep me")
    with pytest.raises(ValueError, match=r"notes.txt: it is an existing file"):
        _library(model, 100.0).save(tmp_path / "notes.txt")
    assert (tmp_path / "notes.txt").read_text() == "keep me"


def test_save_refuses_a_folder_whose_library_json_is_someone_elses(fitted, tmp_path):
    model, _ = fitted
    (tmp_path / "lib").mkdir()
    (tmp_path / "lib" / "library.json").write_text(json.dumps({"format": "npm-package"}))
    with pytest.raises(ValueError, match="not a balero library"):
        _library(model, 100.0).save(tmp_path / "lib")
    assert (tmp_path / "lib" / "library.json").exists()


def test_save_refuses_a_path_under_a_file(fitted, tmp_path):
    model, _ = fitted
    (tmp_path / "afile").write_text("")
    with pytest.raises(ValueError, match="is not a folder"):
        _library(model, 100.0).save(tmp_path / "afile" / "lib")


# ------------------------------------------------------------------------ case 2: interrupted overwrite
class _Interrupt:
    """Wraps filesystem calls; the ``fail_at``-th call raises ``error`` instead of running."""

    NAMES = [(os, "replace"), (os, "rename"), (os, "rmdir"), (os, "mkdir"), (os, "chmod"), (os, "fsync"),
             (os, "unlink"), (shutil, "rmtree"), (tempfile, "mkdtemp"), (tempfile, "mkstemp"),
             (library_module, "_exchange")]

    def __init__(self, monkeypatch, fail_at, error):
        self.calls, self.fail_at, self.error, self.steps = 0, fail_at, error, []
        for owner, name in self.NAMES:
            if not hasattr(owner, name):  # (so that the test also runs, and fails, on the code before issue 13)
                continue
            monkeypatch.setattr(owner, name, self._wrap(getattr(owner, name), name))
        monkeypatch.setattr(Path, "write_text", self._wrap(Path.write_text, "Path.write_text"))

    def _wrap(self, fn, name):
        def wrapped(*args, **kwargs):
            self.calls += 1
            self.steps.append(name)
            if self.calls == self.fail_at:
                raise self.error
            return fn(*args, **kwargs)
        return wrapped


@pytest.mark.parametrize("exchange", [True, False], ids=["atomic-exchange", "two-renames"])
@pytest.mark.parametrize("error", [OSError("disk full"), KeyboardInterrupt()], ids=["OSError", "Ctrl-C"])
def test_an_overwrite_interrupted_at_any_step_leaves_a_complete_library(fitted, tmp_path, monkeypatch, exchange,
                                                                        error):
    model, seqs = fitted
    if not exchange:
        monkeypatch.setattr(library_module, "_exchange", lambda a, b: False, raising=False)
    n_steps = None
    for i in range(1, 200):
        work = tmp_path / f"try{i}"
        _library(model, 100.0).save(work / "lib")  # the old library
        with monkeypatch.context() as m:
            counter = _Interrupt(m, i, error)
            try:
                _library(model, 50.0).save(work / "lib")
                completed = True
            except (OSError, ValueError, KeyboardInterrupt):  # the write probe reports an OSError as ValueError
                completed = False
        again = TemplateLibrary.load(work / "lib")  # complete: both files present, checksums good
        if completed:
            assert again.sample_rate == 50.0
            if counter.calls < i:  # no step was interrupted: every step of the save has been tried
                n_steps = counter.calls
                break
            continue  # the interrupted call's error was handled (e.g. mkdir(exist_ok=True)) and the save went on
        assert again.sample_rate in (100.0, 50.0)
        np.testing.assert_array_equal(again.model.predict(seqs), model.predict(seqs))
    assert n_steps is not None and n_steps >= 8, counter.steps  # the test did interrupt every step of a save
    if exchange:
        assert "_exchange" in counter.steps
    else:
        assert counter.steps.count("replace") >= 3  # model file, then old aside, then new in place


def test_the_two_rename_fallback_restores_the_old_library_when_the_second_rename_fails(fitted, tmp_path,
                                                                                        monkeypatch):
    model, _ = fitted
    monkeypatch.setattr(library_module, "_exchange", lambda a, b: False, raising=False)
    _library(model, 100.0).save(tmp_path / "lib")
    real = os.replace

    def failing(src, dst):
        if Path(dst) == tmp_path / "lib" and ".tmp-" in Path(src).name:
            raise OSError("interrupted between the renames")
        return real(src, dst)

    monkeypatch.setattr(os, "replace", failing)
    with pytest.raises(OSError, match="between the renames"):
        _library(model, 50.0).save(tmp_path / "lib")
    assert TemplateLibrary.load(tmp_path / "lib").sample_rate == 100.0
    assert sorted(p.name for p in tmp_path.iterdir()) == ["lib"]


# ------------------------------------------------------------------------------- case 7: metadata
def _save_and_edit(model, path, **changes):
    _library(model, 100.0).save(path)
    meta = json.loads((path / "library.json").read_text())
    meta.update(changes)
    (path / "library.json").write_text(json.dumps(meta))


@pytest.mark.parametrize("changes, message", [
    ({"sample_rate": 0}, r"sample_rate must be a finite number > 0 \(Hz\), got 0"),
    ({"sample_rate": -200}, "got -200"),
    ({"sample_rate": "200"}, "sample_rate"),
    ({"sample_rate": True}, "sample_rate"),
    ({"obs_names": ["a", "b"]}, "obs_names has 2 names, but the model has obs_dim 3"),
    ({"obs_names": "abc"}, "obs_names must be a list of 3 strings"),
    ({"obs_names": ["a", 1, "c"]}, "obs_names must be a list"),
    ({"members": 5}, "members must be a list of lists"),
    ({"members": [1, 2]}, "members must be a list of lists"),
    ({"members": lambda K: [[0]] * (K + 1)}, "expected one per template"),
    ({"members": lambda K: [[0, -1]] + [[]] * (K - 1)}, "integers >= 0"),
    ({"members": lambda K: [[0, "x"]] + [[]] * (K - 1)}, "integers >= 0"),
    ({"members": lambda K: [[0, 1.5]] + [[]] * (K - 1)}, "integers >= 0"),
    ({"members": lambda K: [[0, 0]] + [[]] * (K - 1)}, "listed more than once"),
    ({"n_templates": "2"}, "inconsistent"),
    ({"info": [1, 2]}, "'info' must be a JSON object"),
])
def test_bad_metadata_is_refused_on_load(fitted, tmp_path, changes, message):
    model, _ = fitted
    changes = {k: v(model.n_templates_) if callable(v) else v for k, v in changes.items()}
    _save_and_edit(model, tmp_path / "lib", **changes)
    with pytest.raises(ValueError, match=message):
        TemplateLibrary.load(tmp_path / "lib")


def test_from_fit_checks_the_metadata(fitted):
    model, seqs = fitted
    with pytest.raises(ValueError, match="from_fit: sample_rate"):
        TemplateLibrary.from_fit(model, seqs, sample_rate=0.0, obs_names=("a", "b", "c"))
    with pytest.raises(ValueError, match="from_fit: obs_names has 14 names, but the model has obs_dim 3"):
        TemplateLibrary.from_fit(model, seqs)  # the default 14 names for a 3-D model
    lib = TemplateLibrary.from_fit(model, seqs, sample_rate=np.float64(100), obs_names=["a", "b", "c"])
    assert lib.sample_rate == 100.0 and lib.obs_names == ("a", "b", "c")


# ------------------------------------------------------------------- issue 21: loads beside a saver
_SAVER = """
import sys
from pathlib import Path
from balero.library import TemplateLibrary
first, second, target, stop = map(Path, sys.argv[1:])
libraries = [TemplateLibrary.load(first), TemplateLibrary.load(second)]
n = 0
while not stop.exists():
    libraries[n % 2].save(target)
    n += 1
print(n)
"""


def test_a_load_beside_a_process_saving_over_the_path_is_never_torn(tmp_path):
    """Two libraries whose library.json and model.npz both differ are saved, turn about, over one path by another
    process; every load must return library.json and model.npz of the same save (one snapshot of the folder)."""
    import subprocess
    import sys
    import warnings

    rng = np.random.default_rng(1)
    seqs = [np.cumsum(rng.normal(size=(10, 2)), axis=0) for _ in range(3)]
    fingerprints = {}
    for tag, rate, seed in (("first", 100.0, 0), ("second", 50.0, 1)):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            model = BayesianLGSSMMixture(n_components=2, hidden_dim=2, max_iter=2, random_state=seed).fit(seqs)
        TemplateLibrary(model=model, sample_rate=rate, obs_names=("a", "b")).save(tmp_path / tag)
        fingerprints[rate] = model.lower_bound_
    assert fingerprints[100.0] != fingerprints[50.0]
    target, stop = tmp_path / "lib", tmp_path / "stop"
    TemplateLibrary.load(tmp_path / "first").save(target)
    saver = subprocess.Popen([sys.executable, "-c", _SAVER, str(tmp_path / "first"), str(tmp_path / "second"),
                              str(target), str(stop)], stdout=subprocess.PIPE, text=True)
    torn, seen = [], set()
    try:
        n_loads = 0
        while n_loads < 1000 or len(seen) < 2:  # until both libraries have been read, at least 1,000 loads
            if saver.poll() is not None:
                break
            try:
                library = TemplateLibrary.load(target)
            except ValueError as err:  # e.g. obs_names against the other model: torn too
                torn.append(str(err))
            else:
                seen.add(library.sample_rate)
                if library.model.lower_bound_ != fingerprints[library.sample_rate]:
                    torn.append(f"library.json of {library.sample_rate} Hz with the other model.npz")
            n_loads += 1
            assert n_loads < 20_000, "the saver never replaced the library"
    finally:
        stop.touch()
        out, _ = saver.communicate(timeout=60)
    assert saver.returncode == 0
    assert int(out) >= 2, "the saver did not save while the loads ran"
    assert seen == {100.0, 50.0}
    assert torn == [], f"{len(torn)} torn loads of {n_loads}: {torn[:3]}"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["first", "lib", "second", "stop"]  # nothing left over
