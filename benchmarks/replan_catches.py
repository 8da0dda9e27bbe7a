"""Catches of a library's templates, open loop against re-planned on the same draws (``balero.replanning``).

Run: ``python benchmarks/replan_catches.py LIBRARY [--n 4] [--templates 0 1 ...] [--kind conditioned paper]
[--sensor ideal noisy] [--mass-scale 1.0 1.05] [--push] [--set FIELD=VALUE ...]``.

For each template it draws ``--n`` movements of each kind (catch-conditioned, ``balero.conditioning``; or sampled
the paper's way, h_1 and the state noise drawn), and executes each draw twice in every world asked for: open loop
(the movement as a ``TemplateSource``, as the study does today) and re-planned (a ``CatchReplanner`` that starts
from the same movement), with the Jacobian-transpose correction on. The worlds are every combination of
``--sensor`` (ideal; or noisy: 4 mm, 0.05 m/s, 25 ms late, 100 Hz) and ``--mass-scale`` (the controller's link
masses), and ``--push`` adds a world with a push on the ball (0.006 N s sideways, halfway through the movement).
Prints per world and template the catches open loop / re-planned, then the medians of the whitened norms
(planned, re-planned, and a prior draw's), of the re-planned movement's change (RMS rad), and of the updates'
CPU time. ``--draws FILE.npz`` keeps the draws, so that a second run executes the same ones.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from balero.conditioning import TemplateCatchSampler
from balero.library import TemplateLibrary
from balero.replanning import add_settings_argument
from balero.sim import BaleroConfig
from balero.sim.ball_sensor import BallSensorConfig
from balero.sim.episode import EpisodeRunner
from balero.sim.push import BallPushConfig
from balero.sim.reference_checks import ImplausibleReferenceError
from balero.sim.replanner import CatchReplanner, PlannedMovement, replan_config_for

LEAD_IN = 0.5
"""As the study: the first posture is held this long (s) before the movement starts."""
PUSH = (0.0, 0.006, 0.0)
"""The push's impulse (N s): 0.26 m/s sideways for the 23 g ball."""
NOISY = BallSensorConfig(position_noise=0.004, velocity_noise=0.05, latency=0.025, frame_rate=100.0)


def draws_of(library, template, kind, n, seed):
    """[(component, movement, base, eps)] * n, from a seed of (seed, template, kind)."""
    sampler = TemplateCatchSampler(library.model, template, sample_rate=library.sample_rate)
    seeds = np.random.SeedSequence([seed, template, 0 if kind == "conditioned" else 1]).spawn(n)
    if kind == "paper":
        return sampler, sampler.paper_draws(seeds)
    return sampler, [(m.component, m.movement, m.base, m.eps) for m in sampler.sample_many(seeds)]


def load_or_draw(library, templates, kinds, n, seed, cache):
    if cache and Path(cache).exists():
        data = np.load(cache, allow_pickle=True)
        stored = data["draws"].item()
        if all((k, kind) in stored and len(stored[(k, kind)]) >= n for k in templates for kind in kinds):
            return {key: value[:n] for key, value in stored.items()}
    stored = {}
    for k in templates:
        for kind in kinds:
            t0 = time.perf_counter()
            stored[(k, kind)] = draws_of(library, k, kind, n, seed)[1]
            print(f"drew {n} {kind} movements of T{k} in {time.perf_counter() - t0:.1f} s", flush=True)
    if cache:
        np.savez(cache, draws=np.array(stored, dtype=object))
    return stored


_RUNNERS: dict = {}


REPLAN = {}
"""Settings of the re-planner over its defaults (``--run-down``, ``--set``)."""


def _runner(config, sampler=None, component=None):
    """A cached EpisodeRunner: open loop (no sampler) or re-planning the given component."""
    key = (config, None if sampler is None else (id(sampler), component))
    if key not in _RUNNERS:
        replanner = None
        if sampler is not None:
            replanner = CatchReplanner(sampler.sampler_of(component), replan_config_for(config, **REPLAN))
        _RUNNERS[key] = EpisodeRunner(config, replanner=replanner)
    return _RUNNERS[key]


def run_world(library, templates, kinds, stored, world, label):
    """``world(movement_duration) -> BaleroConfig``: the world an episode of a movement that long runs in."""
    print(f"\n== {label}")
    print("| template | kind | open loop | re-planned | median |eps| planned / re-planned / prior draw | "
          "median change rad | updates' CPU ms median / max | re-planned RTF median | re-planned misses that entered |")
    print("|---|---|---|---|---|---|---|---|---|")
    totals = {}
    for k in templates:
        sampler = TemplateCatchSampler(library.model, k, sample_rate=library.sample_rate)
        for kind in kinds:
            open_caught, re_caught, eps0, eps1, change, secs, secs_max, rtf = [], [], [], [], [], [], [], []
            lost = []
            for i, (component, movement, base, eps) in enumerate(stored[(k, kind)]):
                times = LEAD_IN + np.arange(len(movement)) / library.sample_rate
                config = world(times[-1] - LEAD_IN)
                try:
                    open_caught.append(_runner(config).run((times, movement), seed=i).caught)
                except (ImplausibleReferenceError, RuntimeError):
                    open_caught.append(False)
                try:
                    result = _runner(config, sampler, component).run(PlannedMovement(base, eps, LEAD_IN), seed=i)
                except (ImplausibleReferenceError, RuntimeError):  # refused at the door, as open loop
                    re_caught.append(False)
                    continue
                re_caught.append(result.caught)
                if not result.caught:
                    # entered and lost (the ball reached the cup's bottom) or missed
                    lost.append(result.min_ball_cup_distance < 0.02)
                s = result.replan
                eps0.append(s["eps_norm_initial"])
                eps1.append(s["eps_norm_final"])
                change.append(s["angle_change_rms"])
                secs.append(s["update_seconds_mean"])
                secs_max.append(s["update_seconds_max"])
                rtf.append(result.realtime_factor)
            totals.setdefault(kind, []).append((sum(open_caught), sum(re_caught), len(open_caught)))
            H = sampler.samplers[0].hidden_dim
            prior = np.median(np.linalg.norm(np.random.default_rng(k).standard_normal((1000, H)), axis=1))
            f = (lambda x, scale=1.0, digits=2: f"{scale * np.median(x):.{digits}f}" if len(x) else "-")
            print(f"| T{k} | {kind} | {sum(open_caught)}/{len(open_caught)} | {sum(re_caught)}/{len(re_caught)} | "
                  f"{f(eps0)} / {f(eps1)} / {prior:.2f} | {f(change, digits=3)} | "
                  f"{f(secs, 1e3, 1)} / {f(secs_max and [max(secs_max)], 1e3, 1)} | {f(rtf)} | {sum(lost)} |", flush=True)
    for kind, rows in totals.items():
        o, r, n = (sum(x[i] for x in rows) for i in range(3))
        print(f"{label}, {kind}: open loop {o}/{n} ({o / n:.0%}), re-planned {r}/{n} ({r / n:.0%})", flush=True)


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("library")
    parser.add_argument("--n", type=int, default=4)
    parser.add_argument("--templates", type=int, nargs="+")
    parser.add_argument("--kind", nargs="+", default=["conditioned", "paper"], choices=["conditioned", "paper"])
    parser.add_argument("--sensor", nargs="+", default=["ideal"], choices=["ideal", "noisy"])
    parser.add_argument("--mass-scale", type=float, nargs="+", default=[1.0])
    parser.add_argument("--push", action="store_true")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--draws", help="an .npz to keep the draws in (re-used when it holds enough)")
    parser.add_argument("--run-down", default="0.5", help="ReplanConfig.run_down in s, or none")
    add_settings_argument(parser, help="other ReplanConfig fields (numbers, true/false, none), e.g. --set "
                                       "max_step=2 line_search=false graze_margin=none")
    args = parser.parse_args()
    REPLAN["run_down"] = None if args.run_down == "none" else float(args.run_down)
    REPLAN.update(dict(args.set))
    library = TemplateLibrary.load(args.library)
    templates = args.templates if args.templates is not None else list(range(library.n_templates))
    stored = load_or_draw(library, templates, args.kind, args.n, args.seed, args.draws)
    for sensor in args.sensor:
        for scale in args.mass_scale:
            config = BaleroConfig(ball_sensor=NOISY if sensor == "noisy" else BallSensorConfig.ideal(),
                                  control_mass_scale=scale)
            run_world(library, templates, args.kind, stored, lambda duration, c=config: c,
                      f"{sensor} sensor, arm model masses x{scale:g}")
    if args.push:
        # halfway through the movement: late enough that an open-loop movement cannot answer it
        run_world(library, templates, args.kind, stored,
                  lambda duration: BaleroConfig(ball_push=BallPushConfig(
                      time=round(LEAD_IN + duration / 2, 3), impulse=PUSH)),
                  f"ideal sensor, a push of {PUSH} N s on the ball halfway through the movement")


if __name__ == "__main__":
    main()
