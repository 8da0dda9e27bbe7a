"""Robot and toy models of balero (SDF + package.xml), shipped in the wheel as ``balero.models``."""

from pathlib import Path

MODELS_DIR = Path(__file__).resolve().parent
