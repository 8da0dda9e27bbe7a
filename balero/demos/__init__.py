"""balero.demos: the simulated presenter and its dataset of Balero demonstrations.

The paper learns from 124 human Balero trials recorded with VICON at 200 Hz (7 joint angles + 7 estimated
velocities). balero's presenter re-creates such data in the Drake world of :mod:`balero.sim`:

* nine **styles** (:mod:`balero.demos.styles`), after the paper's Fig. 2 clusters, each a few cup via-points
  with clamped-cubic (C2) timing; nominals found by CMA-ES (:mod:`balero.demos.search`) and shipped in
  ``data/nominals.json``;
* **human variability** (:mod:`balero.demos.variability`): tempo, per-axis amplitude, via-point scatter,
  posture, signal-dependent motor noise, and a visual correction of the catch;
* **inverse kinematics** with a natural posture on balero.sim's control plant (:mod:`balero.demos.ik`);
* every kept trial **caught in the Drake world** by ``balero.sim.simulate_episode(..., correction=False)``
  (:mod:`balero.demos.generate`);
* a motion-capture style **recording** (:mod:`balero.demos.recording`): 200 Hz, 0.3-0.5 degree angle noise,
  Savitzky-Golay velocity estimates, and this **cut rule**: movement onset (detected in the recording: first
  frame where a smoothed joint speed exceeds 0.3 rad/s) minus 0.10 s, up to 0.40 s after the declared catch
  (0.7 s after the ball entered the cup), so lengths vary from trial to trial (about 1.4-3.0 s);
* the **dataset** container and file format (:mod:`balero.demos.dataset`), figures
  (:mod:`balero.demos.figures`) and the ``balero demos`` command (:mod:`balero.demos.cli`).

Quick use::

    import balero.demos
    data = balero.demos.load_default()      # 124 trials, seconds
    data.sequences[0].shape                 # (T_0, 14), T_0 frames at 200 Hz
    data.style_names[data.labels[0]]
    balero.sim.simulate_episode(data.commanded[0], correction=False).caught   # True
"""

from balero.demos.dataset import (
    FORMAT_VERSION,
    Demonstrations,
    default_path,
    load,
    load_default,
    save,
    validate,
)
from balero.demos.styles import N_STYLES, STYLE_NAMES, StyleParams, load_nominals

__all__ = ["Demonstrations", "FORMAT_VERSION", "N_STYLES", "STYLE_NAMES", "StyleParams", "default_path", "load",
           "load_default", "load_nominals", "save", "validate"]
