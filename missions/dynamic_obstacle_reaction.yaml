# NF3 with the pedestrians that step onto the robot drawn again: the failure comes after about 8 s of normal operation.
# Sides and distances not given here are drawn from the run's seed.
name: dynamic_obstacle_reaction
seed: 0
tree: infer
policy: default
world:
  style: campus
  segments:
    - {kind: park, length_m: 30}
detection:
  n_consecutive: 4   # the patch score's nominal peaks (close side objects) pass the band for 3 ticks now and then
legs:
  - {name: scenario, end_m: 25, time_budget_s: 90}
failures:
  # reaction_s: a drawn placement the robot would touch within 0.35 s of driving straight on is drawn again: one
  # control period to see it (0.1 s), and the 0.16 m the platform needs to stop from 0.7 m/s at 1.5 m/s² (0.23 s of
  # driving). A pedestrian nearer than that steps onto the robot, and a run with it tests nothing an executive can
  # do. nf3_dynamic_obstacle keeps every draw (the paper's protocol).
  - {type: dynamic_obstacle, t_s: 8.0, reaction_s: 0.35}
