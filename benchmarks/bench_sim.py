"""Speed of the Balero world: CPU real-time factor of a 3 s episode, with a breakdown, at 1 ms and 2 ms.

Run: ``python benchmarks/bench_sim.py [--repeats 3]``. Prints, for each time step, the CPU-time real-time factor
(3 s simulated / CPU s, best of ``--repeats``) of the same 3 s scripted-catch episode in diagrams that add one
piece at a time, side by side, so the ratios show where the time goes; then the cost per ``simulate_episode``
call (cached diagram), as a CMA-ES search would see it. Target (issue 3): the whole diagram >= 3x faster than
real time in CPU time at 1 ms.

The template source is a Python LeafSystem (``TemplateSource``, the reference in a context parameter); to show its
cost, the table also runs the same diagrams with Drake's C++ ``TrajectorySource`` on the same trajectory in its
place (``CppTrajectorySource`` below, the source's earlier implementation).
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from pydrake.systems.framework import Diagram, DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource, Demultiplexer, TrajectorySource

from balero.sim import BaleroConfig, MakeBaleroDiagram, SetBaleroInitialState, scripted_catch, simulate_episode
from balero.sim.template_source import TemplateSource, smooth_joint_trajectory

EPISODE = 3.0


class CppTrajectorySource(Diagram):
    """The C++ comparison: Drake's TrajectorySource (value and two derivatives, zero beyond the limits) split into
    the same ``desired_state`` (14) and ``desired_acceleration`` (7) ports as ``TemplateSource``."""

    def __init__(self, trajectory):
        super().__init__()
        builder = DiagramBuilder()
        source = builder.AddNamedSystem("trajectory", TrajectorySource(
            trajectory, output_derivative_order=2, zero_derivatives_beyond_limits=True))
        split = builder.AddNamedSystem("split", Demultiplexer([14, 7]))
        builder.Connect(source.get_output_port(), split.get_input_port())
        self._state = builder.ExportOutput(split.get_output_port(0), "desired_state")
        self._acceleration = builder.ExportOutput(split.get_output_port(1), "desired_acceleration")
        builder.BuildInto(self)
        self.set_name("template_source")

    def get_desired_state_output_port(self):
        return self.get_output_port(self._state)

    def get_desired_acceleration_output_port(self):
        return self.get_output_port(self._acceleration)


def _time_diagram(config, *, cpp_source=False, log=False, detector=False, correction=False) -> float:
    """CPU seconds to simulate EPISODE s of the scripted catch in a diagram with the given parts (one run)."""
    times, q = scripted_catch()
    trajectory = smooth_joint_trajectory(times, q)
    source = CppTrajectorySource(trajectory) if cpp_source else TemplateSource(trajectory)
    parts = MakeBaleroDiagram(config, source, correction=correction, log=log, catch_detector=detector)
    simulator = parts.CreateSimulator()
    context = simulator.get_mutable_context()
    SetBaleroInitialState(parts.scene, parts.scene.plant.GetMyMutableContextFromRoot(context), q[0])
    simulator.Initialize()
    c0 = time.process_time()
    simulator.AdvanceTo(EPISODE)
    return time.process_time() - c0


def _time_plant_only(config) -> float:
    """CPU seconds for EPISODE s of the plant alone, gravity compensation torque held constant (one run)."""
    from pydrake.systems.analysis import Simulator

    from balero.sim import AddBaleroScene, MakeControlPlant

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
    return time.process_time() - c0


def _time_source_calcs(n_steps: int = 20000) -> float:
    """CPU microseconds per step for the TemplateSource alone: set a new time, Eval both outputs."""
    times, q = scripted_catch()
    source = TemplateSource(smooth_joint_trajectory(times, q))
    context = source.CreateDefaultContext()
    state, acceleration = source.get_desired_state_output_port(), source.get_desired_acceleration_output_port()
    c0 = time.process_time()
    for t in np.linspace(0.0, times[-1], n_steps):
        context.SetTime(t)
        state.Eval(context)
        acceleration.Eval(context)
    return (time.process_time() - c0) / n_steps * 1e6


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    steps = (1e-3, 2e-3)
    whole = dict(log=True, detector=True, correction=True)
    rows = [
        ("plant only (string, ball, contact; constant torque)", _time_plant_only),
        ("+ C++ TrajectorySource + InverseDynamicsController", lambda c: _time_diagram(c, cpp_source=True)),
        ("  the same with TemplateSource (Python LeafSystem) instead", _time_diagram),
        ("+ metric loggers (5 VectorLogSinks, every step)", lambda c: _time_diagram(c, log=True)),
        ("+ CatchDetector (Python, 100 Hz)", lambda c: _time_diagram(c, log=True, detector=True)),
        ("+ JacobianTransposeCorrection (Python, every step) = whole diagram", lambda c: _time_diagram(c, **whole)),
        ("  whole diagram, C++ TrajectorySource instead of TemplateSource",
         lambda c: _time_diagram(c, cpp_source=True, **whole)),
    ]
    names = [name for name, _ in rows]
    # Best of the repeats, the rows run round-robin so that a change in the machine's load (it is shared) hits
    # every row alike and the side-by-side ratios stay fair.
    results = {}
    for dt in steps:
        config = BaleroConfig(time_step=dt, stop_after_catch=None)
        for _ in range(args.repeats):
            for name, fn in rows:
                results[(name, dt)] = min(results.get((name, dt), np.inf), fn(config))
    print(f"CPU real-time factor of a {EPISODE:.0f} s scripted-catch episode (simulated s / CPU s, best of "
          f"{args.repeats}); higher is faster")
    header = f"{'diagram':68s}" + "".join(f"{f'{dt * 1e3:.0f} ms':>16s}" for dt in steps)
    print(header)
    print("-" * len(header))
    for name in names:
        cells = [f"{EPISODE / results[(name, dt)]:8.2f}x {results[(name, dt)] / (EPISODE / dt) * 1e6:5.0f}us"
                 for dt in steps]
        print(f"{name:68s}" + "".join(f"{c:>16s}" for c in cells))
    print("(each cell: CPU real-time factor, then CPU microseconds per plant step)")
    for dt in steps:
        cpu = [results[(name, dt)] for name in names[:6]]
        shares = np.diff([0.0] + cpu) / cpu[-1] * 100
        print(f"{dt * 1e3:.0f} ms breakdown of the whole diagram's CPU time: " + ", ".join(
            f"{label} {share:.0f}%" for label, share in zip(
                ("plant", "controller (+C++ source)", "Python source over C++", "loggers", "detector", "correction"),
                shares)))
        per_step = (results[(names[5], dt)] - results[(names[6], dt)]) / (EPISODE / dt) * 1e6
        print(f"{dt * 1e3:.0f} ms TemplateSource over the C++ TrajectorySource in the whole diagram: "
              f"{per_step:+.1f} us per step; whole diagram {EPISODE / results[(names[5], dt)]:.2f}x (Python source) vs "
              f"{EPISODE / results[(names[6], dt)]:.2f}x (C++ source) real time")
    print(f"TemplateSource alone (dut, no diagram): {_time_source_calcs():.1f} us CPU per step to evaluate both "
          "outputs at a new time")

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
