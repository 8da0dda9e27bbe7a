"""Why a template falls short of the catch-rate bar, in words, from its episodes."""

from __future__ import annotations

import numpy as np


def _tracking_reason(track, caught, *, needs_catches=False):
    """[the tracking reason] when failed rollouts track clearly worse than caught ones (or than 0.05 rad when
    none caught, unless ``needs_catches``), else []."""
    if not track.size or caught.all() or (needs_catches and not caught.any()):
        return []
    failed = np.nanmedian(track[~caught])
    if failed > max(0.05, 2 * np.nanmedian(track[caught]) if caught.any() else 0.05):
        return [f"tracking: failed rollouts track worse (median max error {failed:.3f} rad)"]
    return []


def diagnose(rollouts_with, mean_with, member_replays, catch_rate_with, spread=None, *, bar=0.8,
             conditioning=None):
    """One sentence on why a template falls short of ``bar`` (or that it does not); ``spread`` is the template's
    ``balero.evaluation.Spread`` (or None); ``conditioning`` the per-movement search infos when the rollouts are
    catch-conditioned (``condition_movements``)."""
    if catch_rate_with >= bar:
        return "meets the bar"
    track = np.array([r["max_tracking_error"] for r in rollouts_with], float)
    caught = np.array([bool(r["caught"]) for r in rollouts_with])
    reasons = []
    if conditioning is not None:
        predicted = np.array([i["predicted_catch"] for i in conditioning])
        if (~predicted).any():
            misses = np.array([i["predicted_miss_distance"] for i in conditioning if not i["predicted_catch"]], float)
            tilted = int(np.isnan(misses).sum())  # best found: the ball enters a tilted cup
            near = f"median best near miss {100 * np.median(misses[~np.isnan(misses)]):.1f} cm" \
                if tilted < misses.size else "no near miss measured"
            if tilted:
                near += f"; {tilted} into a cup tilted too far"
            reasons.append(f"the search found no movement predicted to catch for {(~predicted).sum()}/"
                           f"{predicted.size} draws ({near}): the template rarely reaches a catch near its typical "
                           f"initial states")
        lost = predicted & ~caught
        if lost.any():
            reasons.append(f"{lost.sum()} of {predicted.sum()} predicted catches missed in Drake: the forward "
                           f"model (point ball, rigid string, commanded cup path) and the world disagree there")
        reasons += _tracking_reason(track, caught, needs_catches=True)
        return "; ".join(reasons) or "no single cause found"
    failures = sum(r.get("error") is not None for r in rollouts_with)
    if failures:
        reasons.append(f"{failures}/{len(rollouts_with)} sampled movements were so violent that the contact solver "
                       "failed")
    if member_replays and not all(r["caught"] for r in member_replays):
        reasons.append(f"{sum(not r['caught'] for r in member_replays)}/{len(member_replays)} replayed member "
                       "recordings miss too, so the recorded joint angles themselves are not precise enough "
                       "to catch open loop")
    reasons += _tracking_reason(track, caught)
    if mean_with is not None and mean_with["caught"]:
        reasons.append("sampling noise: the noise-free mean movement catches, sampled ones scatter too much")
    elif mean_with is not None:
        detail = ""
        if spread is not None and np.isfinite(spread.mean_to_member_average):
            gap = spread.mean_to_member_average
            detail = (f"; it is the members' average to {gap:.3f} rad, so averaging the members' joint angles is "
                      f"what misses" if gap < 0.03 else f"; it departs from the members' average by {gap:.3f} rad")
        reasons.append(f"the template itself: even its noise-free mean movement misses (closest ball-cup "
                       f"distance {100 * mean_with['min_ball_cup_distance']:.1f} cm){detail}")
    if spread is not None and np.isfinite(spread.members) and spread.members > 0:
        ratio = spread.samples / spread.members
        if ratio > 1.5:
            reasons.append(f"the model's noise is too large: sampled movements spread {spread.samples:.2f} rad about "
                           f"the mean, {ratio:.1f}x the members' {spread.members:.2f} rad")
        else:
            reasons.append(f"sampled movements vary about as much as the members ({spread.samples:.2f} vs "
                           f"{spread.members:.2f} rad RMS) but not in the members' coordinated way (each member's "
                           f"catch fits its own swing)")
    return "; ".join(reasons) or "no single cause found"
