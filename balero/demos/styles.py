"""The nine Balero styles as parametrised cup paths.

A style is a short list of via-points of the cup (offsets from the cup's start position, in metres, world
axes: x forward, y sideways away from the body, z up) with cumulative times (in s). The path is a clamped
cubic spline through them (C2, zero velocity at both ends), as in the probe that found the nominals
(``docs/physics.md`` §4):

* knot 0 and knot 1 are the initial rest at the origin (``t = 0`` and ``t = rest``);
* knots 2 .. n-2 are the free via-points of the style (the last of them is the catch);
* the last knot is the settle: ``settle_time`` after the catch, ``settle_drop`` below it.

The search vector of a style (:class:`StyleParams`) holds, for each free via-point, the segment duration
and the three offsets; bounds are a box around the nominal (:func:`search_bounds`).
"""

from __future__ import annotations

import dataclasses
import json
import os
from importlib import resources

import numpy as np
from scipy.interpolate import CubicSpline

from balero.atomic import atomic_write

STYLE_NAMES: tuple[str, ...] = (
    "C1 sideways short jerk",
    "C2 sideways smooth pumping",
    "C3 sideways circular loop",
    "C4 fast drop",
    "C5 smooth drop, wide catch",
    "C6 upward jerk",
    "C7 upward jerk with dip",
    "C8 forward-back rising",
    "C9 forward-back level",
)
"""Human-readable names of the nine styles, in label order (label k is ``STYLE_NAMES[k]``)."""

N_STYLES = len(STYLE_NAMES)

REST_TIME = 0.25
"""Rest before the movement in the nominal (s); the variability model scales it."""
SETTLE_TIME = 0.35
"""Time from the catch via-point to the settle knot (s)."""
SETTLE_DROP = 0.02
"""The cup sinks this much after the catch to cushion the ball (m)."""

NOMINALS_FILE_VERSION = 1


@dataclasses.dataclass(frozen=True)
class StyleParams:
    """The free via-points of one style's cup path.

    Attributes:
        durations: (n_via,) segment durations in s; segment i ends at via-point i.
        offsets: (n_via, 3) cup offsets from the start position in m (x forward, y sideways, z up).
        rest: rest before the first segment in s.
    """

    durations: np.ndarray
    offsets: np.ndarray
    rest: float = REST_TIME

    def __post_init__(self):
        durations = np.asarray(self.durations, dtype=float).reshape(-1)
        offsets = np.asarray(self.offsets, dtype=float)
        if offsets.shape != (durations.size, 3):
            raise ValueError(
                f"offsets has shape {offsets.shape}, expected ({durations.size}, 3) to match durations")
        if np.any(durations <= 0) or not np.all(np.isfinite(durations)):
            raise ValueError(f"durations must be finite and > 0, got {durations}")
        if not np.all(np.isfinite(offsets)):
            raise ValueError("offsets must be finite")
        if not self.rest > 0:
            raise ValueError(f"rest must be > 0 s, got {self.rest}")
        object.__setattr__(self, "durations", durations)
        object.__setattr__(self, "offsets", offsets)

    @property
    def n_via(self) -> int:
        return self.durations.size

    def to_vector(self) -> np.ndarray:
        """Returns the search vector (n_via * 4,): per via-point [duration, dx, dy, dz]."""
        return np.column_stack([self.durations, self.offsets]).reshape(-1)

    @classmethod
    def from_vector(cls, x: np.ndarray, rest: float = REST_TIME) -> "StyleParams":
        x = np.asarray(x, dtype=float).reshape(-1, 4)
        return cls(durations=x[:, 0], offsets=x[:, 1:], rest=rest)

    def knots(self) -> tuple[np.ndarray, np.ndarray]:
        """Returns the spline knots: times (n_via + 3,) in s and positions (n_via + 3, 3) in m."""
        times = np.concatenate([[0.0, self.rest], self.rest + np.cumsum(self.durations)])
        times = np.append(times, times[-1] + SETTLE_TIME)
        settle = self.offsets[-1] - np.array([0.0, 0.0, SETTLE_DROP])
        points = np.vstack([np.zeros((2, 3)), self.offsets, settle])
        return times, points

    @property
    def duration(self) -> float:
        """Movement duration including rest and settle (s)."""
        return float(self.rest + self.durations.sum() + SETTLE_TIME)

    def to_json(self) -> dict:
        return {"rest": self.rest, "durations": self.durations.round(5).tolist(),
                "offsets": self.offsets.round(5).tolist()}

    @classmethod
    def from_json(cls, d: dict) -> "StyleParams":
        return cls(durations=d["durations"], offsets=d["offsets"], rest=float(d.get("rest", REST_TIME)))


def cup_path(params: StyleParams) -> CubicSpline:
    """The moving part of a style's cup path: a clamped cubic spline (C2, zero end velocities).

    The spline starts at the end of the rest (knot 1), so the cup is truly still during the rest instead of
    wiggling under the spline's C2 continuity; :func:`sample_path` holds the end points outside it.

    Args:
        params: the via-points.

    Returns:
        A ``scipy.interpolate.CubicSpline`` p(t) -> (..., 3) in m, defined on [0, params.duration]; evaluate
        ``spline(t, 1)`` / ``spline(t, 2)`` for velocity (m/s) and acceleration (m/s^2), defined on
        [params.rest, params.duration]; clamp t outside it (the cup holds still there).
    """
    times, points = params.knots()
    return CubicSpline(times[1:], points[1:], axis=0, bc_type="clamped")


def sample_path(params: StyleParams, times: np.ndarray) -> np.ndarray:
    """Cup offsets (len(times), 3) in m at `times` (s), holding still before 0 and after the settle."""
    spline = cup_path(params)
    t = np.clip(np.asarray(times, dtype=float), params.rest, params.duration)
    return spline(t)


# docs/physics.md §4: reach-limited nominals found in the MuJoCo probe. Only the free
# via-points are kept here; rest and settle knots are rebuilt by StyleParams.knots().
_APPENDIX_A = {
    0: ([0.25, 0.398, 0.602], [[-0.019, 0.223, 0.2], [-0.001, 0.078, -0.1]]),
    1: ([0.25, 0.642, 1.171, 1.82], [[-0.005, -0.233, -0.042], [-0.027, 0.262, 0.013], [-0.049, -0.214, 0.383]]),
    2: ([0.25, 0.386, 0.643, 0.822, 1.314],
        [[-0.018, 0.083, -0.067], [-0.007, 0.255, -0.003], [-0.024, -0.022, 0.218], [0.016, -0.003, 0.224]]),
    3: ([0.25, 0.65, 1.156], [[-0.107, -0.05, 0.819], [-0.15, -0.081, -0.25]]),
    4: ([0.25, 0.764, 1.015, 1.248], [[-0.143, -0.05, 0.792], [-0.198, 0.06, -0.131], [-0.183, -0.122, -0.25]]),
    5: ([0.25, 0.386, 0.861], [[0.071, -0.023, 0.384], [0.056, 0.019, 0.034]]),
    6: ([0.25, 0.522, 0.643, 1.042], [[-0.048, 0.027, -0.091], [0.037, -0.011, 0.302], [-0.138, 0.05, 0.065]]),
    7: ([0.25, 0.812, 1.092, 1.31], [[-0.061, 0.021, 0.029], [0.255, -0.003, 0.285], [-0.23, 0.032, 0.13]]),
    8: ([0.25, 0.693, 1.28, 1.706], [[-0.227, -0.011, 0.05], [0.169, 0.022, 0.031], [-0.3, -0.001, 0.071]]),
}


def appendix_a_nominal(label: int) -> StyleParams:
    """The probe's nominal for style `label` (0..8), as listed in docs/physics.md §4."""
    _check_label(label)
    times, offsets = _APPENDIX_A[label]
    times = np.asarray(times)
    return StyleParams(durations=np.diff(times), offsets=offsets, rest=float(times[0]))


def search_bounds(nominal: StyleParams, position_halfwidth: float = 0.10,
                  duration_ratio: float = 0.35) -> tuple[np.ndarray, np.ndarray]:
    """A search box around a nominal, for CMA-ES.

    Args:
        nominal: the centre of the box.
        position_halfwidth: half-width of the box for each offset (m), default 0.10.
        duration_ratio: relative half-width for each segment duration, default 0.35.

    Returns:
        (lower, upper), each (n_via * 4,), in the layout of :meth:`StyleParams.to_vector`.
    """
    d = nominal.durations
    lo = np.column_stack([np.maximum(d * (1 - duration_ratio), 0.06), nominal.offsets - position_halfwidth])
    hi = np.column_stack([d * (1 + duration_ratio), nominal.offsets + position_halfwidth])
    return lo.reshape(-1), hi.reshape(-1)


def _check_label(label: int) -> None:
    if not (isinstance(label, (int, np.integer)) and 0 <= label < N_STYLES):
        raise ValueError(f"style label must be an int in 0..{N_STYLES - 1}, got {label!r}")


# ---------------------------------------------------------------------------------------------------------
# Nominals on disk (balero/demos/data/nominals.json)

def nominals_path() -> str:
    """Path of the shipped nominals file (``balero/demos/data/nominals.json``)."""
    return str(resources.files("balero.demos").joinpath("data", "nominals.json"))


def save_nominals(nominals: dict[int, StyleParams], path: str, info: dict | None = None) -> None:
    """Writes nominals atomically as versioned JSON.

    Args:
        nominals: label -> via-points.
        path: destination file.
        info: extra provenance (search settings, scores) stored under ``"info"``.
    """
    doc = {"format": "balero.demos.nominals", "version": NOMINALS_FILE_VERSION,
           "style_names": list(STYLE_NAMES),
           "styles": {str(k): v.to_json() for k, v in sorted(nominals.items())},
           "info": info or {}}
    with atomic_write(path, "w") as f:
        json.dump(doc, f, indent=1)


def load_nominals(path: str | None = None) -> tuple[dict[int, StyleParams], dict]:
    """Reads a nominals file written by :func:`save_nominals`.

    Args:
        path: file to read; default the shipped ``nominals.json``. If that does not exist yet, Appendix A's
            nominals are returned.

    Returns:
        (label -> StyleParams, info dict).

    Raises:
        ValueError: if the file is not a balero nominals file of a known version.
    """
    if path is None:
        path = nominals_path()
        if not os.path.exists(path):
            return {k: appendix_a_nominal(k) for k in range(N_STYLES)}, {"source": "appendix_a"}
    try:
        with open(path) as f:
            doc = json.load(f)
    except (OSError, json.JSONDecodeError) as err:
        raise ValueError(f"cannot read nominals file {path!r}: {err}") from err
    if not isinstance(doc, dict) or doc.get("format") != "balero.demos.nominals":
        raise ValueError(f"{path!r} is not a balero nominals file")
    if doc.get("version") != NOMINALS_FILE_VERSION:
        raise ValueError(f"{path!r} has nominals format version {doc.get('version')!r}, "
                         f"expected {NOMINALS_FILE_VERSION}")
    try:
        nominals = {int(k): StyleParams.from_json(v) for k, v in doc["styles"].items()}
    except (KeyError, TypeError, ValueError) as err:
        raise ValueError(f"{path!r} has a malformed style entry: {err}") from err
    return nominals, doc.get("info", {})


@dataclasses.dataclass(frozen=True)
class Workspace:
    """Where the cup may go, relative to its start position (m): the arm's comfortable, upright-cup workspace.

    The defaults fit balero.sim's arm (upper arm 0.28 m, forearm 0.26 m, cup 5 cm off the hand) at its default
    posture: its straight-arm reach to the cup frame is 0.51-0.61 m depending on the direction, and above about
    0.45 m over the start (0.15 m over the shoulder) the presenter's inverse kinematics, whose null space stays
    at the start posture, can no longer hold the cup upright within the joint limits (both measured with
    :class:`balero.demos.ik.CupIK`; with the shoulder lifting the arm the cup could go higher, but the drops'
    joint speeds then exceed their limits, see ``data/README.md``).

    Attributes:
        shoulder: (3,) shoulder centre relative to the cup's start position (m).
        min_reach: smallest shoulder-to-cup distance (m).
        max_reach: largest shoulder-to-cup distance (m).
        max_height: highest cup offset above the start (m).
        max_acceleration: soft cap on the cup's acceleration (m/s^2).
    """

    shoulder: tuple[float, float, float] = (-0.35, -0.12, 0.30)
    min_reach: float = 0.22
    max_reach: float = 0.53
    max_height: float = 0.45
    max_acceleration: float = 40.0

    def violation(self, paths: np.ndarray) -> np.ndarray:
        """Largest workspace violation (m) per path; `paths` is (P, S, 3) offsets."""
        r = np.linalg.norm(paths - np.asarray(self.shoulder), axis=-1)
        over = np.maximum(np.maximum(r - self.max_reach, self.min_reach - r), paths[..., 2] - self.max_height)
        return np.maximum(over, 0.0).max(axis=-1)

    def project(self, params: StyleParams) -> StyleParams:
        """Moves every via-point of `params` into the workspace (a nominal mapped onto the arm's reach)."""
        shoulder = np.asarray(self.shoulder)
        offsets = params.offsets.copy()
        offsets[:, 2] = np.minimum(offsets[:, 2], self.max_height - 0.02)
        rel = offsets - shoulder
        r = np.linalg.norm(rel, axis=1, keepdims=True)
        rel *= np.clip(r, self.min_reach + 0.02, self.max_reach - 0.02) / r
        return StyleParams(durations=params.durations, offsets=shoulder + rel, rest=params.rest)
