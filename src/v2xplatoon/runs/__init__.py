"""The run machinery: train specs, resumable run folders, execution backends and job functions.

* :mod:`~v2xplatoon.runs.spec`: :class:`~v2xplatoon.runs.spec.TrainSpec`, read from TOML
  or a run folder, and the policies a finished run holds;
* :mod:`~v2xplatoon.runs.folder`: every file and folder name of run and results folders;
* :mod:`~v2xplatoon.runs.train`: the training and DDPG-baseline job functions;
* :mod:`~v2xplatoon.runs.backends`: serial, process-pool and Ray execution of jobs;
* :mod:`~v2xplatoon.runs.jobs`: a reference-controller job; :mod:`~v2xplatoon.runs.progress`:
  the step progress bar.
"""
