# Scenario mission on the paper's protocol: the failure comes after about 8 s of normal operation.
# Sides and distances not given here are drawn from the run's seed.
name: nf2_local_minimum
seed: 0
tree: infer
policy: default
world:
  style: campus
  segments:
    - {kind: plaza, length_m: 30}
detection:
  n_consecutive: 4   # the patch score's nominal peaks (close side objects) pass the band for 3 ticks now and then
legs:
  - {name: scenario, end_m: 25, time_budget_s: 90}
failures:
  - {type: local_minimum, t_s: 8.0}
