"""The command line: every sub-command has --help; bad arguments and files fail with a clear, short error."""

import subprocess
import sys

import pytest

from balero.cli import main

SUBCOMMANDS = ["run", "learn", "execute", "show", "recut", "recognize", "demos"]


@pytest.mark.parametrize("command", SUBCOMMANDS)
def test_every_subcommand_has_help(command, capsys):
    with pytest.raises(SystemExit) as exit_info:
        main([command, "--help"])
    assert exit_info.value.code == 0
    assert f"usage: balero {command}" in capsys.readouterr().out


def test_python_dash_m_balero_runs_the_same_cli():
    proc = subprocess.run([sys.executable, "-m", "balero", "--help"], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0
    assert all(c in proc.stdout for c in SUBCOMMANDS)


def test_missing_library_is_a_one_line_error(tmp_path, capsys):
    assert main(["show", str(tmp_path / "nope")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("balero: error: no template library at") and err.count("\n") == 1


def test_a_file_that_is_not_a_library_is_refused(tmp_path, capsys):
    (tmp_path / "lib").mkdir()
    (tmp_path / "lib" / "library.json").write_text("{not json")
    assert main(["show", str(tmp_path / "lib")]) == 2
    assert "corrupt" in capsys.readouterr().err


def test_missing_dataset_is_refused_before_any_work(tmp_path, capsys):
    assert main(["learn", str(tmp_path / "missing.npz"), "--out", str(tmp_path / "lib")]) == 2
    assert "no dataset at" in capsys.readouterr().err
    assert not (tmp_path / "lib").exists()


def test_non_positive_sizes_are_argument_errors(capsys):
    with pytest.raises(SystemExit) as exit_info:
        main(["learn", "default", "--out", "x", "--hidden-dim", "0"])
    assert exit_info.value.code == 2
    assert "must be a positive integer" in capsys.readouterr().err


def test_no_command_is_an_argument_error():
    with pytest.raises(SystemExit) as exit_info:
        main([])
    assert exit_info.value.code == 2


def test_execute_a_catch_conditioned_movement(tmp_path, capsys):
    import numpy as np

    from balero.learn import BayesianLGSSMMixture
    from balero.library import TemplateLibrary
    from balero.sim import scripted_catch

    sequences = []
    for speed, back in [(3.7, 0.68), (3.8, 0.70), (3.9, 0.71), (3.8, 0.69), (3.75, 0.70)]:
        t, q = scripted_catch(launch_speed=speed, return_time=back)
        sequences.append(np.hstack([q, np.gradient(q, t, axis=0)]))
    model = BayesianLGSSMMixture(n_components=1, hidden_dim=6, max_iter=30, random_state=0, verbose=0)
    TemplateLibrary.from_fit(model.fit(sequences), sequences).save(tmp_path / "lib")
    assert main(["execute", str(tmp_path / "lib"), "--template", "0", "--catch-conditioned",
                 "--no-correction"]) == 0
    out = capsys.readouterr().out
    assert "a catch predicted" in out and "CAUGHT" in out
    with pytest.raises(SystemExit):  # a mean movement cannot also be conditioned
        main(["execute", str(tmp_path / "lib"), "--template", "0", "--catch-conditioned", "--mean"])
    # re-planned from the ball it sees, through a noisy sensor, with a wrong model of the arm
    assert main(["execute", str(tmp_path / "lib"), "--template", "0", "--catch-conditioned", "--replan",
                 "--noisy-sensor", "--arm-mass-scale", "1.05"]) == 0
    out = capsys.readouterr().out
    assert "re-planned" in out and "noisy sensor" in out and "x1.05" in out and "|eps|" in out and "state noise" in out
    assert main(["execute", str(tmp_path / "lib"), "--template", "0", "--noisy-sensor"]) == 2
    assert "give --replan" in capsys.readouterr().err


def test_learn_can_start_from_the_datasets_labels(tmp_path, capsys):
    import numpy as np

    from balero import demos
    from balero.library import TemplateLibrary

    data = demos.load_default()
    pick = np.concatenate([np.nonzero(data.labels == style)[0][:3] for style in (0, 1)])
    demos.save(data.subset(pick), tmp_path / "six.npz")
    args = ["learn", str(tmp_path / "six.npz"), "--out", str(tmp_path / "lib"), "--hidden-dim", "3",
            "--max-iter", "3", "--jobs", "1", "--init-from-labels"]
    assert main(args + ["--components", "3"]) == 0
    restarts = TemplateLibrary.load(tmp_path / "lib").info["restarts"]
    assert [r["init"] for r in restarts] == ["labels"]
    capsys.readouterr()
    assert main(args + ["--components", "1", "--out", str(tmp_path / "lib1")]) == 2  # labels 0 and 1 need 2
    assert "--init-from-labels labels go up to 1, but --components 1 has" in capsys.readouterr().err  # the CLI's names


def test_merge_moves_must_not_be_negative(capsys):
    with pytest.raises(SystemExit):
        main(["learn", "default", "--out", "x", "--merge-moves", "-1"])
    assert "must be an integer >= 0" in capsys.readouterr().err


def _learn_on_two_styles(tmp_path, per_style, *extra):
    """``balero learn`` arguments for a tiny fit on ``per_style`` trials of styles 0 and 1 (saved to a dataset
    file in ``tmp_path``), with ``extra`` arguments last; also the demonstrations and the trials picked."""
    import numpy as np

    from balero import demos

    data = demos.load_default()
    pick = np.concatenate([np.nonzero(data.labels == style)[0][:per_style] for style in (0, 1)])
    demos.save(data.subset(pick), tmp_path / "two_styles.npz")
    args = ["learn", str(tmp_path / "two_styles.npz"), "--out", str(tmp_path / "lib"), "--hidden-dim", "3",
            "--max-iter", "3", "--jobs", "1", "--components", "2", *extra]
    return args, data, pick


def test_learn_with_the_phase_learner_saves_a_phase_library(tmp_path, capsys):
    from balero.library import TemplateLibrary

    args, data, pick = _learn_on_two_styles(tmp_path, 3, "--learner", "phase")
    assert main(args) == 0
    library = TemplateLibrary.load(tmp_path / "lib")
    assert library.model.time_base == "phase" and library.model.duration_law_ is not None
    assert library.info["learner"] == "phase"
    lengths = [len(data.sequences[i]) for i in pick]
    assert min(lengths) <= library.model.n_timesteps_.min() <= max(lengths)
    # the study passes the arm's v_<j> columns, so phase velocities are per movement (docs/math.md §15.4)
    assert library.model.velocity_columns == list(range(7, 14))
    with pytest.raises(SystemExit):
        main(["learn", "default", "--out", str(tmp_path / "x"), "--learner", "nope"])


def test_learn_takes_a_likelihood_power_and_refuses_one_outside_zero_one(tmp_path, capsys):
    from balero.library import TemplateLibrary

    args, _, _ = _learn_on_two_styles(tmp_path, 2, "--likelihood-power", "0.3")
    assert main(args) == 0
    assert TemplateLibrary.load(tmp_path / "lib").model.likelihood_power == 0.3
    for bad in ("0", "1.5", "x"):
        with pytest.raises(SystemExit):
            main(args[:-1] + [bad])
    assert "(0, 1]" in capsys.readouterr().err


def test_templates_k_is_honoured_and_the_tree_is_shown_and_recut(tmp_path, capsys):
    from balero.library import TemplateLibrary

    args, _, _ = _learn_on_two_styles(tmp_path, 3, "--templates", "1")
    args[args.index("--components") + 1] = "4"
    assert main(args) == 0
    library = TemplateLibrary.load(tmp_path / "lib")
    assert library.n_templates == 1 and library.model.n_components_ >= 1
    assert sum(len(m) for m in library.members) == 6
    capsys.readouterr()
    assert main(["show", str(tmp_path / "lib"), "--tree"]) == 0
    out = capsys.readouterr().out
    assert "1 templates of" in out and ("merge tree" in out)
    K = library.model.n_components_
    assert main(["recut", str(tmp_path / "lib"), "--templates", str(K), "--out", str(tmp_path / "recut")]) == 0
    recut = TemplateLibrary.load(tmp_path / "recut")
    assert recut.n_templates == K and recut.model.n_components_ == K
    assert sorted(i for m in recut.members for i in m) == sorted(i for m in library.members for i in m)
    assert main(["recut", str(tmp_path / "lib"), "--templates", str(K + 1), "--out", str(tmp_path / "r2")]) == 2
    assert "n_templates must be an integer in 1.." in capsys.readouterr().err
    assert not (tmp_path / "r2").exists()


@pytest.mark.parametrize("bad", ["0", "3:2", "x", "1:2:3", "-1"])
def test_templates_must_be_a_count_or_a_range(bad, capsys):
    with pytest.raises(SystemExit):
        main(["learn", "default", "--out", "x", "--templates", bad])
    assert "--templates" in capsys.readouterr().err
