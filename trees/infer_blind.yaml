# InFeR, blind (the paper's ablation): the same tree, but each recovery attempt is a seeded random choice among the
# three corrective actions, ignoring the heatmap. Node types: docs/nodes.md (`infer-bt nodes`); a parameter left
# out follows the tree parameter it is declared with.
name: infer_blind
description: blind recovery (random macro-action)
parameters:             # exposed to missions (recovery: / detection:); defaults and ranges: `infer-bt nodes`
  - n_consecutive       # ticks above the band before detection
  - caution_v           # m/s cap while a sudden onset is seen but detection is not yet confirmed
  - k_clear             # consecutive in-distribution ticks that end a recovery
  - recheck_s           # how long a re-check waits for them
  - t_max_tries         # recovery attempts before get_help
  - reset_after_m       # progress past the first detection after which the attempt count resets
  - rotate_deg          # a sidestep's turn
  - rotate_rate         # rad/s of the turn
  - advance_m           # sidestep: straight advance after the turn ...
  - advance_speed       # m/s, the advance and the pass
  - turn_back           # ... the turn back to the original heading ...
  - pass_m              # ... and a straight pass along it
  - grace_m             # after a recovery, OOD only beside the robot does not re-trigger for this long
  - backtrack_m         # path length a backtrack retraces
  - backtrack_speed     # m/s reversing cap
  - goal_radius_m       # a leg's goal counts as reached this near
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
            - Sequence:
                name: Navigate
                memory: false
                children:
                  - InDistribution: {n_consecutive: $n_consecutive}
                  - FollowPolicy: {caution_v: $caution_v}
            - Selector:
                name: Recover
                memory: false
                children:
                  - RecoveryRetry:
                      num_failures: $t_max_tries
                      reset_after_m: $reset_after_m
                      child:
                        Sequence:
                          name: Attempt
                          memory: true
                          children:
                            - RandomChoice:
                                name: Choose
                                children:
                                  - RotateLeft: {clearance_m: 0.0}    # no guard: the paper's macro-actions
                                  - RotateRight: {clearance_m: 0.0}
                                  - Backtrack: {clearance_m: 0.0}
                            - Recheck: {k_clear: $k_clear, timeout_s: $recheck_s, accept_beside: true}
                            - ResumeNavigation: {grace_m: $grace_m}
                  - GetHelp
