"""
What every controller plugs into: the car model, the lockstep, the simulator and scenarios.

* :mod:`merlin.sim.model`: car-like kinematics (2.20) and limits (3.5);
* :mod:`merlin.sim.lockstep`: the step protocol (docs/lockstep.md), used by
  the sim, the sources and the controllers;
* :mod:`merlin.sim.params`: the shared parameter tables and validators;
* :mod:`merlin.sim.sim_node`: robots on sim time;
* :mod:`merlin.sim.scenario`: scenario files, key checks, process lists and
  the controller plug-ins (``merlin.scenario_controllers`` entry points);
* :mod:`merlin.sim.runner`: ``merlin scenario`` (processes, discovery
  profile, progress, summary, recording, plots);
* :mod:`merlin.sim.recorder` and :mod:`merlin.sim.record`: MCAP recording.

Nothing here imports a controller package (``merlin_formation``,
``merlin_convoy``): they plug in.
"""
