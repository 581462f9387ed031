# NF4, the easy variant: the infeasible goal is a view from 1.5 m beyond the corridor's wall, 3 m ahead: open
# ground outside the world, unlike anything on the route. nf4_infeasible_goal hands the policy a view from inside
# the world instead (a stretch already driven). The expected outcome is help_requested, with the reason.
# Needs a goal-conditioned policy; a path follower (policy: default) is refused at the failure's line.
name: nf4_infeasible_goal_easy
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
  - {type: infeasible_goal, t_s: 8.0, goal: beyond_wall}
