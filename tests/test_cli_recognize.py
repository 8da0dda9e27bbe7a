"""`balero recognize LIBRARY RECORDING`: the posterior after every tenth of a recording, equal to the batch
posterior of those prefixes; bad trials are a one-line error."""

import re

import numpy as np
from test_cli_recordings import TINY, write_trials

from balero.cli import main


def test_recognize_prints_the_posterior_after_each_tenth(tmp_path, capsys):
    folder = write_trials(tmp_path / "recordings")
    assert main(["learn", str(folder), "--out", str(tmp_path / "lib"), *TINY]) == 0
    capsys.readouterr()
    assert main(["recognize", str(tmp_path / "lib"), str(folder), "--trial", "3", "--top", "1"]) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    assert lines[0].startswith("trial_3: 28 frames (0.28 s) at 100 Hz")
    rows, ended = lines[1:-1], lines[-1]
    assert [int(r.split("%")[0]) for r in rows] == list(range(10, 101, 10))
    from balero.library import TemplateLibrary
    from balero.recordings import load_recordings

    model = TemplateLibrary.load(tmp_path / "lib").model
    x = load_recordings(folder, sample_rate=100.0).sequences[3]
    for row in rows:  # the shape laws' posterior of the prefix, its duration unknown
        frames = int(re.search(r"\(\s*(\d+) frames", row).group(1))
        k, p = re.search(r"T(\d+) ([0-9.]+)$", row).groups()
        batch = model.recognize_proba([x[:frames]], ended=False)[0]
        assert int(k) == int(np.argmax(batch)) and float(p) == round(batch.max(), 3)
    k, p = re.search(r"^ended \(28 frames .*\): T(\d+) ([0-9.]+)$", ended).groups()
    batch = model.recognize_proba([x])[0]
    assert int(k) == int(np.argmax(batch)) and float(p) == round(batch.max(), 3)


def test_recognize_under_the_lgssms_is_the_batch_posterior_of_each_prefix(tmp_path, capsys):
    folder = write_trials(tmp_path / "recordings")
    assert main(["learn", str(folder), "--out", str(tmp_path / "lib"), *TINY]) == 0
    capsys.readouterr()
    assert main(["recognize", str(tmp_path / "lib"), str(folder), "--trial", "3", "--top", "1", "--law", "lgssm"]) == 0
    rows = capsys.readouterr().out.strip().splitlines()[1:]
    from balero.library import TemplateLibrary
    from balero.recordings import load_recordings

    model = TemplateLibrary.load(tmp_path / "lib").model
    x = load_recordings(folder, sample_rate=100.0).sequences[3]
    assert len(rows) == 10
    for row in rows:
        frames = int(re.search(r"\(\s*(\d+) frames", row).group(1))
        k, p = re.search(r"T(\d+) ([0-9.]+)$", row).groups()
        batch = model.predict_proba([x[:frames]])[0]
        assert int(k) == int(np.argmax(batch)) and float(p) == round(batch.max(), 3)


def test_recognize_refuses_a_trial_that_is_not_there(tmp_path, capsys):
    folder = write_trials(tmp_path / "recordings")
    assert main(["learn", str(folder), "--out", str(tmp_path / "lib"), *TINY]) == 0
    capsys.readouterr()
    assert main(["recognize", str(tmp_path / "lib"), str(folder), "--trial", "9"]) == 2
    assert "--trial 9:" in capsys.readouterr().err
    assert main(["recognize", str(tmp_path / "lib"), str(tmp_path / "nothing")]) == 2
