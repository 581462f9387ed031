# InFeR, blind (the paper's ablation): the same tree, but each recovery attempt is a seeded random choice among the
# three corrective actions, ignoring the heatmap. Node types: docs/nodes.md (`infer-bt nodes`).
name: infer_blind
description: blind recovery (random macro-action)
parameters:            # defaults; a mission's detection/recovery sections override them
  n_consecutive: 3     # ticks above the band before detection
  caution_v: 0.25     # m/s cap while a sudden onset is seen but detection is not yet confirmed
  k_clear: 3           # consecutive in-distribution ticks that end a recovery
  recheck_s: 0.3       # how long a re-check waits for them
  t_max_tries: 3       # recovery attempts before get_help
  reset_after_m: 3.0
  rotate_deg: 45.0
  rotate_rate: 1.5
  advance_m: 1.2
  advance_speed: 0.8
  turn_back: true
  pass_m: 2.0
  grace_m: 1.5
  backtrack_m: 1.0
  backtrack_speed: 0.5
  goal_radius_m: 1.0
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
                                  - RotateLeft: {angle_deg: $rotate_deg, rate: $rotate_rate, advance_m: $advance_m, advance_speed: $advance_speed, turn_back: $turn_back, pass_m: $pass_m}
                                  - RotateRight: {angle_deg: $rotate_deg, rate: $rotate_rate, advance_m: $advance_m, advance_speed: $advance_speed, turn_back: $turn_back, pass_m: $pass_m}
                                  - Backtrack: {distance_m: $backtrack_m, max_speed: $backtrack_speed}
                            - Recheck: {k_clear: $k_clear, timeout_s: $recheck_s, accept_beside: true}
                            - ResumeNavigation: {grace_m: $grace_m}
                  - GetHelp
