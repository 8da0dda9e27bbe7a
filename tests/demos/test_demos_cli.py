"""``balero demos``: argument handling, describe, figures."""

import argparse

import pytest

from balero.demos import cli, dataset, figures


def _args(*argv):
    parser = argparse.ArgumentParser()
    cli.add_arguments(parser)
    return parser.parse_args(list(argv))


def test_describe_the_shipped_dataset(capsys):
    assert cli.run(_args("--describe")) == 0
    out = capsys.readouterr().out
    assert "Balero demonstrations at 200 Hz" in out and "C9 forward-back level" in out


def test_bad_arguments_are_refused(capsys):
    assert cli.run(_args("--styles", "9", "--out", "x.npz")) == 2
    assert "--styles must be in 0..8" in capsys.readouterr().err
    assert cli.run(_args()) == 2
    assert "nothing to do" in capsys.readouterr().err
    assert cli.run(_args("--describe", "--data", "/nonexistent.npz")) == 2


def test_figures_are_drawn(tmp_path):
    data = dataset.load_default()
    small = data.subset([i for k in range(9) for i in list((data.labels == k).nonzero()[0][:2])])
    fig = figures.plot_cup_paths(small, path=str(tmp_path / "cups.png"))
    assert len(fig.axes) == 9 and (tmp_path / "cups.png").stat().st_size > 10_000
    fig = figures.plot_trials(small, label=3, path=str(tmp_path / "c4.png"))
    assert len(fig.axes) == 14
    with pytest.raises(ValueError, match="need 2"):
        figures.plot_trials(small.subset([0]), label=int(small.labels[0]))


def test_a_partial_nominal_search_keeps_the_other_styles_and_their_provenance(tmp_path, monkeypatch, capsys):
    from balero.demos import search, styles

    shipped, shipped_info = styles.load_nominals()
    searched = styles.appendix_a_nominal(2)
    fake_info = {"source": "a partial search, seed 7", "scores": {"2": {"cost": 0.5}}}
    monkeypatch.setattr(search, "search_all", lambda labels, **kw: ({2: searched}, fake_info))
    out = tmp_path / "nominals.json"
    for _ in range(2):  # into the shipped set (no file yet), then into the file it wrote
        assert cli.main(["--search-nominals", "--styles", "2", "--out", str(out), "--no-progress"]) == 0
        nominals, info = styles.load_nominals(str(out))
        assert nominals[2].to_json() == searched.to_json()
        assert all(nominals[k].to_json() == shipped[k].to_json() for k in shipped if k != 2)
        assert info["source"] == shipped_info["source"]  # the other eight were not made by this search
        assert info["sources"] == {"2": "a partial search, seed 7"}
        assert info["scores"]["2"] == {"cost": 0.5} and info["scores"]["0"] == shipped_info["scores"]["0"]
