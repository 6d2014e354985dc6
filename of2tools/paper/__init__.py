"""Reproducing the paper's experiments (issue #3): plans, analysis, comparison, report.

* :mod:`of2tools.paper.experiments` — the experiments as data: conditions, durations, the teaching
  operator's plan, the push, the paper's own numbers (labelled as such).
* :mod:`of2tools.paper.teach` — record a demonstration (zero-G teaching) and turn it into a
  replayable trajectory with its grasp/release schedule.
* :mod:`of2.contact_metrics` (in the contract) — pure metrics of contacts and placement.
* :mod:`of2tools.paper.analyze` — read a recording, name its condition and controller; its
  metrics are :func:`of2.analysis.trial_metrics` (in the contract, shared with `of2.load`).
* :mod:`of2tools.paper.compare` — group recordings by condition and controller, mean ± sd.
* :mod:`of2tools.paper.gains` — the gain condition Eq. (20) along the desired trajectories.
* :mod:`of2tools.paper.run` — run everything in one session of services.

The report itself is :mod:`of2tools.report.build`; the commands are in :mod:`of2tools.commands.paper`.
"""
