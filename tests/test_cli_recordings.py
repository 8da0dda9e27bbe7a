"""`balero learn` on plain recordings: a folder of CSV files learns one library over all its trials, with as many
dimensions as the files have; bad files and arm-less libraries are refused in one line."""

import json

import numpy as np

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
