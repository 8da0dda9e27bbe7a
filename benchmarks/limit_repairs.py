"""How far the study's paper draws pass the joint limits, and what bringing them inside costs (docs/conditioning.md
§5.9).

Run: ``python benchmarks/limit_repairs.py LIBRARY [--seed 0] [--n 10]``.

Draws the study's paper movements of every template (``balero.study.replanning.paper_plans``, the same seeds), and
for each one the door of ``TemplateSource`` refuses for a joint limit, brings it inside the limits as
``CatchReplanner.SetPlan`` does (``CatchConditionedSampler.within_limits``). Prints per template the draws refused
and, over them, the steps taken and the whitened changes of eps and of the state noise (median and range).
"""

from __future__ import annotations

import argparse

import numpy as np

from balero.conditioning import TemplateCatchSampler
from balero.library import TemplateLibrary
from balero.sim.reference_checks import ImplausibleReferenceError, check_angles
from balero.study.replanning import paper_plans

LEAD_IN = 0.5


def _range(values):
    return f"{np.median(values):.2f} ({np.min(values):.2f}-{np.max(values):.2f})" if values else "-"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("library")
    parser.add_argument("--seed", type=int, default=0, help="the study's master seed")
    parser.add_argument("--n", type=int, default=10, help="paper draws per template (the study's n_rollouts)")
    args = parser.parse_args()
    library = TemplateLibrary.load(args.library)
    print("| template | refused at the door | steps | eps change | noise change |")
    print("|---|---|---|---|---|")
    total, every = 0, {"steps": [], "eps": [], "noise": []}
    for k in range(library.n_templates):
        sampler = TemplateCatchSampler(library.model, k, sample_rate=library.sample_rate)
        found = {"steps": [], "eps": [], "noise": []}
        for plan in paper_plans(library, k, args.n, args.seed):
            component = sampler.sampler_of(plan["component"])
            movement = plan["base"] + np.einsum("h,htv->tv", plan["eps"], component.G)
            try:
                check_angles(LEAD_IN + component.times, movement[:, :7])
                continue
            except ImplausibleReferenceError:
                pass
            _, eps, noise_change, steps = component.within_limits(plan["base"], plan["eps"])
            found["steps"].append(steps)
            found["eps"].append(float(np.linalg.norm(eps - plan["eps"])))
            found["noise"].append(0.0 if noise_change is None else float(np.linalg.norm(noise_change)))
        for key in every:
            every[key] += found[key]
        total += len(found["steps"])
        print(f"| T{k} | {len(found['steps'])} of {args.n} | {_range(found['steps'])} | {_range(found['eps'])} | "
              f"{_range(found['noise'])} |")
    print(f"\n{total} of {args.n * library.n_templates} paper draws refused at the door for a joint limit; brought "
          f"inside: steps {_range(every['steps'])}, eps change {_range(every['eps'])}, noise change "
          f"{_range(every['noise'])} (whitened units; median (range))")


if __name__ == "__main__":
    main()
