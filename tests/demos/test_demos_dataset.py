"""The dataset container and file format: round trip, validation, refusal of damaged files."""

import numpy as np
import pytest

from balero.demos import dataset, styles


def _tiny(n=5, T=40, seed=0):
    rng = np.random.default_rng(seed)
    seqs = [rng.standard_normal((T + i, 14)) for i in range(n)]
    return dataset.Demonstrations(
        sequences=seqs, labels=np.arange(n) % 9, style_names=styles.STYLE_NAMES, sample_rate=200.0,
        cup_paths=[rng.standard_normal((len(s), 3)) for s in seqs],
        ball_paths=[rng.standard_normal((len(s), 3)) for s in seqs],
        commanded=[(np.linspace(0, 1, 11), rng.standard_normal((11, 7))) for _ in seqs],
        metadata={"window_start": rng.uniform(size=n), "catch_time": rng.uniform(size=n),
                  "onset_time": rng.uniform(size=n), "seed": np.arange(n), "gains": rng.uniform(size=(n, 3))},
        info={"seed": 3})


def test_round_trip(tmp_path):
    data = _tiny()
    path = tmp_path / "d.npz"
    dataset.save(data, path)
    back = dataset.load(path)
    assert len(back) == len(data) and back.style_names == list(styles.STYLE_NAMES)
    np.testing.assert_array_equal(back.labels, data.labels)
    for a, b in zip(back.sequences, data.sequences):
        np.testing.assert_allclose(a, b, rtol=1e-6, atol=1e-6)  # float32 storage
    for (ta, qa), (tb, qb) in zip(back.commanded, data.commanded):
        np.testing.assert_array_equal(ta, tb)
        np.testing.assert_array_equal(qa, qb)  # float64: a replay is exact
    np.testing.assert_array_equal(back.metadata["gains"], data.metadata["gains"])
    assert back.info == {"seed": 3}
    assert not list(tmp_path.glob("*.tmp"))  # atomic write left nothing behind


def test_damaged_files_are_refused(tmp_path):
    path = tmp_path / "d.npz"
    dataset.save(_tiny(), path)
    raw = path.read_bytes()
    (tmp_path / "trunc.npz").write_bytes(raw[: len(raw) // 2])
    with pytest.raises(ValueError, match="truncated or damaged"):
        dataset.load(tmp_path / "trunc.npz")
    (tmp_path / "junk.npz").write_bytes(b"not a zip at all")
    with pytest.raises(ValueError, match="not a readable"):
        dataset.load(tmp_path / "junk.npz")
    with pytest.raises(FileNotFoundError):
        dataset.load(tmp_path / "missing.npz")


def test_tampered_contents_and_versions_are_refused(tmp_path):
    path = tmp_path / "d.npz"
    dataset.save(_tiny(), path)
    with np.load(path) as f:
        arrays = {k: f[k] for k in f.files}
    bad = dict(arrays, labels=arrays["labels"][::-1].copy())
    np.savez_compressed(tmp_path / "tampered.npz", **bad)
    with pytest.raises(ValueError, match="checksum"):
        dataset.load(tmp_path / "tampered.npz")
    np.savez_compressed(tmp_path / "v2.npz", **dict(arrays, version=np.array(2)))
    with pytest.raises(ValueError, match="version 2"):
        dataset.load(tmp_path / "v2.npz")
    np.savez_compressed(tmp_path / "other.npz", **dict(arrays, format=np.array("something.else")))
    with pytest.raises(ValueError, match="not a balero demonstrations dataset"):
        dataset.load(tmp_path / "other.npz")


def test_validation_names_the_problem():
    data = _tiny()
    with pytest.raises(ValueError, match="sequence 2 has shape .*expected \\(T, 14\\)"):
        dataset.Demonstrations(**{**vars(data), "sequences": [s if i != 2 else s[:, :12]
                                                              for i, s in enumerate(data.sequences)]})
    with pytest.raises(ValueError, match="labels must be in 0..8"):
        dataset.Demonstrations(**{**vars(data), "labels": np.full(5, 9)})
    with pytest.raises(ValueError, match="metadata lacks 'catch_time'"):
        meta = dict(data.metadata)
        del meta["catch_time"]
        dataset.Demonstrations(**{**vars(data), "metadata": meta})
    with pytest.raises(ValueError, match="commanded trajectory 0"):
        dataset.Demonstrations(**{**vars(data), "commanded": [(np.zeros(3), np.zeros((3, 7)))] * 5})


def test_subset_keeps_everything_aligned():
    data = _tiny()
    sub = data.subset([3, 1])
    np.testing.assert_array_equal(sub.labels, data.labels[[3, 1]])
    np.testing.assert_array_equal(sub.sequences[0], data.sequences[3])
    np.testing.assert_array_equal(sub.metadata["seed"], [3, 1])


def test_concatenate_joins_and_pads():
    a, b = _tiny(3, seed=1), _tiny(2, seed=2)
    b.metadata["gains"] = np.ones((2, 5))
    joined = dataset.concatenate([a, b])
    assert len(joined) == 5
    np.testing.assert_array_equal(joined.sequences[3], b.sequences[0])
    assert joined.metadata["gains"].shape == (5, 5) and np.isnan(joined.metadata["gains"][0, 4])
    del b.metadata["seed"]
    with pytest.raises(ValueError, match="metadata keys"):
        dataset.concatenate([a, b])


def test_replace_style_keeps_the_order_of_the_other_trials():
    data = _tiny(n=7)  # labels 0 1 2 3 4 5 6
    data.labels[[1, 4]] = 2  # style 2 at positions 1, 2, 4
    new = _tiny(n=4, seed=5)
    new.labels[:] = 2
    out = dataset.replace_style(data, 2, new, note="test")
    assert len(out) == 8 and out.counts()[2] == 4
    np.testing.assert_array_equal(out.labels, [0, 2, 2, 3, 2, 5, 6, 2])
    for at, i in zip([1, 2, 4, 7], range(4)):  # the new trials fill the old places, the extra one goes last
        np.testing.assert_array_equal(out.sequences[at], new.sequences[i])
    np.testing.assert_array_equal(out.sequences[3], data.sequences[3])
    assert out.info["replaced"][0]["old_trials"] == 3 and out.info["seed"] == 3
    fewer = dataset.replace_style(data, 2, new.subset([0]))
    np.testing.assert_array_equal(fewer.labels, [0, 2, 3, 5, 6])
    with pytest.raises(ValueError, match="must all be of style 2"):
        dataset.replace_style(data, 2, _tiny(n=2))


def test_style_statistics_are_the_medians_of_the_cup_paths():
    # Three trials of style 0 fall straight down at 1, 2 and 4 m/s for 1 s; style 1 moves sideways at 0.5 m/s;
    # the other styles have no trials.
    t = np.arange(201) / 200.0
    falls = [np.stack([0 * t, 0 * t, -v * t], axis=1) for v in (1.0, 2.0, 4.0)]
    side = [np.stack([0 * t, 0.5 * t, 0 * t], axis=1)]
    paths = falls + side
    data = dataset.Demonstrations(
        sequences=[np.zeros((len(p), 14)) for p in paths], labels=[0, 0, 0, 1], style_names=styles.STYLE_NAMES,
        sample_rate=200.0, cup_paths=paths, ball_paths=paths,
        commanded=[(np.linspace(0, 1, 11), np.zeros((11, 7))) for _ in paths],
        metadata={"window_start": np.zeros(4), "catch_time": np.ones(4), "onset_time": np.zeros(4),
                  "seed": np.arange(4)})
    stats = data.style_statistics()
    assert [s["trials"] for s in stats] == [3, 1] + [0] * 7
    np.testing.assert_allclose(stats[0]["cup_range"], [0.0, 0.0, 2.0])
    np.testing.assert_allclose([stats[0]["peak_speed"], stats[0]["down_stroke"]], [2.0, -2.0])
    np.testing.assert_allclose(stats[0]["seconds"], 201 / 200.0)
    np.testing.assert_allclose(stats[1]["cup_range"], [0.0, 0.5, 0.0])
    np.testing.assert_allclose([stats[1]["peak_speed"], stats[1]["down_stroke"]], [0.5, 0.0], atol=1e-12)
    assert np.isnan(stats[2]["peak_speed"]) and np.all(np.isnan(stats[2]["cup_range"]))
    text = data.describe()
    assert "4 Balero demonstrations at 200 Hz, 1.00-1.00 s long" in text
    assert "0: C1 sideways short jerk" in text and "-2.00" in text
