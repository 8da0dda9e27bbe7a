"""The study's re-planned episodes (``balero.replanning``): the same draws open loop and re-planned, under the
perturbations a real robot meets, and what the report says of them."""

from __future__ import annotations

import numpy as np

WORLDS = ("ideal", "noisy_wrong_arm", "push")
"""The worlds a re-planned movement is executed in: an ideal sensor and an exact arm model; a sensor 4 mm and
0.05 m/s off, 25 ms late at 100 Hz with the controller's link masses 5 % heavy; a push on the ball."""
PUSH_IMPULSE = (0.0, 0.006, 0.0)
"""The push (N s): 0.26 m/s sideways for the 23 g ball (and the string's 2 g bead), halfway through the movement."""


def world_config(world: str, movement_duration: float, lead_in: float):
    """The ``BaleroConfig`` of a world for a movement of ``movement_duration`` s after ``lead_in`` s of hold."""
    from balero.sim import BaleroConfig
    from balero.sim.ball_sensor import BallSensorConfig
    from balero.sim.push import BallPushConfig

    if world == "ideal":
        return BaleroConfig()
    if world == "noisy_wrong_arm":
        return BaleroConfig(ball_sensor=BallSensorConfig(position_noise=0.004, velocity_noise=0.05, latency=0.025,
                                                         frame_rate=100.0), control_mass_scale=1.05)
    if world == "push":
        return BaleroConfig(ball_push=BallPushConfig(time=round(lead_in + movement_duration / 2, 3),
                                                     impulse=PUSH_IMPULSE))
    raise ValueError(f"unknown world {world!r}; one of {WORLDS}")


_MAX_RUNNERS = 8
"""Episode runners a worker keeps built."""
_CACHE: dict = {}
"""Per worker process: libraries and samplers by (library directory, fingerprint, template), runners by their
settings too (see ``balero.study.movements._WORKER_CACHE`` for why the fingerprint)."""


def _sampler(library_dir, fingerprint, template):
    from balero.conditioning import TemplateCatchSampler
    from balero.library import TemplateLibrary

    key = (library_dir, fingerprint, template)
    if key not in _CACHE:
        if (library_dir, fingerprint) not in _CACHE:
            for old in [k for k in _CACHE if k[0] == library_dir and k[1] != fingerprint]:
                del _CACHE[old]
            _CACHE[(library_dir, fingerprint)] = TemplateLibrary.load(library_dir)
        library = _CACHE[(library_dir, fingerprint)]
        _CACHE[key] = TemplateCatchSampler(library.model, template, sample_rate=library.sample_rate)
    return _CACHE[key]


def _runner(task, config, meshcat=None):
    """The task's EpisodeRunner: cached per settings in the worker, or a fresh one drawing in ``meshcat``."""
    from balero.sim.episode import EpisodeRunner
    from balero.sim.replanner import CatchReplanner, replan_config_for

    key = (task["library_dir"], task["fingerprint"], task["template"], task["component"], config,
           task["correction"], task["replanned"], repr(sorted(task["replan"].items())))
    if key not in _CACHE or meshcat is not None:
        replanner = None
        if task["replanned"]:
            sampler = _sampler(task["library_dir"], task["fingerprint"], task["template"]).sampler_of(
                task["component"])
            replanner = CatchReplanner(sampler, replan_config_for(config, **task["replan"]))
        runner = EpisodeRunner(config, correction=task["correction"], meshcat=meshcat, replanner=replanner)
        if meshcat is not None:
            return runner
        # each runner holds a built diagram; a push's world differs per movement, so keep only the latest few
        runners = [k for k in _CACHE if len(k) == 8]
        for old in runners[:max(len(runners) - _MAX_RUNNERS + 1, 0)]:
            del _CACHE[old]
        _CACHE[key] = runner
    return _CACHE[key]


def run_replan_episode(task: dict) -> dict:
    """One episode of a re-planning task (a worker of ``balero.study.episodes.execute``).

    ``task`` holds: library_dir, fingerprint, template, component, base (T, 14), eps (H,), lead_in, world,
    correction, replanned (False: the same movement open loop, as a TemplateSource), replan (ReplanConfig
    keyword arguments), seed; and optionally record (a replay's path) with caption (``replay_caption``'s keyword
    arguments). Returns the result fields as plain values, with "replan" (the re-planner's summary) for a
    re-planned episode and "error" for one refused or failed.
    """
    from balero.library import to_jsonable
    from balero.sim.reference_checks import ImplausibleReferenceError
    from balero.sim.replanner import PlannedMovement
    from balero.study.worker import FAILED_EPISODE, RESULT_FIELDS

    base, eps = np.asarray(task["base"]), np.asarray(task["eps"])
    sampler = _sampler(task["library_dir"], task["fingerprint"], task["template"]).sampler_of(task["component"])
    duration = (len(base) - 1) / sampler.sample_rate
    config = world_config(task["world"], duration, task["lead_in"])
    record = task.get("record")
    if record:
        from balero.study.worker import worker_meshcat

        runner = _runner(task, config, meshcat=worker_meshcat())
    else:
        runner = _runner(task, config)
    try:
        if task["replanned"]:
            result = runner.run(PlannedMovement(base, eps, task["lead_in"]), seed=task["seed"], record=record)
            if record and task.get("caption"):
                from balero.sim.meshcat_tools import replay_caption, set_caption

                set_caption(record, replay_caption(result, **task["caption"]))
        else:
            movement = base + np.einsum("h,htv->tv", eps, sampler.G)
            times = task["lead_in"] + sampler.times
            result = runner.run((times, movement), seed=task["seed"])
    except (RuntimeError, ImplausibleReferenceError) as err:
        return {**FAILED_EPISODE, "replan": None, "error": str(err).splitlines()[0][:200]}
    fields = to_jsonable({name: getattr(result, name, None) for name in RESULT_FIELDS})
    return {"error": None, **fields, "replan": to_jsonable(result.replan) if result.replan else None}


def replan_tasks(library_dir, fingerprint, template, plans, kind, lead_in, replan_options, seed):
    """The re-planning tasks of one template's draws of one ``kind`` ("conditioned" or "paper"): each draw open
    loop and re-planned in the ideal world; the conditioned ones also re-planned without the correction (an
    ablation), and open loop and re-planned in the other ``WORLDS``.

    Returns:
        (tasks, index): index entries (template, kind, world, replanned, correction).
    """
    tasks, index = [], []
    runs = [("ideal", False, True), ("ideal", True, True)]
    if kind == "conditioned":
        runs += [("ideal", True, False)] + [(w, r, True) for w in WORLDS[1:] for r in (False, True)]
    for i, plan in enumerate(plans):
        for world, replanned, correction in runs:
            tasks.append({"library_dir": str(library_dir), "fingerprint": fingerprint, "template": template,
                          "component": int(plan["component"]), "base": plan["base"], "eps": plan["eps"],
                          "lead_in": lead_in, "world": world, "correction": correction, "replanned": replanned,
                          "replan": dict(replan_options or {}), "seed": int(seed + i)})
            index.append((template, kind, world, replanned, correction))
    return tasks, index


def paper_plans(library, template, n, seed):
    """``n`` movements of ``template`` drawn the paper's way, split by the linear structure (component, base,
    eps), for re-planning; the seeds derive from ``seed`` and the template."""
    from balero.conditioning import TemplateCatchSampler

    sampler = TemplateCatchSampler(library.model, template, sample_rate=library.sample_rate)
    draws = sampler.paper_draws(np.random.SeedSequence([seed, 2, template]).spawn(n))
    return [{"component": c, "base": base, "eps": eps} for c, _, base, eps in draws]


def _rate(results):
    return float(np.mean([bool(r["caught"]) for r in results])) if results else float("nan")


def replanning_summary(pick, template, hidden_dim) -> dict:
    """The report's entry on re-planning of one template; ``pick(template, kind, world, replanned, correction)``
    returns those episodes' results."""
    conditioned = pick(template, "conditioned", "ideal", True, True)
    summaries = [r["replan"] for r in conditioned if r.get("replan")]

    def median(key):
        values = [s[key] for s in summaries]
        return float(np.median(values)) if values else float("nan")

    return {
        "n_rollouts": len(conditioned),
        "open_loop_catch_rate": _rate(pick(template, "conditioned", "ideal", False, True)),
        "replanned_catch_rate": _rate(conditioned),
        "replanned_without_correction_catch_rate": _rate(pick(template, "conditioned", "ideal", True, False)),
        "noisy_sensor_wrong_arm": {"open_loop_catch_rate": _rate(pick(template, "conditioned", "noisy_wrong_arm",
                                                                      False, True)),
                                   "replanned_catch_rate": _rate(pick(template, "conditioned", "noisy_wrong_arm",
                                                                      True, True))},
        "push": {"open_loop_catch_rate": _rate(pick(template, "conditioned", "push", False, True)),
                 "replanned_catch_rate": _rate(pick(template, "conditioned", "push", True, True))},
        "paper": {"n_rollouts": len(pick(template, "paper", "ideal", True, True)),
                  "open_loop_catch_rate": _rate(pick(template, "paper", "ideal", False, True)),
                  "replanned_catch_rate": _rate(pick(template, "paper", "ideal", True, True)),
                  # draws the door refuses open loop (past a joint limit), brought inside the limits re-planned
                  "limit_repairs": sum(bool((r.get("replan") or {}).get("limit_repair"))
                                       for r in pick(template, "paper", "ideal", True, True)),
                  "refused_open_loop": sum(r.get("error") is not None
                                           for r in pick(template, "paper", "ideal", False, True))},
        "eps_norm_planned_median": median("eps_norm_initial"),
        "eps_norm_replanned_median": median("eps_norm_final"),
        # the median norm of a standard normal draw in H dimensions
        "eps_norm_prior_median": float(np.sqrt(hidden_dim - 2.0 / 3.0)),
        "angle_change_rms_median": median("angle_change_rms"),
        # the whitened change of the state noise (ReplanConfig.future_noise); a prior draw's noise has norm about
        # sqrt(T H), its part along an update's directions about sqrt(7)
        "noise_change_norm_median": median("noise_change_norm"),
        "update_seconds_median": median("update_seconds_mean"),
        "update_seconds_max": float(np.max([s["update_seconds_max"] for s in summaries])) if summaries
        else float("nan"),
        "realtime_factor_median": float(np.median([r["realtime_factor"] for r in conditioned
                                                   if np.isfinite(r["realtime_factor"])]))
        if conditioned else float("nan"),
        "refused": sum(r.get("error") is not None for r in conditioned),
    }
