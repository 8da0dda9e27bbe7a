"""Issue 13, cases 1, 7 and 8 at the command line: output paths are checked before any work, user errors are one
line and a non-zero exit, internal errors say so (traceback with --debug), and a text dataset is named as such."""

import json

import numpy as np
import pytest

import balero.study
from balero.cli import main
from balero.learn import BayesianLGSSMMixture
from balero.library import TemplateLibrary


@pytest.fixture()
def no_fit(monkeypatch):
    """The learning must not start: an output problem is found before it."""
    def fit_called(*args, **kwargs):
        raise AssertionError("the fit ran before the output was checked")
    monkeypatch.setattr(balero.study, "learn_library", fit_called)
    monkeypatch.setattr(balero.study, "run_study", fit_called)


def _one_line_error(capsys, *needles):
    captured = capsys.readouterr()
    assert captured.err.startswith("balero: error: ") and captured.err.count("\n") == 1, captured.err
    assert "Traceback" not in captured.err + captured.out
    for needle in needles:
        assert needle in captured.err, captured.err
    return captured.err


def test_learn_refuses_an_out_folder_of_user_files_before_the_fit(tmp_path, capsys, no_fit):
    (tmp_path / "thesis").mkdir()
    (tmp_path / "thesis" / "thesis.tex").write_text("years of work")
    assert main(["learn", "default", "--out", str(tmp_path / "thesis")]) == 2
    _one_line_error(capsys, "thesis", "not a balero library")
    assert (tmp_path / "thesis" / "thesis.tex").read_text() == "years of work"


def test_learn_refuses_an_out_that_is_a_regular_file(tmp_path, capsys, no_fit):
    (tmp_path / "notes.txt").write_text("keep me")
    assert main(["learn", "default", "--out", str(tmp_path / "notes.txt")]) == 2
    _one_line_error(capsys, "notes.txt", "existing file")
    assert (tmp_path / "notes.txt").read_text() == "keep me"


def test_learn_checks_that_out_is_writable_before_the_fit(tmp_path, capsys, no_fit):
    (tmp_path / "afile").write_text("")
    assert main(["learn", "default", "--out", str(tmp_path / "afile" / "lib")]) == 2
    _one_line_error(capsys, "cannot write under", "is not a folder")


def test_run_refuses_a_non_empty_folder_that_is_not_a_balero_output(tmp_path, capsys, no_fit):
    (tmp_path / "mine").mkdir()
    (tmp_path / "mine" / "data.csv").write_text("1,2,3\n")
    assert main(["run", "--quick", "--out", str(tmp_path / "mine")]) == 2
    _one_line_error(capsys, "mine", "not a balero output")
    assert (tmp_path / "mine" / "data.csv").exists()


def test_run_study_itself_refuses_it_too(tmp_path):
    (tmp_path / "mine").mkdir()
    (tmp_path / "mine" / "data.csv").write_text("1,2,3\n")
    with pytest.raises(ValueError, match="not a balero output"):
        balero.study.run_study(balero.study.StudyConfig.quick(out=str(tmp_path / "mine")))
    assert sorted(p.name for p in (tmp_path / "mine").iterdir()) == ["data.csv"]


def test_run_accepts_an_empty_folder_and_an_earlier_output(tmp_path):
    from balero.study import OUTPUT_MARKER, check_output_folder

    (tmp_path / "empty").mkdir()
    check_output_folder(tmp_path / "empty")
    (tmp_path / "earlier").mkdir()
    (tmp_path / "earlier" / OUTPUT_MARKER).write_text("")
    (tmp_path / "earlier" / "report.json").write_text("{}")
    check_output_folder(tmp_path / "earlier")
    check_output_folder(tmp_path / "new" / "deeper")


@pytest.fixture(scope="module")
def saved_library(tmp_path_factory):
    rng = np.random.default_rng(0)
    seqs = [np.cumsum(rng.normal(size=(10, 3)), axis=0) for _ in range(3)]
    model = BayesianLGSSMMixture(n_components=1, hidden_dim=2, max_iter=2, random_state=0, verbose=0).fit(seqs)
    path = tmp_path_factory.mktemp("lib") / "lib"
    TemplateLibrary.from_fit(model, seqs, sample_rate=100.0, obs_names=("a", "b", "c")).save(path)
    return path


def _edited(saved_library, tmp_path, **changes):
    import shutil

    path = tmp_path / "edited"
    shutil.copytree(saved_library, path)
    meta = json.loads((path / "library.json").read_text())
    meta.update(changes)
    (path / "library.json").write_text(json.dumps(meta))
    return str(path)


@pytest.mark.parametrize("changes, needle", [
    ({"members": [3]}, "members must be a list of lists"),
    ({"members": {"a": 1}}, "members must be a list of lists"),
    ({"sample_rate": 0}, "sample_rate must be a finite number > 0"),
    ({"sample_rate": -200}, "got -200"),
    ({"obs_names": ["a"]}, "obs_names has 1 names"),
])
def test_show_refuses_bad_metadata_in_one_line(saved_library, tmp_path, capsys, changes, needle):
    assert main(["show", _edited(saved_library, tmp_path, **changes)]) == 2
    _one_line_error(capsys, needle)


def test_show_of_a_good_library_works(saved_library, capsys):
    assert main(["show", str(saved_library)]) == 0
    assert "1 templates" in capsys.readouterr().out


def test_an_internal_error_says_so_and_debug_shows_the_traceback(saved_library, capsys, monkeypatch):
    def broken(self, tree=False):
        raise RuntimeError("an internal mistake")
    monkeypatch.setattr(TemplateLibrary, "describe", broken)
    assert main(["show", str(saved_library)]) == 1
    err = capsys.readouterr().err
    assert err.startswith("balero: internal error: RuntimeError: an internal mistake") and err.count("\n") == 1
    assert "--debug" in err
    with pytest.raises(RuntimeError, match="an internal mistake"):
        main(["--debug", "show", str(saved_library)])
    with pytest.raises(RuntimeError, match="an internal mistake"):
        main(["show", str(saved_library), "--debug"])


def test_debug_also_shows_a_user_errors_traceback(tmp_path):
    with pytest.raises(FileNotFoundError):
        main(["show", str(tmp_path / "nope"), "--debug"])


def test_an_os_error_is_one_line_naming_the_file(saved_library, capsys, monkeypatch):
    def denied(self, tree=False):
        raise PermissionError(13, "Permission denied", "/some/where/library.json")
    monkeypatch.setattr(TemplateLibrary, "describe", denied)
    assert main(["show", str(saved_library)]) == 2
    _one_line_error(capsys, "Permission denied: /some/where/library.json")


@pytest.mark.parametrize("content, kind", [
    (b"time,q_sfe,q_saa\n0.0,0.1,0.2\n0.005,0.11,0.21\n", "a text file (CSV?)"),
    (b"", "an empty file"),
    (b"\x00\x01\x02garbage", "another format"),
])
def test_a_dataset_that_is_not_npz_is_named_as_such(tmp_path, capsys, no_fit, content, kind):
    # A file named .npz that is not a zip archive (.csv is read as a
    # long-form recording since plain files are accepted: the next test).
    (tmp_path / "data.npz").write_bytes(content)
    assert main(["learn", str(tmp_path / "data.npz"), "--out", str(tmp_path / "lib")]) == 2
    err = _one_line_error(capsys, "not a readable .npz file", kind)
    assert "pickle" not in err


def test_a_csv_without_a_trial_column_says_what_is_missing(tmp_path, capsys, no_fit):
    (tmp_path / "data.csv").write_bytes(b"time,q_sfe,q_saa\n0.0,0.1,0.2\n0.005,0.11,0.21\n")
    assert main(["learn", str(tmp_path / "data.csv"), "--out", str(tmp_path / "lib")]) == 2
    err = _one_line_error(capsys, "no 'trial' column")
    assert "pickle" not in err


def test_a_single_npy_array_as_dataset_is_named(tmp_path):
    from balero import demos

    np.save(tmp_path / "x.npy", np.zeros(3))
    with pytest.raises(ValueError, match="a single .npy array"):
        demos.load(tmp_path / "x.npy")
