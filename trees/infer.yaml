# InFeR, informed: the IL-OOD policy leaf guarded by the CP-detection condition. On detection, a recovery chosen
# from where the heatmap is OOD:
# - rotate_left when only the right bin is OOD, rotate_right when only the left is;
# - the middle OOD (and not both sides): rotate away from where the trouble sits inside the middle camera;
# - nothing localised (a blackout, both sides, a barrier centred ahead): backtrack.
# Trouble that appeared suddenly beside the robot (the onset or change channel: a pedestrian stepping in) is first
# waited out, since it may move off. A rotation is a sidestep (turn, advance, turn back, pass): the IL policy cannot
# itself steer round what it turned away from. Each attempt is followed by a re-check, retried up to t_max_tries
# before get_help, or sooner when after an attempt the whole view is OOD and unchanged (it moved with the robot).
# Four additions, each switched off by its parameter set to 0 (docs/nodes.md):
# - the guard: a macro-action's own driving stops, as a failed attempt, when something in its way is perceived
#   nearer than guard_clearance_m (the robot's range sensor, or the proximity net's estimate from the cameras);
# - the memory: what was tried within memory_radius_m in this episode (TriedHere) is not repeated (the subtrees
#   SameSideAgain, StepFurther, OtherSide and SecondVisit below say what is tried instead);
# - the heatmap filter: bins and leans from the heatmap filtered per cell over the detection and the recovery;
# - the route: a sidestep toward where the leg's path bends within route_ahead_m passes along the path
#   (RouteTurns, pass_along: route), not along the old heading, which faces the bend's outer wall.
# A goal-conditioned policy whose goal check puts the goal out of reach, with nothing localised in the heatmap,
# first looks about in place (look_deg left, then look_across_deg right). With a path follower that never runs.
#
# A node's parameter left out follows the tree parameter it is declared with (`infer-bt nodes`): `RotateLeft`
# alone turns rotate_deg at rotate_rate, advances advance_m, turns back and passes pass_m, under the guard.
name: infer
description: informed recovery (heatmap bins choose the macro-action)
parameters:             # exposed to missions (recovery: / detection:); defaults and ranges: `infer-bt nodes`
  - n_consecutive       # ticks above the band before detection
  - caution_v           # m/s cap while a sudden onset is seen but detection is not yet confirmed
  - k_clear             # consecutive in-distribution ticks that end a recovery
  - recheck_s           # how long a re-check waits for them
  - t_max_tries         # recovery attempts before get_help
  - reset_after_m       # progress past the first detection after which the attempt count resets (> grace_m)
  - rotate_deg          # a sidestep's turn
  - rotate_rate         # rad/s of every turn
  - advance_m           # sidestep: straight advance after the turn ...
  - advance_speed       # m/s, the advance and the pass
  - turn_back           # ... the turn back to the original heading ...
  - pass_m              # ... and a straight pass along it, past what it side-stepped
  - wait_s              # after a sudden, localised onset: the longest stand-still for it to clear
  - max_sidesteps       # sidesteps per recovery episode; later attempts backtrack (undoing the sidestep first)
  - grace_m             # after a recovery, OOD only beside the robot does not re-trigger for this long
  - backtrack_m         # path length a backtrack retraces
  - backtrack_speed     # m/s reversing cap
  - lean_margin         # heatmap centroid offset (-1..1) that counts as leaning
  - middle_lean_margin  # ... inside the middle camera (a barrier across the path sits centred; clutter leans)
  - goal_radius_m       # a leg's goal counts as reached this near
  - guard_clearance_m   # guard: a macro-action's motion stops when something in its way is nearer (0: off)
  - memory_radius_m     # memory: tries this near in this episode count as tried here (0: off)
  - heat_filter         # filter: the heatmap's per-cell weight of the past per OOD tick (0: off)
  - creep_m             # after a turn to the other side: the policy steers on, capped and guarded, this far
  - creep_speed         # m/s cap of that creep
  - turn_clear_m        # ... and that turn only where the heading it would face is clear this far
  - backtrack_far_m     # a second backtrack at the same place retraces this far
  - further_deg         # a sidestep that fell short steps again the same way: its turn ...
  - further_m           # ... and its advance, then the same turn back and pass
  - route_ahead_m       # route: a sidestep toward where the path bends within this far passes along it (0: off)
  - return_off_m        # route: strayed this far from the path, the policy's turn steers back to it (0: off)
  - route_min_deg       # ... when the path there lies at least this far off the heading
  - look_deg            # a goal out of reach: turn this far left in place and re-check ...
  - look_across_deg     # ... then this far right (across); then ask for help
root:
  Sequence:
    name: Tick
    memory: false
    children:
      - Perceive
      - Selector:
          name: Mission
          memory: false
          children:
            - LegReached
            - Sequence:
                name: Navigate
                memory: false
                children:
                  - InDistribution
                  - FollowPolicy
            - Selector:
                name: Recover
                memory: false
                children:
                  - RecoveryRetry:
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
                                      name: LookForTheGoal
                                      memory: true
                                      children:
                                        - GoalUnreachable
                                        - &left_clear
                                          Inverter: {name: LeftClear, child: {BinOOD: {name: LeftOOD, bin: left}}}
                                        - &middle_clear
                                          Inverter:
                                            name: MiddleClear
                                            child: {BinOOD: {name: MiddleOOD, bin: middle}}
                                        - &right_clear
                                          Inverter: {name: RightClear, child: {BinOOD: {name: RightOOD, bin: right}}}
                                        - Selector:
                                            name: LookAbout
                                            memory: true
                                            children:
                                              - Sequence:
                                                  name: LookLeft
                                                  memory: true
                                                  children:
                                                    - AttemptsBelow: {n: 1}
                                                    - RotateLeft: {angle_deg: $look_deg, advance_m: 0.0,
                                                                   turn_back: false, pass_m: 0.0}
                                              - Sequence:
                                                  name: LookRight
                                                  memory: true
                                                  children:
                                                    - AttemptsBelow: {n: 2}
                                                    - RotateRight: {angle_deg: $look_across_deg, advance_m: 0.0,
                                                                    turn_back: false, pass_m: 0.0}
                                  - Sequence:
                                      name: WaitOnset
                                      memory: true
                                      children:
                                        - AttemptsBelow: {n: 1}
                                        - SuddenOnset
                                        - Wait
                                  - SubTree: {ID: Sidestep}
                                  - SubTree: {ID: SameSideAgain}
                                  - SubTree: {ID: StepFurther}
                                  - SubTree: {ID: OtherSide}
                                  - SubTree: {ID: SecondVisit}
                                  - Selector:
                                      name: BacktrackChoice
                                      memory: true
                                      children:
                                        - Sequence:
                                            name: BacktrackFurther
                                            memory: true
                                            children:
                                              - &backtracked_here
                                                TriedHere:
                                                  {name: BacktrackedHereBefore, action: backtrack, revisit: true}
                                              - Backtrack: {name: BacktrackFar, distance_m: $backtrack_far_m}
                                        - Sequence:
                                            name: BacktrackFirst
                                            memory: true
                                            children:
                                              - {Inverter: {name: NotBacktrackedHereBefore, child: *backtracked_here}}
                                              - Backtrack
                            - Recheck: {accept_beside: true}
                            - ResumeNavigation
                  - GetHelp
subtrees:
  # Rotate away from where the heatmap says the trouble is: once per recovery episode.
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
                    - &right_ood {BinOOD: {name: RightOOD, bin: right}}
                    - *left_clear
                    - *middle_clear
                    - Selector: &step_left
                        name: StepLeft
                        memory: true
                        children:
                          - Sequence:
                              name: LeftIntoTheBend   # the route bends this way: the pass follows it
                              memory: true
                              children:
                                - RouteTurns: {name: RouteBendsLeft, side: left}
                                - &left_not_tried
                                  Inverter:
                                    name: LeftNotTriedHere
                                    child: {TriedHere: {name: LeftTriedHere, action: rotate_left}}
                                - RotateLeft: {pass_along: route}
                          - Sequence:
                              name: LeftSidestep
                              memory: true
                              children:
                                - *left_not_tried
                                - RotateLeft
              - Sequence:
                  name: AwayFromLeft
                  memory: true
                  children:
                    - &left_ood {BinOOD: {name: LeftOOD, bin: left}}
                    - *right_clear
                    - *middle_clear
                    - Selector: &step_right
                        name: StepRight
                        memory: true
                        children:
                          - Sequence:
                              name: RightIntoTheBend  # the route bends this way: the pass follows it
                              memory: true
                              children:
                                - RouteTurns: {name: RouteBendsRight, side: right}
                                - &right_not_tried
                                  Inverter:
                                    name: RightNotTriedHere
                                    child: {TriedHere: {name: RightTriedHere, action: rotate_right}}
                                - RotateRight: {pass_along: route}
                          - Sequence:
                              name: RightSidestep
                              memory: true
                              children:
                                - *right_not_tried
                                - RotateRight
              - Sequence:
                  name: AheadLeansRight   # ahead: steer by where it sits inside the middle camera
                  memory: true
                  children:
                    - &middle_ood {BinOOD: {name: MiddleOOD, bin: middle}}
                    - &not_both_sides
                      Inverter:           # not both sides too: a barrier across the view names no side
                        name: NotBothSides
                        child: {Sequence: {name: BothSides, memory: false, children: [*left_ood, *right_ood]}}
                    - HeatmapLeans: {name: MiddleLeansRight, side: right, region: middle, margin: $middle_lean_margin}
                    - Selector: *step_left
              - Sequence:
                  name: AheadLeansLeft
                  memory: true
                  children:
                    - *middle_ood
                    - *not_both_sides
                    - HeatmapLeans: {name: MiddleLeansLeft, side: left, region: middle, margin: $middle_lean_margin}
                    - Selector: *step_right
              - Sequence:
                  name: LeansRight        # no bin OOD, but the whole heatmap's mass sits right of centre
                  memory: true
                  children: [*left_clear, *right_clear, *middle_clear,
                             {HeatmapLeans: {name: LeansRight, side: right}}, {Selector: *step_left}]
              - Sequence:
                  name: LeansLeft
                  memory: true
                  children: [*left_clear, *right_clear, *middle_clear,
                             {HeatmapLeans: {name: LeansLeft, side: left}}, {Selector: *step_right}]
  # The sidestep got the robot going, and soon after (within memory_radius_m of where it began), the trouble is back
  # on the side it stepped away from alone: it was not yet past, or the way bends toward the side it stepped to (a
  # corner). Turn that way again, without turning back, and let the policy creep on under the guard: once.
  SameSideAgain:
    Selector:
      name: SameSideAgain
      memory: true
      children:
        - Sequence:
            name: LeftAgainAfterResuming
            memory: true
            children:
              - TriedHere: {name: LeftResumedHere, action: rotate_left, revisit: true}
              - *right_not_tried
              - &left_not_twice
                Inverter:
                  name: LeftNotTriedTwice
                  child: {TriedHere: {name: LeftTriedTwice, action: rotate_left, at_least: 2}}
              - *right_ood
              - *left_clear
              - &turn_left_in_place {RotateLeft: {advance_m: 0.0, turn_back: false, pass_m: 0.0}}
              - Creep
        - Sequence:
            name: RightAgainAfterResuming
            memory: true
            children:
              - TriedHere: {name: RightResumedHere, action: rotate_right, revisit: true}
              - *left_not_tried
              - &right_not_twice
                Inverter:
                  name: RightNotTriedTwice
                  child: {TriedHere: {name: RightTriedTwice, action: rotate_right, at_least: 2}}
              - *left_ood
              - *right_clear
              - &turn_right_in_place {RotateRight: {advance_m: 0.0, turn_back: false, pass_m: 0.0}}
              - Creep
  # The guard stopped a sidestep's pass with the obstacle on the side it stepped away from: the step fell short of
  # what it side-stepped (in a corridor, boxes along the wall cut the advance short). Step the same way again, once.
  StepFurther:
    Selector:
      name: StepFurther
      memory: true
      children:
        - Sequence:
            name: LeftFurther
            memory: true
            children:
              - TriedHere: {name: LeftStoppedOnRight, action: rotate_left, blocked_on: right}
              - *left_not_twice
              - RotateLeft: {angle_deg: $further_deg, advance_m: $further_m}
        - Sequence:
            name: RightFurther
            memory: true
            children:
              - TriedHere: {name: RightStoppedOnLeft, action: rotate_right, blocked_on: left}
              - *right_not_twice
              - RotateRight: {angle_deg: $further_deg, advance_m: $further_m}
  # A sidestep tried here did not get past (or the guard stopped it): turn to the other side instead (unless the
  # heatmap puts the trouble on that side alone) and let the policy creep on under the guard.
  OtherSide:
    Selector:
      name: OtherSide
      memory: true
      children:
        - Sequence:
            name: RightInstead
            memory: true
            children:
              - TriedHere: {name: LeftTriedHere, action: rotate_left}
              - *right_not_tried
              - Inverter:             # unless the trouble sits on the right alone
                  name: NotRightOnly
                  child:
                    Sequence: {name: RightOnly, memory: false, children: [*right_ood, *middle_clear, *left_clear]}
              - Selector:
                  name: TurnRightOrCreepOn
                  memory: true
                  children:
                    - Sequence:
                        name: TurnRightAndCreep
                        memory: true
                        children:
                          - PathClear: {name: RightClearToCreep, side: right, angle_deg: $rotate_deg}
                          - *turn_right_in_place
                          - Creep
                    - Sequence: &creep_on
                        name: CreepOn         # the turn would face something near: creep on from here instead
                        memory: true
                        children:
                          - PathClear: {name: AheadClearToCreep, side: left, angle_deg: 0.0}
                          - Creep
        - Sequence:
            name: LeftInstead
            memory: true
            children:
              - TriedHere: {name: RightTriedHere, action: rotate_right}
              - *left_not_tried
              - Inverter:             # unless the trouble sits on the left alone
                  name: NotLeftOnly
                  child:
                    Sequence: {name: LeftOnly, memory: false, children: [*left_ood, *middle_clear, *right_clear]}
              - Selector:
                  name: TurnLeftOrCreepOn
                  memory: true
                  children:
                    - Sequence:
                        name: TurnLeftAndCreep
                        memory: true
                        children:
                          - PathClear: {name: LeftClearToCreep, side: left, angle_deg: $rotate_deg}
                          - *turn_left_in_place
                          - Creep
                    - Sequence: *creep_on
  # Back at a place where a backtrack got the robot going (and it drove back into the trouble), no sidestep tried
  # yet, the trouble ahead: side-step after all, away from the side the middle camera's heatmap leans to, however
  # little. A dead end never gets here: its backtracks never end the recovery.
  SecondVisit:
    Sequence:
      name: SecondVisit
      memory: true
      children:
        - *backtracked_here
        - *left_not_tried
        - *right_not_tried
        - Selector:
            name: AheadOrUnplaced   # the trouble lies ahead, or the heatmap places it nowhere (a coarse map far off)
            memory: true
            children:
              - *middle_ood
              - {Sequence: {name: NoSideOOD, memory: true, children: [*left_clear, *right_clear]}}
        - Selector:
            name: AwayFromLean
            memory: true
            children:
              - Sequence:
                  name: LeansRightAtAll
                  memory: true
                  children:
                    - HeatmapLeans: {name: MiddleLeansRight, side: right, region: middle, margin: 0.0}
                    - RotateLeft
              - RotateRight
