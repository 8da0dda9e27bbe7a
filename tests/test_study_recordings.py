"""`balero run --data` on plain recordings: with the arm's 14 columns the study runs (no labels: no agreement
scores); without them it is refused before any learning, saying which columns are missing."""

import json

import numpy as np
import pytest

from balero.cli import main
from balero.library import JOINT_NAMES


def write_angle_csvs(folder, label=None):
    """Five scripted catches as CSV files of time and the 7 angles (no velocities), 200 Hz."""
    from balero.sim import scripted_catch

    folder.mkdir()
    for i, (speed, back) in enumerate([(3.7, 0.68), (3.8, 0.70), (3.9, 0.71), (3.8, 0.69), (3.75, 0.70)]):
        t, q = scripted_catch(launch_speed=speed, return_time=back)
        header = ["time"] + [f"q_{j}" for j in JOINT_NAMES] + (["label"] if label else [])
        rows = [[repr(float(ti))] + [repr(float(v)) for v in row] + ([label[i]] if label else [])
                for ti, row in zip(t, q)]
        (folder / f"catch_{i}.csv").write_text("\n".join(",".join(r) for r in [header] + rows) + "\n")
    return folder


@pytest.mark.parametrize("labelled", [False, True], ids=["no labels", "labels"])
def test_the_study_runs_on_csv_angles(tmp_path, labelled):
    from balero.study import StudyConfig, run_study

    folder = write_angle_csvs(tmp_path / "catches", label=["high", "low", "high", "low", "high"] if labelled else None)
    config = StudyConfig(data=str(folder), out=str(tmp_path / "out"), hidden_dim=2, n_components=(2,), max_iter=3,
                         n_rollouts=1, n_member_replays=0, catch_conditioning=False, replays=False, jobs=1,
                         progress=False, recordings={"estimate_velocities": True},
                         learner_options={"mu_refine_iter": 2})
    report = run_study(config)
    assert report["data"]["n_sequences"] == 5 and report["templates"]
    summary = (tmp_path / "out" / "summary.md").read_text()
    if labelled:
        assert report["n_styles"] == 2 and -1 <= report["ari"] <= 1 and "ari_at_least_0.9" in report["bars"]
        assert report["data"]["style_names"] == ["high", "low"] and "Styles (rows)" in summary
    else:
        assert report["ari"] is None and report["confusion"] is None and "ari_at_least_0.9" not in report["bars"]
        assert "no labels" in summary and "Styles (rows)" not in summary
    assert (tmp_path / "out" / "figures" / "template_cup_paths.png").exists()
    saved = json.loads((tmp_path / "out" / "library" / "library.json").read_text())
    assert saved["obs_names"][7:] == [f"v_{j}" for j in JOINT_NAMES]


def test_the_study_refuses_recordings_without_the_arms_columns(tmp_path, capsys):
    folder = write_angle_csvs(tmp_path / "catches")
    assert main(["run", "--data", str(folder), "--out", str(tmp_path / "out")]) == 2  # the 7 angles only
    err = capsys.readouterr().err
    assert "the study executes templates on balero's arm" in err and "missing v_sfe" in err
    assert "--estimate-velocities" in err and not (tmp_path / "out" / "library").exists()


def test_recording_options_do_not_apply_to_the_shipped_dataset():
    from balero.study import load_dataset

    with pytest.raises(ValueError, match="apply to --data"):
        load_dataset(None, columns=["q_sfe"], sample_rate=None, estimate_velocities=False)
