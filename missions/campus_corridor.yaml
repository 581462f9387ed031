# The indoor leg of campus_300m alone: the same world (routes and clutter are drawn segment by segment, so the
# corridor of a seed is the corridor of campus_300m's run of that seed) and its first failure, the clutter at 35 m by
# the corridor's corners. A fifth of the full run's time, for sweeping many seeds of its hardest recovery.
name: campus_corridor
seed: 4
tree: infer
policy: default
realism:
  preset: realistic   # a robot's flaws (docs/realism.md); `eval --preset ideal` gives the simulator's own world
world:
  style: campus
  segments:
    - {kind: corridor, length_m: 60, turns: 2}
    - {kind: plaza, length_m: 90}
    - {kind: park, length_m: 150}
detection:
  n_consecutive: 4   # as campus_300m
legs:
  - {name: indoor, end_m: 60, time_budget_s: 200}
failures:
  - {type: local_minimum, at_m: 35, side: right}       # stuck in clutter in the corridor
