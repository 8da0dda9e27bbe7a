"""Styles: via-point parametrisation, path shape, nominals on disk."""

import json

import numpy as np
import pytest

from balero.demos import styles


def test_path_rests_then_moves_then_holds():
    p = styles.appendix_a_nominal(0)
    t = np.linspace(0.0, p.duration + 0.5, 2001)
    path = styles.sample_path(p, t)
    rest = t <= p.rest
    assert np.all(path[rest] == 0.0)
    times, points = p.knots()
    # Passes through every via-point, holds the settle point afterwards.
    np.testing.assert_allclose(styles.sample_path(p, times[2:]), points[2:], atol=1e-12)
    np.testing.assert_allclose(path[t >= p.duration], np.broadcast_to(points[-1], path[t >= p.duration].shape))
    spline = styles.cup_path(p)
    np.testing.assert_allclose(spline(p.rest, 1), 0.0, atol=1e-12)
    np.testing.assert_allclose(spline(p.duration, 1), 0.0, atol=1e-12)


def test_path_is_c2_at_the_via_points():
    p = styles.appendix_a_nominal(4)
    spline = styles.cup_path(p)
    times, _ = p.knots()
    eps = 1e-7
    for t in times[2:-1]:
        np.testing.assert_allclose(spline(t - eps, 2), spline(t + eps, 2), atol=1e-3)


def test_vector_round_trip_and_validation():
    p = styles.appendix_a_nominal(2)
    q = styles.StyleParams.from_vector(p.to_vector(), rest=p.rest)
    np.testing.assert_array_equal(q.offsets, p.offsets)
    with pytest.raises(ValueError, match="offsets has shape"):
        styles.StyleParams(durations=[0.2, 0.3], offsets=np.zeros((3, 3)))
    with pytest.raises(ValueError, match="durations must be"):
        styles.StyleParams(durations=[0.2, -0.3], offsets=np.zeros((2, 3)))
    with pytest.raises(ValueError, match="style label"):
        styles.appendix_a_nominal(9)


def test_shipped_nominals_cover_every_style():
    nominals, info = styles.load_nominals()
    assert sorted(nominals) == list(range(styles.N_STYLES))
    for k, p in nominals.items():
        assert p.n_via == styles.appendix_a_nominal(k).n_via


def test_nominals_round_trip_and_refusal(tmp_path):
    noms = {k: styles.appendix_a_nominal(k) for k in range(styles.N_STYLES)}
    path = tmp_path / "n.json"
    styles.save_nominals(noms, str(path), {"note": "test"})
    back, info = styles.load_nominals(str(path))
    assert info == {"note": "test"}
    for k in noms:
        np.testing.assert_allclose(back[k].offsets, noms[k].offsets, atol=1e-5)
    doc = json.loads(path.read_text())
    doc["version"] = 99
    path.write_text(json.dumps(doc))
    with pytest.raises(ValueError, match="version"):
        styles.load_nominals(str(path))
    path.write_text('{"format": "balero.demos.nominals", "vers')
    with pytest.raises(ValueError, match="cannot read"):
        styles.load_nominals(str(path))
