"""The closed-loop harness on libsumo and the ``mbappe`` command line.

- ``loop/``: one scenario, one 0.1 s tick at a time (SUMO session, observation, planner, tracker);
- ``batch/``: many scenarios into one run folder; ``batch/backends/``: where they run (local
  processes, Ray), each back end a file;
- ``cli/``: the ``mbappe`` commands, one file each;
- ``bench/``: ``mbappe bench``, the speed figures;
- ``studies/``: ``mbappe study``, the paper's tables as sets of runs;
- ``export/``: a run replayed in sumo-gui;
- ``faults/``: planners that fail on purpose and the soak that runs them.

docs/architecture.md follows one tick and one batch through these files.
"""
