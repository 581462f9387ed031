# InFeR, informed: the IL-OOD policy leaf guarded by the CP-detection condition; on detection a recovery chosen from
# where the heatmap is OOD — rotate_left when only the right bin is OOD, rotate_right when only the left is; when the
# middle is OOD (and not both sides), rotate away from where the trouble sits inside the middle camera; otherwise
# (nothing localised: a blackout, both sides, or trouble centred ahead such as a barrier across the path) backtrack.
# Trouble that appeared suddenly beside the robot (the onset or change channel: a pedestrian stepping in) is first waited out,
# since it may move off. A rotation is a sidestep by default (turn, advance, turn back, pass): the IL policy cannot
# itself steer round what it turned away from. Each attempt is followed by a re-check, retried up to t_max_tries
# before get_help — or sooner when, after an attempt, the whole view is OOD and unchanged (it moved with the robot).
# Node types: docs/nodes.md (`infer-bt nodes`).
name: infer
description: informed recovery (heatmap bins choose the macro-action)
parameters:            # defaults; a mission's detection/recovery sections override them
  n_consecutive: 3     # ticks above the band before detection
  caution_v: 0.25     # m/s cap while a sudden onset is seen but detection is not yet confirmed
  k_clear: 3           # consecutive in-distribution ticks that end a recovery
  recheck_s: 0.3       # how long a re-check waits for them
  t_max_tries: 3       # recovery attempts before get_help
  reset_after_m: 3.0   # progress past the first detection after which the attempt count resets (> grace_m)
  rotate_deg: 45.0
  rotate_rate: 1.5
  advance_m: 1.2       # sidestep: straight advance after the turn ...
  advance_speed: 0.8   # m/s, the advance and the pass
  turn_back: true      # ... and the turn back to the original heading
  pass_m: 2.0          # ... and a straight pass along the original heading, past what it side-stepped
  wait_s: 6.0          # after a sudden, localised onset: first stand still up to this long for it to clear
  max_sidesteps: 1    # sidesteps per recovery episode; later attempts backtrack (undoing the sidestep first)
  grace_m: 1.5         # after a recovery, OOD only beside the robot does not re-trigger for this long
  backtrack_m: 1.0
  backtrack_speed: 0.5 # m/s reversing cap
  lean_margin: 0.02    # heatmap centroid offset (-1..1) that counts as leaning
  middle_lean_margin: 0.15  # ... inside the middle camera: a barrier right across the path sits centred, clutter with a gap leans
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
                            - Inverter:           # a view still OOD everywhere and unchanged after an attempt
                                name: WorthATry   # moved the robot: the trouble moves with it (a camera)
                                child: {FrozenView: {max_change: 0.05}}
                            - Selector:
                                name: Choose
                                memory: true
                                children:
                                  - Sequence:
                                      name: WaitOnset
                                      memory: true
                                      children:
                                        - AttemptsBelow: {n: 1}
                                        - SuddenOnset
                                        - Wait: {max_s: $wait_s, k_clear: $k_clear}
                                  - SubTree: {ID: Sidestep}
                                  - Backtrack: {distance_m: $backtrack_m, max_speed: $backtrack_speed}
                            - Recheck: {k_clear: $k_clear, timeout_s: $recheck_s, accept_beside: true}
                            - ResumeNavigation: {grace_m: $grace_m}
                  - GetHelp
subtrees:
  # Rotate away from where the heatmap says the trouble is — once per recovery episode.
  Sidestep:
    Sequence:
      name: Step
      memory: true
      children:
        - AttemptsBelow: {n: $max_sidesteps}
        - Selector:
            name: SideChoice
            memory: true
            children:
              - Sequence:
                  name: AwayFromRight     # beside, on the right only (the middle clear)
                  memory: true
                  children:
                    - BinOOD: {name: RightOOD, bin: right}
                    - Inverter: {name: LeftClear, child: {BinOOD: {name: LeftOOD, bin: left}}}
                    - Inverter: {name: MiddleClear, child: {BinOOD: {name: MiddleOOD, bin: middle}}}
                    - RotateLeft: &step_left {angle_deg: $rotate_deg, rate: $rotate_rate, advance_m: $advance_m, advance_speed: $advance_speed, turn_back: $turn_back, pass_m: $pass_m}
              - Sequence:
                  name: AwayFromLeft
                  memory: true
                  children:
                    - BinOOD: {name: LeftOOD, bin: left}
                    - Inverter: {name: RightClear, child: {BinOOD: {name: RightOOD, bin: right}}}
                    - Inverter: {name: MiddleClear, child: {BinOOD: {name: MiddleOOD, bin: middle}}}
                    - RotateRight: &step_right {angle_deg: $rotate_deg, rate: $rotate_rate, advance_m: $advance_m, advance_speed: $advance_speed, turn_back: $turn_back, pass_m: $pass_m}
              - Sequence:
                  name: AheadLeansRight   # ahead: steer by where it sits inside the middle camera
                  memory: true
                  children:
                    - BinOOD: {name: MiddleOOD, bin: middle}
                    - Inverter:             # not both sides too: a barrier across the view names no side
                        name: NotBothSides
                        child: {Sequence: {name: BothSides, memory: false, children: [{BinOOD: {name: LeftOOD, bin: left}}, {BinOOD: {name: RightOOD, bin: right}}]}}
                    - HeatmapLeans: {name: MiddleLeansRight, side: right, region: middle, margin: $middle_lean_margin}
                    - RotateLeft: *step_left
              - Sequence:
                  name: AheadLeansLeft
                  memory: true
                  children:
                    - BinOOD: {name: MiddleOOD, bin: middle}
                    - Inverter:             # not both sides too: a barrier across the view names no side
                        name: NotBothSides
                        child: {Sequence: {name: BothSides, memory: false, children: [{BinOOD: {name: LeftOOD, bin: left}}, {BinOOD: {name: RightOOD, bin: right}}]}}
                    - HeatmapLeans: {name: MiddleLeansLeft, side: left, region: middle, margin: $middle_lean_margin}
                    - RotateRight: *step_right
              - Sequence:
                  name: LeansRight        # no bin OOD, but the whole heatmap's mass sits right of centre
                  memory: true
                  children:
                    - Inverter: {name: LeftClear, child: {BinOOD: {name: LeftOOD, bin: left}}}
                    - Inverter: {name: RightClear, child: {BinOOD: {name: RightOOD, bin: right}}}
                    - Inverter: {name: MiddleClear, child: {BinOOD: {name: MiddleOOD, bin: middle}}}
                    - HeatmapLeans: {name: LeansRight, side: right, margin: $lean_margin}
                    - RotateLeft: *step_left
              - Sequence:
                  name: LeansLeft
                  memory: true
                  children:
                    - Inverter: {name: LeftClear, child: {BinOOD: {name: LeftOOD, bin: left}}}
                    - Inverter: {name: RightClear, child: {BinOOD: {name: RightOOD, bin: right}}}
                    - Inverter: {name: MiddleClear, child: {BinOOD: {name: MiddleOOD, bin: middle}}}
                    - HeatmapLeans: {name: LeansLeft, side: left, margin: $lean_margin}
                    - RotateRight: *step_right
