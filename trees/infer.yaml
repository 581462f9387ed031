# InFeR, informed: the IL-OOD policy leaf guarded by the CP-detection condition; on detection a recovery chosen from
# where the heatmap is OOD — rotate away from a single OOD side; when only the middle is OOD but the heatmap leans to
# one side, back up and turn away from it; else (nothing localised, e.g. a blackout) backtrack — each attempt then a
# re-check, retried up to t_max_tries before get_help. Node types: docs/nodes.md (`infer-bt nodes`).
name: infer
description: informed recovery (heatmap bins choose the macro-action)
parameters:            # defaults; a mission's detection/recovery sections override them
  n_consecutive: 3     # ticks above the band before detection
  k_clear: 3           # consecutive in-distribution ticks that end a recovery
  recheck_s: 1.0       # how long a re-check waits for them
  t_max_tries: 3       # recovery attempts before get_help
  reset_after_m: 2.0   # policy-driven progress after which the attempt count resets
  rotate_deg: 45.0
  rotate_rate: 0.8
  backtrack_m: 1.5
  lean_margin: 0.02    # heatmap centroid offset (-1..1) that counts as leaning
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
                  - FollowPolicy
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
                            - Selector:
                                name: Choose
                                memory: true
                                children:
                                  - Sequence:
                                      name: AwayFromRight
                                      memory: true
                                      children:
                                        - BinOOD: {name: RightOOD, bin: right}
                                        - Inverter: {name: LeftClear, child: {BinOOD: {name: LeftOOD, bin: left}}}
                                        - RotateLeft: {angle_deg: $rotate_deg, rate: $rotate_rate}
                                  - Sequence:
                                      name: AwayFromLeft
                                      memory: true
                                      children:
                                        - BinOOD: {name: LeftOOD, bin: left}
                                        - Inverter: {name: RightClear, child: {BinOOD: {name: RightOOD, bin: right}}}
                                        - RotateRight: {angle_deg: $rotate_deg, rate: $rotate_rate}
                                  - Sequence:
                                      name: BackAwayFromRight
                                      memory: true
                                      children:
                                        - HeatmapLeans: {name: LeansRight, side: right, margin: $lean_margin}
                                        - Backtrack: {distance_m: $backtrack_m}
                                        - RotateLeft: {angle_deg: $rotate_deg, rate: $rotate_rate}
                                  - Sequence:
                                      name: BackAwayFromLeft
                                      memory: true
                                      children:
                                        - HeatmapLeans: {name: LeansLeft, side: left, margin: $lean_margin}
                                        - Backtrack: {distance_m: $backtrack_m}
                                        - RotateRight: {angle_deg: $rotate_deg, rate: $rotate_rate}
                                  - Backtrack: {distance_m: $backtrack_m}
                            - Recheck: {k_clear: $k_clear, timeout_s: $recheck_s}
                            - ResumeNavigation
                  - GetHelp
