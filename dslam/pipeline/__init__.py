"""The steps of one filter run, below :mod:`dslam.learn` (which runs them too) and
:mod:`dslam.experiments` (``dslam run`` is :func:`dslam.experiments.run.run_config`):

:mod:`.load` (the dataset a config names, checked) -> :mod:`.execute` (the stream on the device,
the compiled filter, its finite and :mod:`.health` checks) -> :mod:`.summary` (``summary.json``'s
numbers) -> :mod:`.outputs` (the run's files, with :mod:`.plots` and the car park's
:mod:`.thesis_tables`).
"""
