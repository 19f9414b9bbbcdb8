"""Experiments: the paper's HT / HP / AutoRL comparison as three studies, run and reported.

`experiment` (the TOML model and its arms), `runner` (`autorl run`: local service and workers,
or a server), `processes` (those processes), `progress` (the live display), `report` (the
numbers), `plots`, `artifacts` (best policies, re-evaluation) and `video`. docs/experiments.md
has the commands and the file format.
"""
