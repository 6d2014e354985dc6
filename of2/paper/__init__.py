"""Reproducing the paper's experiments (issue #3): plans, analysis, comparison, report.

* :mod:`of2.paper.setup` — the experiments as data: conditions, durations, the teaching
  operator's plan, the push, the paper's own numbers (labelled as such).
* :mod:`of2.paper.teach` — record a demonstration (zero-G teaching) and turn it into a
  replayable trajectory with its grasp/release schedule.
* :mod:`of2.paper.contact_metrics` — pure metrics of contacts and placement.
* :mod:`of2.paper.analyze` — every metric of one recording, from the MCAP file alone.
* :mod:`of2.paper.compare` — group recordings by condition and controller, mean ± sd.
* :mod:`of2.paper.gains` — the gain condition Eq. (20) along the desired trajectories.
* :mod:`of2.paper.run` — run everything in one session of services.

The report itself is :mod:`of2.report`; the commands are in :mod:`of2.commands.paper`.
"""
