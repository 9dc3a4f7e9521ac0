"""Many scenarios into one run folder: the batch (``run``), the run folder's guards
(``runfolder``), the row and the spec every back end shares (``spec``), one scenario in its own
child process (``worker``, preloaded by ``warmup``), the scenario selection (``selection``), the
comparison of two runs (``compare``) and the back ends that run the scenarios (``backends/``)."""
