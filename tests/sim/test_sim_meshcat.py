"""Meshcat: a recorded episode becomes a standalone HTML replay with the animation (and the string) in it."""

import base64
import re

import numpy as np
from pydrake.geometry import Meshcat
from pydrake.trajectories import PiecewisePolynomial

from balero.sim import DEFAULT_Q0, simulate_episode


def embedded_payloads(html):
    """Meshcat's StaticHtml inlines its scene and animation as base64 msgpack blobs; decode them."""
    return [base64.b64decode(b + "=" * (-len(b) % 4)) for b in re.findall(r"base64,([A-Za-z0-9+/=]+)", html)]


def test_recorded_episode_writes_a_standalone_html_replay(tmp_path):
    q = np.asarray(DEFAULT_Q0).reshape(7, 1)
    swing = PiecewisePolynomial.CubicWithContinuousSecondDerivatives(
        [0.0, 0.2, 0.4], np.hstack([q, q + 0.3, q]), np.zeros((7, 1)), np.zeros((7, 1)))
    meshcat = Meshcat()
    path = tmp_path / "replay.html"
    result = simulate_episode(swing, meshcat=meshcat, record=path, duration=0.4)
    assert result.html_path == str(path) and path.exists()
    html = path.read_text()
    assert html.lstrip().lower().startswith("<!doctype html") or "<html" in html[:500].lower()
    payloads = embedded_payloads(html)
    animation = [p for p in payloads if b"set_animation" in p]
    assert animation, "no animation in the replay"
    assert b"/balero/string" in animation[0] and b"scale" in animation[0]  # the string is drawn and animated
    assert any(b"ball" in p for p in payloads)  # the scene geometry is there too
    # No server needed: no websocket URL to the live Meshcat is required to play it.
    assert len(html) > 100_000


def test_a_replay_never_replaces_a_file_balero_did_not_write(tmp_path):
    import pytest

    from balero.sim.meshcat_tools import check_replay_target, write_html

    meshcat = Meshcat()
    notes = tmp_path / "notes.html"
    notes.write_text("<html>my notes</html>")
    with pytest.raises(ValueError, match="not a balero replay"):
        write_html(meshcat, notes)
    assert notes.read_text() == "<html>my notes</html>"
    with pytest.raises(ValueError, match="is a folder"):
        check_replay_target(tmp_path)
    replay = write_html(meshcat, tmp_path / "replay.html", "first")
    write_html(meshcat, replay, "second")  # an earlier balero replay may be replaced
    assert "second" in replay.read_text()
