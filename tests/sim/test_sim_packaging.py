"""A regular (non-editable) install ships the models and resolves package://balero/ from the installed package."""

import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
MODEL_FILES = ("package.xml", "arm.sdf", "ball.sdf")


@pytest.fixture(scope="module")
def wheel(tmp_path_factory):
    # Build from a copy of the sources, so the shared working tree gets no build/ or egg-info litter.
    src = tmp_path_factory.mktemp("src")
    for name in ("pyproject.toml", "README.md"):
        shutil.copy(REPO / name, src / name)
    ignore = shutil.ignore_patterns("__pycache__", "*.pyc", "data")
    for name in ("balero", "models"):
        shutil.copytree(REPO / name, src / name, ignore=ignore)
    out = tmp_path_factory.mktemp("wheel")
    # Without build isolation first (offline, fast). A venv whose setuptools predates its own bdist_wheel (< 70.1)
    # and has no `wheel` package cannot do that; then let pip fetch pyproject's build requirements.
    errors = []
    for isolation in (["--no-build-isolation"], []):
        run = subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", *isolation, "-q", "-w", str(out),
                              str(src)], capture_output=True, text=True, timeout=300)
        if run.returncode == 0:
            (path,) = out.glob("balero-*.whl")
            return path
        errors.append(run.stderr[-2000:])
    if any("bdist_wheel" in e for e in errors) and any("No matching distribution" in e or "connection" in e.lower()
                                                         for e in errors):
        pytest.skip("this environment can build no wheel (old setuptools without `wheel`, and no index): "
                    + errors[-1][-300:])
    raise AssertionError("building the wheel failed:\n" + "\n".join(errors))


def test_wheel_contains_the_models(wheel):
    names = set(zipfile.ZipFile(wheel).namelist())
    for name in MODEL_FILES:
        assert f"balero/models/{name}" in names


def test_installed_package_loads_its_models(wheel, tmp_path):
    target = tmp_path / "site"
    subprocess.run([sys.executable, "-m", "pip", "install", "--no-deps", "--no-index", "-q", "--target",
                    str(target), str(wheel)], check=True, capture_output=True, timeout=180)
    code = (
        "import sys; sys.path.insert(0, sys.argv[1])\n"
        "import balero.models, balero.sim\n"
        "from pathlib import Path\n"
        "assert Path(balero.models.__file__).resolve().is_relative_to(Path(sys.argv[1]).resolve()), "
        "balero.models.__file__\n"
        "plant = balero.sim.MakeControlPlant()\n"
        "assert plant.num_positions() == 7\n"
        "print('ok', balero.models.MODELS_DIR)\n")
    # Run from an empty directory so nothing in the repository can be picked up by accident.
    run = subprocess.run([sys.executable, "-c", code, str(target)], cwd=tmp_path, capture_output=True, text=True,
                         timeout=180)
    assert run.returncode == 0, run.stderr
    assert run.stdout.startswith("ok")
