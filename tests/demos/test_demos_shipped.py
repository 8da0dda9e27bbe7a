"""The shipped default dataset: what the main job learns from. Each property here can fail."""

import numpy as np
import pytest
from scipy.spatial.distance import pdist

import balero.demos
from balero import sim
from balero.demos import recording, styles


@pytest.fixture(scope="module")
def data():
    return balero.demos.load_default()


def _relative_ranges(data, idx):
    return np.array([np.ptp(data.cup_paths[i], axis=0) for i in idx])  # (n, 3): x, y, z range (m)


def test_contract(data):
    assert len(data) == 124
    assert data.sample_rate == 200.0
    assert data.style_names == list(styles.STYLE_NAMES)
    assert {s.shape[1] for s in data.sequences} == {14}
    # The cut rule: PREROLL before the detected onset, up to TAIL after the declared catch.
    meta = data.metadata
    np.testing.assert_allclose(meta["onset_time"] - meta["window_start"], recording.PREROLL, atol=1e-9)
    ends = meta["window_start"] + (np.array([len(s) for s in data.sequences]) - 1) / data.sample_rate
    assert np.all(ends < meta["catch_time"] + recording.TAIL)
    assert np.all(ends >= meta["catch_time"] + recording.TAIL - 1.0 / data.sample_rate - 1e-9)
    assert len({len(s) for s in data.sequences}) > 20  # lengths vary with each trial's catch time
    assert set(np.unique(data.labels)) <= set(range(9))
    counts = data.counts()
    assert counts.min() >= 3 and len(set(counts.tolist())) > 1  # every style present, uneven like real data
    for t, q in data.commanded[:5]:
        assert q.shape == (t.size, 7)


def test_velocities_agree_with_the_angles_to_noise_level(data):
    for n in range(0, len(data), 13):
        seq = data.sequences[n]
        fd = np.gradient(seq[:, :7], 1.0 / data.sample_rate, axis=0)
        sigma = np.radians(data.metadata["noise_deg"][n])
        # A central difference of white noise has SD sigma * rate / sqrt(2); the estimate is smoother still.
        bound = 3.0 * sigma * data.sample_rate / np.sqrt(2.0)
        assert np.sqrt(np.mean((fd - seq[:, 7:]) ** 2)) < bound
        # ...and it is an estimate: it does not equal the true derivative exactly either.
        assert not np.allclose(fd, seq[:, 7:])


def test_styles_are_physically_distinct(data):
    ranges, down = {}, {}
    for k in range(9):
        idx = np.flatnonzero(data.labels == k)
        ranges[k] = np.median(_relative_ranges(data, idx), axis=0)
        down[k] = np.median([np.gradient(data.cup_paths[i][:, 2], 1.0 / data.sample_rate).min() for i in idx])
    drops, others = (3, 4), (0, 1, 2, 5, 6, 7, 8)
    swings = (0, 1, 2, 7, 8)
    # The drops have the largest vertical range and by far the fastest down-stroke. (Their range is ~0.55 m,
    # not the paper's > 1.2 m, which no movement of balero.sim's arm reaches; see the demos README and
    # benchmarks/drop_envelope.py.)
    assert min(ranges[k][2] for k in drops) > max(ranges[k][2] for k in others)
    assert max(down[k] for k in drops) < min(down[k] for k in swings)  # (negative: downward speeds)
    for k in (0, 1, 2):  # the sideways jerk, pumping and loop move mostly in y
        assert ranges[k][1] > 1.3 * ranges[k][0]
    assert ranges[2][1] > 3 * ranges[2][0] and ranges[2][2] > 3 * ranges[2][0]  # C3 loops in the y-z plane
    for k in (7, 8):  # forward-backward styles move mostly in x
        assert ranges[k][0] > ranges[k][1]
    assert ranges[8][2] < 0.5 * ranges[7][2]  # C9 loses little height, C8 rises


def test_variability_is_real(data):
    shortest = min(len(s) for s in data.sequences)
    flat = np.stack([s[:shortest].ravel() for s in data.sequences])
    assert pdist(flat).min() > 0.0  # no two trials identical
    assert pdist(np.stack([c[1][::10].ravel() for c in data.commanded])).min() > 0.0  # nor two commands
    for k in range(9):
        idx = np.flatnonzero(data.labels == k)
        duration = data.metadata["movement_duration"][idx]
        cv = duration.std() / duration.mean()
        assert 0.02 < cv < 0.25, (k, cv)
        amp = np.linalg.norm(_relative_ranges(data, idx), axis=1)
        assert 0.01 < amp.std() / amp.mean() < 0.35, k  # the realised size still varies after the re-planning
    gains = data.metadata["amplitude_gain"]  # (N, 3): the intended per-axis amplitude, ~10 % CV
    assert np.all((0.05 < gains.std(axis=0)) & (gains.std(axis=0) < 0.15))
    tempo = data.metadata["tempo"]
    assert 0.02 < tempo.std() < 0.08


def test_lengths_vary_within_a_style(data):
    # The catch time, hence the length, varies with each trial's tempo and catch: length alone is not the style.
    lengths = np.array([len(s) for s in data.sequences])
    for k in range(9):
        assert np.ptp(lengths[data.labels == k]) >= 10, k


@pytest.mark.slow
def test_replayed_trials_catch(data):
    # One trial of three different styles, through the same controller the templates use, no correction.
    for n in (int(np.flatnonzero(data.labels == k)[0]) for k in (0, 3, 7)):
        result = sim.simulate_episode(data.commanded[n], correction=False)
        assert result.caught, n
        assert abs(result.catch_time - data.metadata["catch_time"][n]) < 0.02
