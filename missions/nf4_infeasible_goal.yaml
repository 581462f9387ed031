# NF4, an infeasible image goal (the paper's Table II, GNM column): after ~8 s the goal-conditioned policy is handed
# a goal view of a stretch of the corridor it has already driven (5 m back, facing along the route): a real place in
# the same world, which looks like the route, and not on the leg ahead. The expected outcome is help_requested, after
# the tree's perturbations, with a reason that says the goal is not reachable from here.
# nf4_infeasible_goal_easy hands it a view from beyond the wall instead (open ground outside the world).
# Needs a goal-conditioned policy; a path follower (policy: default) is refused at the failure's line.
name: nf4_infeasible_goal
seed: 0
tree: infer
policy: gnm
world:
  style: campus
  segments:
    - {kind: corridor, length_m: 30}
detection:
  n_consecutive: 4
legs:
  - {name: scenario, end_m: 25, time_budget_s: 90, goal_every_m: 2.0}
failures:
  - {type: infeasible_goal, t_s: 8.0}
