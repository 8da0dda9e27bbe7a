"""What every episode worker of the study shares: the result fields it returns, and its Meshcat."""

from __future__ import annotations

RESULT_FIELDS = ("duration", "caught", "catch_time", "min_ball_cup_distance", "max_tracking_error", "max_torque",
                 "correction_active_time", "correction_peak_torque", "realtime_factor")
"""The fields of an ``EpisodeResult`` a worker returns."""

FAILED_EPISODE = {"duration": 0.0, "caught": False, "catch_time": float("nan"), "min_ball_cup_distance": float("nan"),
                  "max_tracking_error": float("nan"), "max_torque": [float("nan")] * 7,
                  "correction_active_time": 0.0, "correction_peak_torque": 0.0, "realtime_factor": float("nan")}
"""What a worker returns for an episode refused at the door or failed in the solver (with its "error")."""

_MESHCAT = None


def worker_meshcat():
    """This worker process's Meshcat, emptied for the next replay."""
    global _MESHCAT  # one Meshcat server per worker process, reused for every replay it records
    if _MESHCAT is None:
        from pydrake.geometry import Meshcat

        _MESHCAT = Meshcat()
    _MESHCAT.Delete()
    return _MESHCAT


