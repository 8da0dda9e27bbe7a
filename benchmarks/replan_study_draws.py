"""A study's own catch-conditioned draws of one template, open loop and re-planned, one episode at a time.

``balero run`` searches each template's catch-conditioned movements from seeds of its master seed and executes
each open loop and re-planned (``balero.study``); this script searches the same movements again for one template
(``balero.study.movements.template_seeds``, ``search_template``) and runs each in the ideal world, open loop and
re-planned with the episode seed the study uses, so that a figure of ``report.json`` can be followed draw by
draw. ``--updates`` prints every re-planning update (time, kind, predicted catch, entry offset, residual, step,
step fraction); ``--set FIELD=VALUE`` changes the re-planner's settings (``ReplanConfig``) as in
``replan_catches.py``; ``--no-redraw`` searches each draw's first component only (``component_draws=1``, the
study before the component was conditioned on the catch).

Run::

    python benchmarks/replan_study_draws.py balero-out/library --template 4
    python benchmarks/replan_study_draws.py balero-out/library --template 6 --draws 9 --set run_down=none
    python benchmarks/replan_study_draws.py balero-out/library --template 4 --draws 1 --updates --set line_search=false
"""

from __future__ import annotations

import argparse

import numpy as np

import balero.replanning as replanning
from balero.conditioning import TemplateCatchSampler
from balero.library import TemplateLibrary
from balero.replanning import add_settings_argument
from balero.sim.episode import EpisodeRunner
from balero.sim.replanner import CatchReplanner, PlannedMovement, replan_config_for
from balero.study.config import StudyConfig
from balero.study.movements import search_template, template_seeds
from balero.study.replanning import world_config

UPDATES: list = []
"""Each re-planning update's record (``Plan.history``'s last entry), while ``--updates`` collects them."""


def _recording_update(update):
    def wrapped(self, plan, *args, **kwargs):
        new = update(self, plan, *args, **kwargs)
        if new.history and len(new.history) > len(plan.history):
            UPDATES.append(new.history[-1])
        return new
    return wrapped


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("library")
    parser.add_argument("--template", type=int, required=True)
    parser.add_argument("--draws", type=int, nargs="+", help="which of the template's draws (default all)")
    parser.add_argument("--seed", type=int, default=StudyConfig().seed, help="the study's master seed")
    parser.add_argument("--n", type=int, default=StudyConfig().n_rollouts, help="the study's draws per template")
    parser.add_argument("--updates", action="store_true", help="print every re-planning update")
    parser.add_argument("--no-redraw", action="store_true", help="search each draw's first component only")
    add_settings_argument(parser)
    args = parser.parse_args()
    settings = dict(args.set)
    library = TemplateLibrary.load(args.library)
    lead_in = StudyConfig().lead_in
    seeds = template_seeds(args.seed, library.n_templates, args.template, args.n)
    options = {"component_draws": 1} if args.no_redraw else {}
    found = search_template(args.library, args.template, seeds, options)
    sampler = TemplateCatchSampler(library.model, args.template, sample_rate=library.sample_rate)
    if args.updates:
        replanning.CatchReplanningModel.update = _recording_update(replanning.CatchReplanningModel.update)
    caught = [0, 0]
    draws = args.draws if args.draws is not None else range(args.n)
    for i in draws:
        _, info, plan = found[i]
        component = sampler.sampler_of(plan["component"])
        config = world_config("ideal", (len(plan["base"]) - 1) / library.sample_rate, lead_in)
        movement = plan["base"] + np.einsum("h,htv->tv", plan["eps"], component.G)
        open_loop = EpisodeRunner(config).run((lead_in + component.times, movement), seed=i)
        UPDATES.clear()
        replanner = CatchReplanner(component, replan_config_for(config, **settings))
        result = EpisodeRunner(config, replanner=replanner).run(PlannedMovement(plan["base"], plan["eps"], lead_in),
                                                                seed=i)
        caught[0] += open_loop.caught
        caught[1] += result.caught
        print(f"T{args.template} draw {i}: component {plan['component']} (drawn {info['component_draws']}x, search "
              f"predicted a catch: {info['predicted_catch']}); open loop caught {open_loop.caught} (closest "
              f"{open_loop.min_ball_cup_distance:.3f} m); re-planned caught {result.caught} (closest "
              f"{result.min_ball_cup_distance:.3f} m), |eps| {result.replan['eps_norm_initial']:.2f} -> "
              f"{result.replan['eps_norm_final']:.2f}", flush=True)
        for u in UPDATES:
            fields = [f"t {u['t']:.2f}", u["kind"], f"catch {int(bool(u.get('predicted_catch')))}"]
            for name, scale, unit in (("entry_offset", 1e3, "mm"), ("residual", 1e3, "mm"), ("step_norm", 1, "")):
                if name in u and np.isfinite(u[name]):
                    fields.append(f"{name} {scale * u[name]:.1f}{unit}")
            if "step_fraction" in u:
                fields.append(f"fraction {u['step_fraction']:g}")
            if u.get("limits"):
                fields.append("a step would pass a joint limit")
            print("    " + ", ".join(fields))
    print(f"T{args.template}: open loop {caught[0]}/{len(draws)}, re-planned {caught[1]}/{len(draws)}")


if __name__ == "__main__":
    main()
