"""Sim-to-real gap diagnosis (issue 5): where the model and the rover disagree, which
unmodelled effect explains it, and how far the gap shrinks.

* :mod:`.candidates` - the candidate library: force elements with parameters and bounds.
* :mod:`vertex_suspension.sim.injected` (the simulation layer) - effects injected into the
  simulated ("real", SYNTHETIC) rover.
* :mod:`.data` - the data containers (quasi-static sweeps, impulse runs), built from
  synthetic recordings or from rosbag2 bags.
* :mod:`.generate` - SYNTHETIC training / held-out data with effects injected.
* :mod:`.model`, :mod:`.fit` - batched model evaluation and the bounded least-squares fits.
* :mod:`.where` - residual localisation and tests; :mod:`.engine` - the diagnosis;
  :mod:`.report` - report.md, plots, report.json; :mod:`.blindtest`; :mod:`.cli`.
"""
