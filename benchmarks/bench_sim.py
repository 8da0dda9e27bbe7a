"""Speed of the Balero world: CPU real-time factor of a 3 s episode, with a breakdown, at 1 ms and 2 ms.

Run: ``python benchmarks/bench_sim.py [--repeats 3]``. Prints, for each time step, the CPU-time real-time factor
(3 s simulated / CPU s, best of ``--repeats``) of the same 3 s scripted-catch episode in diagrams that add one
piece at a time, side by side, so the ratios show where the time goes; then the cost per ``simulate_episode``
call (cached diagram), as a CMA-ES search would see it. Target (issue 3): the whole diagram >= 3x faster than
real time in CPU time at 1 ms.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from pydrake.systems.primitives import ConstantVectorSource

from balero.sim import BaleroConfig, MakeBaleroDiagram, SetBaleroInitialState, scripted_catch, simulate_episode
from balero.sim.template_source import TemplateSource, smooth_joint_trajectory

EPISODE = 3.0


def _time_diagram(config, *, log=False, detector=False, correction=False, repeats=3) -> float:
    """Best CPU seconds to simulate EPISODE s of the scripted catch in a diagram with the given parts."""
    times, q = scripted_catch()
    trajectory = smooth_joint_trajectory(times, q)
    best = np.inf
    for _ in range(repeats):
        parts = MakeBaleroDiagram(config, TemplateSource(trajectory), correction=correction, log=log,
                                  catch_detector=detector)
        simulator = parts.CreateSimulator()
        context = simulator.get_mutable_context()
        SetBaleroInitialState(parts.scene, parts.scene.plant.GetMyMutableContextFromRoot(context), q[0])
        simulator.Initialize()
        c0 = time.process_time()
        simulator.AdvanceTo(EPISODE)
        best = min(best, time.process_time() - c0)
    return best


def _time_plant_only(config, repeats=3) -> float:
    """Best CPU seconds for EPISODE s of the plant alone (gravity compensation torque held constant)."""
    from pydrake.systems.analysis import Simulator
    from pydrake.systems.framework import DiagramBuilder

    from balero.sim import AddBaleroScene, MakeControlPlant

    best = np.inf
    for _ in range(repeats):
        builder = DiagramBuilder()
        scene = AddBaleroScene(builder, config)
        cplant = MakeControlPlant(config)
        ccontext = cplant.CreateDefaultContext()
        cplant.SetPositions(ccontext, np.asarray(config.q0))
        tau_g = -cplant.CalcGravityGeneralizedForces(ccontext)
        torque = builder.AddSystem(ConstantVectorSource(tau_g))
        builder.Connect(torque.get_output_port(), scene.plant.get_actuation_input_port(scene.arm))
        diagram = builder.Build()
        simulator = Simulator(diagram)
        simulator.Initialize()
        c0 = time.process_time()
        simulator.AdvanceTo(EPISODE)
        best = min(best, time.process_time() - c0)
    return best


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    steps = (1e-3, 2e-3)
    rows = [
        ("plant only (string, ball, contact; constant torque)", lambda c: _time_plant_only(c, args.repeats)),
        ("+ C++ template source + InverseDynamicsController",
         lambda c: _time_diagram(c, repeats=args.repeats)),
        ("+ metric loggers (5 VectorLogSinks, every step)",
         lambda c: _time_diagram(c, log=True, repeats=args.repeats)),
        ("+ CatchDetector (Python, 100 Hz)",
         lambda c: _time_diagram(c, log=True, detector=True, repeats=args.repeats)),
        ("+ JacobianTransposeCorrection (Python, every step) = whole diagram",
         lambda c: _time_diagram(c, log=True, detector=True, correction=True, repeats=args.repeats)),
    ]
    print(f"CPU real-time factor of a {EPISODE:.0f} s scripted-catch episode (simulated s / CPU s, best of "
          f"{args.repeats}); higher is faster")
    header = f"{'diagram':68s}" + "".join(f"{f'{dt * 1e3:.0f} ms':>16s}" for dt in steps)
    print(header)
    print("-" * len(header))
    results = {}
    for name, fn in rows:
        cells = []
        for dt in steps:
            config = BaleroConfig(time_step=dt, stop_after_catch=None)
            cpu = fn(config)
            results[(name, dt)] = cpu
            cells.append(f"{EPISODE / cpu:8.2f}x {cpu * 1e3 / (EPISODE / dt) * 1e3:5.0f}us")
        print(f"{name:68s}" + "".join(f"{c:>16s}" for c in cells))
    print("(each cell: CPU real-time factor, then CPU microseconds per plant step)")
    for dt in steps:
        cpu = [results[(name, dt)] for name, _ in rows]
        shares = np.diff([0.0] + cpu) / cpu[-1] * 100
        print(f"{dt * 1e3:.0f} ms breakdown of the whole diagram's CPU time: " + ", ".join(
            f"{label} {share:.0f}%" for label, share in zip(
                ("plant", "source+controller", "loggers", "detector", "correction"), shares)))

    print()
    print("simulate_episode (cached diagram; includes the reference fit, reset, early stops and the metrics)")
    for dt in steps:
        config = BaleroConfig(time_step=dt)
        ref = scripted_catch()
        c0 = time.process_time()
        simulate_episode(ref, config=config)  # builds and caches the diagram
        first = time.process_time() - c0
        for label, reference in (("catch", ref), ("miss", scripted_catch(dodge=0.0)),
                                 ("late miss", scripted_catch(launch_speed=3.6, return_time=0.58))):
            cpus, sims = [], []
            for _ in range(args.repeats):
                c0 = time.process_time()
                result = simulate_episode(reference, config=config)
                cpus.append(time.process_time() - c0)
                sims.append(result.duration)
            print(f"  {dt * 1e3:.0f} ms {label:10s}: {min(cpus) * 1e3:6.0f} ms CPU per episode for "
                  f"{sims[0]:.2f} s simulated ({result.stop_reason}); first call incl. build {first * 1e3:.0f} ms")


if __name__ == "__main__":
    main()
