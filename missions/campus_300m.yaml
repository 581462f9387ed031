# The long-range run (in the spirit of the paper's 300 m route): indoor corridor, cluttered plaza, park path,
# with recoverable failures along the way. Route distances are metres from the start along the centreline.
name: campus_300m
seed: 4   # the main job's run; `infer-bt eval campus_300m` runs other seeds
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
  n_consecutive: 4   # the patch score's nominal peaks (close side objects) pass the band for 3 ticks now and then
legs:
  - {name: indoor, end_m: 60, time_budget_s: 200}
  - {name: plaza, end_m: 150, time_budget_s: 250}
  - {name: park, end_m: 300, time_budget_s: 400}
failures:
  - {type: local_minimum, at_m: 35, side: right}       # stuck in clutter in the corridor
  # someone steps in close in the plaza (and later in the park) — not onto the robot: at least 1 s of driving away
  - {type: dynamic_obstacle, at_m: 105, side: left, reaction_s: 1.0}
  - {type: local_minimum, at_m: 215, side: left}       # clutter across the park path
  - {type: dynamic_obstacle, at_m: 265, side: right, reaction_s: 1.0}
