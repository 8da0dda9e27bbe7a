"""`balero learn` on plain recordings: a folder of CSV files learns one library over all its trials, with as many
dimensions as the files have; bad files and arm-less libraries are refused in one line."""

import json

import numpy as np
import pytest

from balero.cli import main

TINY = ["--hidden-dim", "2", "--components", "2", "--max-iter", "3", "--jobs", "1"]


def write_trials(folder, n=5, columns=("x", "y", "z", "w", "p"), rate=100.0, seed=0):
    rng = np.random.default_rng(seed)
    folder.mkdir()
    for i in range(n):
        t = np.arange(25 + i) / rate
        x = np.sin(np.outer(t, np.arange(1, len(columns) + 1))) + 0.01 * rng.standard_normal((t.size, len(columns)))
        lines = ["time," + ",".join(columns)] + [f"{ti!r}," + ",".join(map(repr, map(float, row)))
                                                  for ti, row in zip(map(float, t), x)]
        (folder / f"trial_{i}.csv").write_text("\n".join(lines) + "\n")
    return folder


def test_learn_a_folder_of_csv_files(tmp_path, capsys):
    folder = write_trials(tmp_path / "recordings")
    assert main(["learn", str(folder), "--out", str(tmp_path / "lib"), *TINY]) == 0
    meta = json.loads((tmp_path / "lib" / "library.json").read_text())
    assert meta["obs_names"] == ["x", "y", "z", "w", "p"] and meta["sample_rate"] == 100.0
    assert meta["info"]["n_sequences"] == 5
    assert sorted(i for members in meta["members"] for i in members) == [0, 1, 2, 3, 4]
    from balero.library import TemplateLibrary

    library = TemplateLibrary.load(tmp_path / "lib")
    X, _ = library.sample(1, component=0, random_state=np.random.default_rng(0))
    assert X.shape[2] == 5
    assert "obs_dim 5" in capsys.readouterr().out


def test_learn_with_columns_and_estimated_velocities(tmp_path):
    folder = write_trials(tmp_path / "recordings", columns=("q_a", "q_b", "junk"))
    assert main(["learn", str(folder), "--out", str(tmp_path / "lib"), "--columns", "q_b,q_a",
                 "--estimate-velocities", *TINY]) == 0
    meta = json.loads((tmp_path / "lib" / "library.json").read_text())
    assert meta["obs_names"] == ["q_b", "q_a", "v_b", "v_a"]


def test_a_bad_file_is_a_one_line_error_naming_it(tmp_path, capsys):
    folder = write_trials(tmp_path / "recordings")
    text = (folder / "trial_3.csv").read_text().splitlines()
    cells = text[5].split(",")
    cells[2] = "n/a?"
    text[5] = ",".join(cells)
    (folder / "trial_3.csv").write_text("\n".join(text) + "\n")
    assert main(["learn", str(folder), "--out", str(tmp_path / "lib"), *TINY]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "trial_3.csv, row 5, column 'y': not a number: 'n/a?'" in err
    assert not (tmp_path / "lib").exists()


def test_execute_refuses_a_library_without_the_arms_columns(tmp_path, capsys):
    folder = write_trials(tmp_path / "recordings", columns=("q_sfe", "other"))
    assert main(["learn", str(folder), "--out", str(tmp_path / "lib"), *TINY]) == 0
    capsys.readouterr()
    assert main(["execute", str(tmp_path / "lib"), "--template", "0"]) == 2
    err = capsys.readouterr().err
    assert "cannot be executed on the arm" in err and "missing q_saa" in err and "not the arm's: other" in err


# --------------------------------------------------------------------------------- issue 21 at the CLI
def test_learn_says_in_one_line_what_it_loaded_before_it_learns(tmp_path, capsys):
    folder = write_trials(tmp_path / "recordings", n=4, columns=("x", "y"))
    text = (folder / "trial_2.csv").read_text().splitlines()
    text[10] = "0.093,0.5,0.5"  # row 10 at 0.093 s instead of 0.090 s: an irregular clock, resampled
    (folder / "trial_2.csv").write_text("\n".join(text) + "\n")
    assert main(["learn", str(folder), "--out", str(tmp_path / "lib"), *TINY, "--mu-refine-iter", "0"]) == 0
    out = capsys.readouterr().out.splitlines()
    loaded = [line for line in out if line.startswith("loaded ")]
    assert len(loaded) == 1 and out.index(loaded[0]) == 0, out
    line = loaded[0]
    assert f"loaded {folder}: 4 trials, {25 + 26 + 27 + 28} frames (25-28 per trial" in line
    assert "at 100 Hz, 2 columns (x, y); 1 resampled to 100 Hz (trial_2)" in line
    assert "after 3 iterations (converged" in "\n".join(out)  # --max-iter 3, no mu_t rounds: 3, not 53


def test_the_iterations_are_reported_as_their_two_phases(tmp_path, capsys):
    folder = write_trials(tmp_path / "recordings", n=4, columns=("x", "y"))
    assert main(["learn", str(folder), "--out", str(tmp_path / "lib"), *TINY, "--mu-refine-iter", "4"]) == 0
    assert "after 7 iterations (3 choosing the templates, then 4 with mu_t free)" in capsys.readouterr().out


def test_warnings_are_one_line_with_the_clis_names(tmp_path, capsys):
    folder = write_trials(tmp_path / "recordings", n=3, columns=("x", "y"))
    args = ["learn", str(folder), "--out", str(tmp_path / "lib"), "--hidden-dim", "2", "--components", "50",
            "--max-iter", "2", "--jobs", "1", "--mu-refine-iter", "0"]
    assert main(args) == 0
    err = capsys.readouterr().err
    assert "balero: warning: --components 50 exceeds the number of sequences (3)" in err, err
    assert all(line.startswith("balero: warning: ") for line in err.splitlines()), err
    assert "n_components" not in err and "warnings.warn" not in err and "\r" not in err  # not a terminal: no bars


def test_progress_bars_are_drawn_when_asked(tmp_path, capsys):
    folder = write_trials(tmp_path / "recordings", n=3, columns=("x", "y"))
    assert main(["learn", str(folder), "--out", str(tmp_path / "lib"), *TINY, "--progress"]) == 0
    assert "\r" in capsys.readouterr().err


def test_a_closed_stdout_ends_quietly(tmp_path, capsys, monkeypatch):
    import io
    import subprocess
    import sys

    folder = write_trials(tmp_path / "recordings", n=3, columns=("x", "y"))
    assert main(["learn", str(folder), "--out", str(tmp_path / "lib"), *TINY]) == 0
    capsys.readouterr()

    class ClosedPipe(io.StringIO):
        def write(self, text):
            raise BrokenPipeError(32, "Broken pipe")
    monkeypatch.setattr(sys, "stdout", ClosedPipe())
    assert main(["show", str(tmp_path / "lib")]) == 0
    assert capsys.readouterr().err == ""
    monkeypatch.undo()
    # and through a real pipe that its reader closes after 10 bytes (whether the write or the last flush meets the
    # closed pipe depends on timing; either way the exit is 0 and quiet)
    run = subprocess.run(f"'{sys.executable}' -m balero show '{tmp_path / 'lib'}' | head -c 10; "
                         "exit ${PIPESTATUS[0]}", shell=True, executable="/bin/bash", capture_output=True)
    assert (run.returncode, run.stderr) == (0, b""), run


def _defective(tmp_path, case):
    """A folder or file with one of issue 21's defects; returns (path, extra learn arguments)."""
    import os
    import zipfile

    folder = tmp_path / case
    if case in ("extra_field", "nul", "clock_jump", "dangling_link", "sample_rate", "semicolons"):
        write_trials(folder, n=3, columns=("x", "y"))
        file = folder / "trial_1.csv"
        lines = file.read_text().splitlines()
        if case == "extra_field":
            lines[1:] = [line + ",0" for line in lines[1:]]
        elif case == "nul":
            lines[-1] = lines[-1][:4] + "\x00" + lines[-1][4:]
        elif case == "clock_jump":
            lines[8:] = [f"{float(line.split(',')[0]) + 1000.0!r}," + line.split(",", 1)[1] for line in lines[8:]]
        elif case == "semicolons":
            lines = [line.replace(",", ";").replace(".", ",") for line in lines]
        file.write_text("\n".join(lines) + "\n")
        if case == "dangling_link":
            os.symlink(tmp_path / "elsewhere.csv", folder / "trial_9.csv")
        return folder, ["--sample-rate", "1e6"] if case == "sample_rate" else []
    path = tmp_path / f"{case}.{'csv' if case == 'reused_ids' else 'npz'}"
    if case == "reused_ids":
        session = "".join(f"{name},{i}.0\n" for name in "xy" for i in range(5))
        path.write_text("trial,a\n" + session + session)
    elif case == "npy_as_npz":
        np.save(tmp_path / "a.npy", np.zeros((5, 2)))
        (tmp_path / "a.npy").rename(path)
    elif case == "zip_member":
        np.savez(path, a=np.zeros((5, 2)))
        with zipfile.ZipFile(path, "a") as archive:
            archive.writestr("readme.txt", "hello")
    elif case == "no_trials":
        np.savez(path, x=np.zeros((0, 5, 2)))
    return path, []


@pytest.mark.parametrize("case, needle", [
    ("extra_field", "trial_1.csv, row 1: 4 fields, but the header row names 3 columns"),
    ("nul", "trial_1.csv, row 26, column"),
    ("clock_jump", "trial_1.csv, row 8, column 'time': a step of 1000.01 s"),
    ("sample_rate", "trial_0.csv, trial 'trial_0': resampling its 25 rows to 1e+06 Hz"),
    ("dangling_link", "trial_9.csv: a link that does not resolve"),
    ("reused_ids", "reused_ids.csv, row 11, column 'trial': trial 'x' again"),
    ("npy_as_npz", "npy_as_npz.npz: not a readable .npz file: it is a single .npy array"),
    ("zip_member", "zip_member.npz: member 'readme.txt' is not a numpy array"),
    ("no_trials", "no_trials.npz, array 'x': shape (0, 5, 2) holds no trials"),
])
def test_defective_files_are_refused_in_one_line_naming_the_file(tmp_path, capsys, case, needle):
    path, extra = _defective(tmp_path, case)
    assert main(["learn", str(path), "--out", str(tmp_path / "lib"), *TINY, *extra]) == 2
    err = capsys.readouterr().err
    assert err.startswith("balero: error: ") and err.count("\n") == 1 and needle in err, err
    assert not (tmp_path / "lib").exists()


def test_a_semicolon_file_with_decimal_commas_learns_as_the_comma_file(tmp_path, capsys):
    path, _ = _defective(tmp_path, "semicolons")
    assert main(["learn", str(path), "--out", str(tmp_path / "lib"), *TINY]) == 0
    assert "3 trials, 78 frames (25-27 per trial, 0.25-0.27 s) at 100 Hz, 2 columns (x, y)" in capsys.readouterr().out
