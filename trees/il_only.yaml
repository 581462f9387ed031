# The baseline: the imitation-learned policy alone, no detection and no recovery. The perception still runs (so the
# trace shows the score against the band), but nothing acts on it — this is the tree that shows the failures.
name: il_only
description: the plain IL policy, no detection
parameters:
  - n_consecutive      # ticks of the perception's bins and lean window (traced; nothing acts on it)
  - goal_radius_m      # a leg's goal counts as reached this near
root:
  Sequence:
    name: Tick
    memory: false
    children:
      - Perceive: {window: $n_consecutive}
      - Selector:
          name: Mission
          memory: false
          children:
            - LegReached: {radius_m: $goal_radius_m}
            - FollowPolicy
