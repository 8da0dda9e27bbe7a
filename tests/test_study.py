"""The study end to end on a tiny dataset: learn, score, execute in Drake, report; plus its diagnosis rule."""

import json
from dataclasses import dataclass

import numpy as np
import pytest

from balero.study import StudyConfig, diagnose, run_study


@dataclass
class TinyDataset:
    sequences: list
    labels: np.ndarray
    style_names: list
    sample_rate: float
    cup_paths: list


def _tiny_dataset():
    """Two 'styles': scripted catches with varied launch speed, and a slow sway of the held posture."""
    from balero.sim import scripted_catch

    rng = np.random.default_rng(0)
    sequences, labels = [], []
    for speed, back in [(3.5, 0.64), (3.6, 0.66), (3.7, 0.68), (3.6, 0.65)]:
        t, q = scripted_catch(launch_speed=speed, return_time=back)
        sequences.append(np.hstack([q, np.gradient(q, t, axis=0)]))
        labels.append(0)
    t = np.arange(len(sequences[0])) / 200.0
    for _ in range(4):
        q = q[:1] + 0.05 * np.sin(2 * np.pi * rng.uniform(0.4, 0.6) * t)[:, None] * rng.normal(size=7)
        sequences.append(np.hstack([q, np.gradient(q, t, axis=0)]))
        labels.append(1)
    cup_paths = [np.cumsum(0.001 * rng.normal(size=(len(s), 3)), axis=0) for s in sequences]
    return TinyDataset(sequences, np.array(labels), ["catch", "sway"], 200.0, cup_paths)


@pytest.fixture(scope="module")
def tiny_report(tmp_path_factory):
    out = tmp_path_factory.mktemp("study")
    config = StudyConfig(out=str(out), hidden_dim=4, n_components=(3, 4), max_iter=15, n_rollouts=2,
                         n_member_replays=1, jobs=2, replays=True, progress=False)
    return run_study(config, dataset=_tiny_dataset()), out


def test_report_has_every_promised_field(tiny_report):
    report, out = tiny_report
    on_disk = json.loads((out / "report.json").read_text())
    assert on_disk == json.loads(json.dumps(report))
    for key in ("n_templates", "ari", "nmi", "templates", "timings", "catch_rate_with_correction_mean",
                "catch_rate_without_correction_mean", "bars", "restarts"):
        assert key in report
    for key in ("homogeneity", "completeness"):
        assert 0.0 <= report[key] <= 1.0
    assert f"completeness {report['completeness']:.3f}" in (out / "summary.md").read_text()
    assert len(report["restarts"]) == 2 and {r["n_components"] for r in report["restarts"]} == {3, 4}
    assert len(report["templates"]) == report["n_templates"] >= 1
    assert sum(t["members"] for t in report["templates"]) == 8
    for t in report["templates"]:
        assert t["n_rollouts"] == 2
        for key in ("recognition_rate", "catch_rate_with_correction", "catch_rate_without_correction"):
            assert 0.0 <= t[key] <= 1.0
        assert t["diagnosis"]
        # a miss is measured, and a caught ball came within the cup
        assert 0.0 <= t["closest_ball_cup_distance_median_m"] < 2.0
        if t["catch_rate_with_correction"] > 0.5:
            assert t["closest_ball_cup_distance_median_m"] < 0.03
        # the executed movements are catch-conditioned; the paper's plain samples are reported beside them
        assert t["generation"] == "catch-conditioned"
        assert t["paper_sampling"]["n_rollouts"] == 2
        assert 0.0 <= t["paper_sampling"]["catch_rate_with_correction"] <= 1.0
        cond = t["conditioning"]
        assert 0.0 <= cond["predicted_catch_rate"] <= 1.0 and cond["forward_rollouts_median"] > 0
        if cond["predicted_catch_rate"] < 1.0 and t["catch_rate_with_correction"] < 0.8:
            assert "predicted to catch" in t["diagnosis"]
        # the same draws open loop and re-planned, in each world, and the paper's draws re-planned
        replanning = t["replanning"]
        assert replanning["n_rollouts"] == 2 and replanning["paper"]["n_rollouts"] == 2
        # a paper draw refused open loop for a joint limit is repaired re-planned, never the other way round
        assert 0 <= replanning["paper"]["limit_repairs"] <= replanning["paper"]["refused_open_loop"] <= 2
        assert replanning["noise_change_norm_median"] >= 0.0 or np.isnan(replanning["noise_change_norm_median"])
        for rate in (replanning["open_loop_catch_rate"], replanning["replanned_catch_rate"],
                     replanning["replanned_without_correction_catch_rate"],
                     replanning["noisy_sensor_wrong_arm"]["replanned_catch_rate"],
                     replanning["push"]["open_loop_catch_rate"], replanning["paper"]["replanned_catch_rate"]):
            assert 0.0 <= rate <= 1.0
        # the open-loop episodes of the study's own conditioned movements are the same episodes
        assert replanning["open_loop_catch_rate"] == t["catch_rate_with_correction"]
        if replanning["refused"] < 2:
            assert replanning["eps_norm_prior_median"] == pytest.approx(np.sqrt(4 - 2 / 3))
            assert replanning["eps_norm_replanned_median"] > 0 and replanning["update_seconds_max"] > 0
    assert report["generation"] == "catch-conditioned"
    assert 0.0 <= report["replanning"]["replanned_catch_rate_mean"] <= 1.0
    assert "replanned_catch_rate_at_least_0.95" in report["bars"]
    assert 0.0 <= report["paper_sampling_catch_rate_with_correction_mean"] <= 1.0
    summary = (out / "summary.md").read_text()
    assert "closest cm" in summary and "paper sampling" in summary and "Re-planned from the ball seen" in summary
    assert {"load", "learn", "generate", "execute", "report", "total"} <= set(report["timings"])


def test_outputs_are_written(tiny_report):
    report, out = tiny_report
    assert (out / "library" / "library.json").exists()
    summary = (out / "summary.md").read_text()
    assert summary.count("\n| T") == 2 * report["n_templates"]  # the templates' table, and the re-planning one
    restart_rows = [line for line in summary.splitlines() if line.startswith("| ") and line.endswith(" |")
                    and line.split("|")[1].strip().strip("*") in {"3", "4"}]
    assert len(restart_rows) == 2 and sum("**" in row for row in restart_rows) == 1
    for rel in report["figures"].values():
        assert (out / rel).stat().st_size > 5_000
    for t in report["templates"]:
        replay = out / t["replay"]
        page = replay.read_text()
        assert replay.stat().st_size > 100_000 and "animation" in page.lower()
        # captioned with what it shows, the re-planned movement (the outcome is the replayed episode's own)
        assert f"template {t['template']}, catch-conditioned sample, re-planned from the ball seen: " in page
        assert "correction active" in page


def test_a_saved_library_reproduces_the_study_labels(tiny_report):
    from balero.library import TemplateLibrary

    report, out = tiny_report
    library = TemplateLibrary.load(out / "library")
    labels = library.model.predict(_tiny_dataset().sequences)
    for t in report["templates"]:
        assert sorted(np.flatnonzero(labels == t["template"]).tolist()) == t["member_indices"]


def _rollout(caught, error=0.01, distance=0.01):
    return {"caught": caught, "max_tracking_error": error, "min_ball_cup_distance": distance}


def test_diagnosis_names_the_cause():
    good = [_rollout(True)] * 9 + [_rollout(False)]
    assert diagnose(good, _rollout(True), [], 0.9) == "meets the bar"
    noisy = [_rollout(True)] * 3 + [_rollout(False)] * 7
    assert "sampling noise" in diagnose(noisy, _rollout(True), [_rollout(True)], 0.3)
    assert "the template itself" in diagnose(noisy, _rollout(False, distance=0.07), [_rollout(True)], 0.3)
    shaky = [_rollout(True, 0.01)] * 3 + [_rollout(False, 0.2)] * 7
    assert "tracking" in diagnose(shaky, _rollout(False), [], 0.3)
    assert "replayed member" in diagnose(noisy, _rollout(False), [_rollout(False)], 0.3)
    from balero.evaluation import Spread

    assert "too large" in diagnose(noisy, _rollout(True), [], 0.3, Spread(0.4, 0.1, 0.01))
    assert "coordinated" in diagnose(noisy, _rollout(True), [], 0.3, Spread(0.12, 0.1, 0.01))
    assert "members' average to 0.010 rad" in diagnose(noisy, _rollout(False), [], 0.3, Spread(0.12, 0.1, 0.01))


def test_diagnosis_of_catch_conditioned_rollouts():
    def info(predicted, miss=0.0):
        return {"predicted_catch": predicted, "predicted_miss_distance": miss}

    rollouts = [_rollout(True)] * 2 + [_rollout(False)] * 2
    why = diagnose(rollouts, None, [], 0.5, conditioning=[info(True)] * 3 + [info(False, 0.05)])
    assert "no movement predicted to catch for 1/4" in why and "5.0 cm" in why
    assert "1 of 3 predicted catches missed in Drake" in why
    assert diagnose(rollouts, None, [], 0.9, conditioning=[info(True)] * 4) == "meets the bar"
    tilted = diagnose(rollouts, None, [], 0.5, conditioning=[info(True)] * 2 + [info(False, 0.03),
                                                                                  info(False, float("nan"))])
    assert "median best near miss 3.0 cm; 1 into a cup tilted too far" in tilted
    only_tilted = diagnose(rollouts, None, [], 0.5, conditioning=[info(True)] * 3 + [info(False, float("nan"))])
    assert "no near miss measured; 1 into a cup tilted too far" in only_tilted


def test_a_solver_failure_counts_as_a_miss_with_its_reason(monkeypatch):
    import balero.sim
    from balero.study import run_episode

    def failing(*args, **kwargs):
        raise RuntimeError("Call to Solve() failed: factorization not ready.\nmore")

    monkeypatch.setattr(balero.sim, "simulate_episode", failing)
    out = run_episode((np.arange(10) / 200.0, np.zeros((10, 14)), True, 0, None))
    assert out["caught"] is False and out["error"].startswith("Call to Solve() failed")
    assert "contact solver failed" in diagnose([out, _rollout_ok()], None, [], 0.0)


def _rollout_ok():
    return {**_rollout(True), "error": None}


def test_a_study_can_execute_a_saved_library_without_learning(tiny_report, tmp_path):
    report, out = tiny_report
    config = StudyConfig(out=str(tmp_path), library=str(out / "library"), n_rollouts=1, n_member_replays=0,
                         jobs=1, replays=False, progress=False, catch_conditioning=False)
    again = run_study(config, dataset=_tiny_dataset())
    assert again["n_templates"] == report["n_templates"] and again["ari"] == report["ari"]
    assert [t["member_indices"] for t in again["templates"]] == [t["member_indices"] for t in report["templates"]]
    assert again["lower_bound"] == report["lower_bound"]  # the same model, not a new fit
    # without conditioning, the executed movements are the paper's samples and no search is reported
    assert again["generation"] == "paper" and all(t["conditioning"] is None for t in again["templates"])
    assert again["paper_sampling_catch_rate_with_correction_mean"] == again["catch_rate_with_correction_mean"]


def test_bad_conditioning_options_are_refused_before_any_work(tmp_path):
    for options, message in [({"popsize": 0}, "popsize"), ({"no_such_option": 1}, "no_such_option")]:
        with pytest.raises(ValueError, match=message):
            run_study(StudyConfig(out=str(tmp_path / "out"), conditioning=options, progress=False),
                      dataset=_tiny_dataset())
        assert not (tmp_path / "out").exists()


def test_condition_movements_is_reproducible_and_accepts_list_options(tiny_report):
    from balero.study import condition_movements

    _, out = tiny_report
    options = {"noise_scales": [1.0], "max_generations": 2, "popsize": 6}
    a, infos, plans = condition_movements(out / "library", 1, 2, seed=3, options=options, jobs=1, progress=False)
    b, _, _ = condition_movements(out / "library", 1, 2, seed=3, options=options, jobs=1, progress=False)
    assert len(a) == 1 and len(a[0]) == 2 and a[0][0].shape[1] == 14
    np.testing.assert_array_equal(a[0][0], b[0][0])
    assert not np.array_equal(a[0][0], a[0][1])
    assert all(i["noise_scale"] == 1.0 and i["rollouts"] > 0 for i in infos[0])
    # what a re-planner starts from is the same movement, split by its linear structure
    from balero.conditioning import TemplateCatchSampler
    from balero.library import TemplateLibrary

    library = TemplateLibrary.load(out / "library")
    sampler = TemplateCatchSampler(library.model, 0, sample_rate=library.sample_rate)
    for movement, plan in zip(a[0], plans[0]):
        G = sampler.sampler_of(plan["component"]).G
        np.testing.assert_allclose(plan["base"] + np.einsum("h,htv->tv", plan["eps"], G), movement, atol=1e-9)


def test_the_summary_marks_the_kept_restart_and_its_time():
    from balero.study import restarts_table

    restarts = [dict(n_components=20, init="kmeans", n_templates=11, selection_bound=5.0, lower_bound=9.0, n_iter=200,
                     seconds=413.2),
                dict(n_components=50, init="kmeans", n_templates=19, selection_bound=4.0, lower_bound=10.0, n_iter=200),
                dict(n_components=30, init="random", n_templates=4, selection_bound=3.0, lower_bound=3.0, n_iter=150,
                     seconds=200.0, refined=False)]
    table = restarts_table(restarts)
    rows = table[table.index("|---|---|---|---|---|---|---|") + 1:-1]
    assert rows[0].startswith("| **20** | kmeans | 11 | **5.0** | 9.0 | 200 | 413 |")  # the selection bound decides
    assert rows[1] == "| 50 | kmeans | 19 | 4.0 | 10.0 | 200 | - |"  # a library saved before restarts were timed
    assert rows[2] == "| 30 | random | 4 | 3.0 | - (not refined) | 150 | 200 |"
    assert restarts_table([]) == []
