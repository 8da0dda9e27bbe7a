"""A saved replay, opened in a real browser (headless Chromium), shows the arm, cup, string and ball up close,
with its caption; Meshcat's own default camera would show them as a speck in the distance."""

import shutil
import subprocess

import numpy as np
import pytest
from pydrake.geometry import Meshcat

from balero.sim import scripted_catch, simulate_episode
from balero.sim.meshcat_tools import replay_caption, set_caption

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
pytestmark = pytest.mark.skipif(CHROMIUM is None, reason="chromium is not installed (apt-get install chromium); "
                                                         "the replay cannot be rendered in a browser")


def screenshot(page, png, *, budget_ms=300):
    """Renders ``page`` at 1200 x 800 after ``budget_ms`` of virtual time; returns the RGB image (800, 1200, 3).

    300 ms: the replay starts with a 0.5 s hold, so the arm is at its first posture with the ball hanging.
    SwiftShader gives WebGL without a GPU; --no-sandbox because the tests may run as root.
    """
    import matplotlib.image

    proc = subprocess.run([CHROMIUM, "--headless", "--no-sandbox", "--disable-gpu", "--use-gl=swiftshader",
                           "--enable-unsafe-swiftshader", "--hide-scrollbars", f"--screenshot={png}",
                           "--window-size=1200,800", f"--virtual-time-budget={budget_ms}", page.as_uri()],
                          capture_output=True, text=True, timeout=180)
    assert png.exists(), f"chromium wrote no screenshot (rc {proc.returncode}): {proc.stderr[-2000:]}"
    return matplotlib.image.imread(png)[..., :3] * 255.0


def scene_measures(image):
    """(warm fraction, cup blob fraction, cup blob centre (row, col) as fractions of the frame).

    Meshcat's background and the torso are bluish greys (blue >= red); the arm is skin-coloured, the cup gold and
    the ball red, all with red well above blue. The cup is the largest connected gold region (the world axes'
    thin orange line is gold-ish too, but a line, not a blob).
    """
    from scipy import ndimage

    r, g, b = image[..., 0], image[..., 1], image[..., 2]
    warm = (r - b > 20) & (r > 150)
    gold = (r - b > 80) & (g - b > 50) & (r > 150)
    labels, n = ndimage.label(gold)
    if n == 0:
        return float(warm.mean()), 0.0, (np.nan, np.nan)
    sizes = ndimage.sum(gold, labels, range(1, n + 1))
    biggest = int(np.argmax(sizes)) + 1
    row, col = ndimage.center_of_mass(labels == biggest)
    return float(warm.mean()), float(sizes.max() / gold.size), (row / image.shape[0], col / image.shape[1])


@pytest.fixture(scope="module")
def replay(tmp_path_factory):
    folder = tmp_path_factory.mktemp("replay")
    t, q = scripted_catch()
    page = folder / "replay.html"
    result = simulate_episode((0.5 + t, q), meshcat=Meshcat(), record=page)
    return page, result


def test_the_replay_opens_framed_on_the_arm_cup_and_ball(replay, tmp_path):
    page, _ = replay
    image = screenshot(page, tmp_path / "replay.png")
    warm, cup, (row, col) = scene_measures(image)
    # Measured: 1.0 % warm and the cup 0.22 % of the frame near its centre; Meshcat's default camera gives
    # 0.10 % and 0.03 %, high up (see the next test).
    assert warm > 0.006, f"arm, cup and ball take only {100 * warm:.2f} % of the frame: not framed"
    assert cup > 0.0012, f"the cup takes only {100 * cup:.3f} % of the frame: too far away or out of view"
    assert 0.25 < row < 0.75 and 0.25 < col < 0.75, f"the cup is off-centre at ({row:.2f}, {col:.2f})"
    ball = (image[..., 0] > 200) & (image[..., 1] < 120) & (image[..., 2] < 120)
    assert ball.sum() > 50, "the ball is not in view"


def test_meshcats_default_view_fails_the_same_measures(replay, tmp_path):
    """The measures tell a framed scene from an unframed one: with the camera put back where Meshcat puts it by
    default (the page's own camera commands removed), the same scene fails them."""
    page, _ = replay
    html = page.read_text()
    default_view = tmp_path / "default.html"
    default_view.write_text(_without_camera_commands(html))
    warm, cup, _ = scene_measures(screenshot(default_view, tmp_path / "default.png"))
    assert warm < 0.006 and cup < 0.0012


def _without_camera_commands(html):
    """The page without the fetch() of the camera pose and target that ``frame_scene`` embedded."""
    import base64
    import re

    def keep(match):
        payload = base64.b64decode(match.group(1) + "=" * (-len(match.group(1)) % 4))
        camera = b"set_target" in payload or (b"/Cameras/default" in payload and len(payload) < 400)
        return "" if camera else match.group(0)

    stripped = re.sub(r'fetch\("data:application/octet-binary;base64,([A-Za-z0-9+/=]+)"\)\s*\.then\([^;]*;',
                      keep, html)
    assert stripped != html, "no camera command found in the page"
    return stripped


def test_the_caption_says_what_happened(replay):
    page, result = replay
    html = page.read_text()
    assert replay_caption(result) in html and "Replay</button>" in html
    assert ("CAUGHT at" in html) == result.caught
    set_caption(page, replay_caption(result, template=3, generation="catch-conditioned sample"))
    html = page.read_text()
    assert html.count('id="balero-caption"') == 1  # replaced, not added
    assert f"template 3, catch-conditioned sample: {'CAUGHT' if result.caught else 'missed'}" in html

