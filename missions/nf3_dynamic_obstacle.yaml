# Scenario mission on the paper's protocol: the failure comes after about 8 s of normal operation.
# Sides and distances not given here are drawn from the run's seed.
name: nf3_dynamic_obstacle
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
  # every draw kept (reaction_s: 0), the paper's protocol: a pedestrian may step in 0.1 s from contact, where no stop
  # can prevent it. `dynamic_obstacle_reaction` redraws those (reaction_s: 0.35).
  - {type: dynamic_obstacle, t_s: 8.0}
