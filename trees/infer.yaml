# InFeR, informed: the IL-OOD policy leaf guarded by the CP-detection condition; on detection a recovery chosen from
# where the heatmap is OOD — rotate_left when only the right bin is OOD, rotate_right when only the left is; when the
# middle is OOD (and not both sides), rotate away from where the trouble sits inside the middle camera; otherwise
# (nothing localised: a blackout, both sides, or trouble centred ahead such as a barrier across the path) backtrack.
# Trouble that appeared suddenly beside the robot (the onset or change channel: a pedestrian stepping in) is first waited out,
# since it may move off. A rotation is a sidestep by default (turn, advance, turn back, pass): the IL policy cannot
# itself steer round what it turned away from. Each attempt is followed by a re-check, retried up to t_max_tries
# before get_help — or sooner when, after an attempt, the whole view is OOD and unchanged (it moved with the robot).
# Four additions, each switched off by a parameter set to 0 (docs/nodes.md):
# - the guard: a macro-action's own driving stops, as a failed attempt, when something in its way is perceived nearer
#   than guard_clearance_m (the robot's range sensor, or the proximity net's estimate from the cameras);
# - the memory: what was tried within memory_radius_m in this episode (TriedHere) is not repeated — a sidestep that
#   got the robot going, with the trouble soon back on the side it stepped away from, turns that way again and
#   creeps on; one whose pass the guard stopped on the side it stepped away from fell short, and steps again the
#   same way, further; one stopped otherwise gives way to a turn to the other side, where the heatmap allows and
#   the heading it would face is clear (else no turn), and the policy then creeps on under the guard; back where a backtrack did not help, a sidestep is tried after all;
#   a second backtrack goes further;
# - the heatmap filter: bins and leans from the heatmap filtered per cell over the detection and the recovery;
# - the route: a sidestep toward where the leg's path bends within route_ahead_m turns back along the path and
#   passes along it (RouteTurns, pass_along: route), not along the old heading, which faces the bend's outer wall.
# A goal-conditioned policy whose goal check puts the goal out of reach (an infeasible image goal), with nothing
# localised in the heatmap, first looks about in place (look_deg left, then look_across_deg right); later attempts take
# the branches below. Clutter that hides the goal fails the goal check too, but shows in a bin: it takes them at once.
# With a path follower that branch never runs.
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
  guard_clearance_m: 0.6  # guard: stop a macro-action's motion when something in its way is perceived nearer (0: off)
  memory_radius_m: 4.0    # memory: tries this near in this episode count as tried here (0: off)
  heat_filter: 0.0        # filter: the heatmap's per-cell exponential weight of the past per OOD tick (0: off)
  creep_m: 1.5            # after a turn to the other side: the policy steers on, capped and guarded, up to this far
  creep_speed: 0.4        # m/s cap of that creep
  turn_clear_m: 0.6       # ... and that turn only where the heading it would face is clear this far (as the guard's
                          # clearance: where the creep could start at all); else the creep goes on from where it faces
  backtrack_far_m: 2.0    # a second backtrack at the same place retraces this far
  further_deg: 25.0       # a sidestep that fell short (its pass stopped by what it stepped away from) steps again: turn ...
  further_m: 0.8          # ... and advance, then the same turn back and pass
  route_ahead_m: 6.0      # route: a sidestep toward where the leg's path bends within this far passes along it (0: off)
  route_min_deg: 25.0     # ... when the path there lies at least this far off the heading
  look_deg: 45.0          # a goal out of reach (goal-conditioned policies): turn this far left in place and re-check ...
  look_across_deg: 90.0   # ... then this far right (across), then back up; then ask for help
root:
  Sequence:
    name: Tick
    memory: false
    children:
      - Perceive: {window: $n_consecutive, heat_filter: $heat_filter}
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
                                      name: LookForTheGoal   # the goal check fails, nothing localised: look about
                                      memory: true
                                      children:
                                        - GoalUnreachable
                                        - Inverter: {name: LeftClear, child: {BinOOD: {name: LeftOOD, bin: left}}}
                                        - Inverter: {name: MiddleClear, child: {BinOOD: {name: MiddleOOD, bin: middle}}}
                                        - Inverter: {name: RightClear, child: {BinOOD: {name: RightOOD, bin: right}}}
                                        - Selector:
                                            name: LookAbout
                                            memory: true
                                            children:
                                              - Sequence:
                                                  name: LookLeft
                                                  memory: true
                                                  children:
                                                    - AttemptsBelow: {n: 1}
                                                    - RotateLeft: {angle_deg: $look_deg, rate: $rotate_rate, advance_m: 0.0, advance_speed: $advance_speed, turn_back: false, pass_m: 0.0, clearance_m: $guard_clearance_m}
                                              - Sequence:
                                                  name: LookRight
                                                  memory: true
                                                  children:
                                                    - AttemptsBelow: {n: 2}
                                                    - RotateRight: {angle_deg: $look_across_deg, rate: $rotate_rate, advance_m: 0.0, advance_speed: $advance_speed, turn_back: false, pass_m: 0.0, clearance_m: $guard_clearance_m}
                                  - Sequence:
                                      name: WaitOnset
                                      memory: true
                                      children:
                                        - AttemptsBelow: {n: 1}
                                        - SuddenOnset
                                        - Wait: {max_s: $wait_s, k_clear: $k_clear}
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
                                            name: BacktrackFurther   # a second visit: what the first undid was not enough
                                            memory: true
                                            children:
                                              - TriedHere: {name: BacktrackedHereBefore, action: backtrack, radius_m: $memory_radius_m, revisit: true}
                                              - Backtrack: {name: BacktrackFar, distance_m: $backtrack_far_m, max_speed: $backtrack_speed, clearance_m: $guard_clearance_m}
                                        - Sequence:
                                            name: BacktrackFirst
                                            memory: true
                                            children:
                                              - Inverter: {name: NotBacktrackedHereBefore, child: {TriedHere: {name: BacktrackedHereBefore, action: backtrack, radius_m: $memory_radius_m, revisit: true}}}
                                              - Backtrack: {distance_m: $backtrack_m, max_speed: $backtrack_speed, clearance_m: $guard_clearance_m}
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
                    - Selector: &step_left
                        name: StepLeft
                        memory: true
                        children:
                          - Sequence:
                              name: LeftIntoTheBend     # the route bends this way: the pass follows it, not the heading
                              memory: true
                              children:
                                - RouteTurns: {name: RouteBendsLeft, side: left, ahead_m: $route_ahead_m, min_deg: $route_min_deg}
                                - Inverter: {name: LeftNotTriedHere, child: {TriedHere: {name: LeftTriedHere, action: rotate_left, radius_m: $memory_radius_m}}}
                                - RotateLeft: {angle_deg: $rotate_deg, rate: $rotate_rate, advance_m: $advance_m, advance_speed: $advance_speed, turn_back: $turn_back, pass_m: $pass_m, clearance_m: $guard_clearance_m, pass_along: route}
                          - Sequence:
                              name: LeftSidestep
                              memory: true
                              children:
                                - Inverter: {name: LeftNotTriedHere, child: {TriedHere: {name: LeftTriedHere, action: rotate_left, radius_m: $memory_radius_m}}}
                                - RotateLeft: {angle_deg: $rotate_deg, rate: $rotate_rate, advance_m: $advance_m, advance_speed: $advance_speed, turn_back: $turn_back, pass_m: $pass_m, clearance_m: $guard_clearance_m}
              - Sequence:
                  name: AwayFromLeft
                  memory: true
                  children:
                    - BinOOD: {name: LeftOOD, bin: left}
                    - Inverter: {name: RightClear, child: {BinOOD: {name: RightOOD, bin: right}}}
                    - Inverter: {name: MiddleClear, child: {BinOOD: {name: MiddleOOD, bin: middle}}}
                    - Selector: &step_right
                        name: StepRight
                        memory: true
                        children:
                          - Sequence:
                              name: RightIntoTheBend     # the route bends this way: the pass follows it, not the heading
                              memory: true
                              children:
                                - RouteTurns: {name: RouteBendsRight, side: right, ahead_m: $route_ahead_m, min_deg: $route_min_deg}
                                - Inverter: {name: RightNotTriedHere, child: {TriedHere: {name: RightTriedHere, action: rotate_right, radius_m: $memory_radius_m}}}
                                - RotateRight: {angle_deg: $rotate_deg, rate: $rotate_rate, advance_m: $advance_m, advance_speed: $advance_speed, turn_back: $turn_back, pass_m: $pass_m, clearance_m: $guard_clearance_m, pass_along: route}
                          - Sequence:
                              name: RightSidestep
                              memory: true
                              children:
                                - Inverter: {name: RightNotTriedHere, child: {TriedHere: {name: RightTriedHere, action: rotate_right, radius_m: $memory_radius_m}}}
                                - RotateRight: {angle_deg: $rotate_deg, rate: $rotate_rate, advance_m: $advance_m, advance_speed: $advance_speed, turn_back: $turn_back, pass_m: $pass_m, clearance_m: $guard_clearance_m}
              - Sequence:
                  name: AheadLeansRight   # ahead: steer by where it sits inside the middle camera
                  memory: true
                  children:
                    - BinOOD: {name: MiddleOOD, bin: middle}
                    - Inverter:             # not both sides too: a barrier across the view names no side
                        name: NotBothSides
                        child: {Sequence: {name: BothSides, memory: false, children: [{BinOOD: {name: LeftOOD, bin: left}}, {BinOOD: {name: RightOOD, bin: right}}]}}
                    - HeatmapLeans: {name: MiddleLeansRight, side: right, region: middle, margin: $middle_lean_margin}
                    - Selector: *step_left
              - Sequence:
                  name: AheadLeansLeft
                  memory: true
                  children:
                    - BinOOD: {name: MiddleOOD, bin: middle}
                    - Inverter:             # not both sides too: a barrier across the view names no side
                        name: NotBothSides
                        child: {Sequence: {name: BothSides, memory: false, children: [{BinOOD: {name: LeftOOD, bin: left}}, {BinOOD: {name: RightOOD, bin: right}}]}}
                    - HeatmapLeans: {name: MiddleLeansLeft, side: left, region: middle, margin: $middle_lean_margin}
                    - Selector: *step_right
              - Sequence:
                  name: LeansRight        # no bin OOD, but the whole heatmap's mass sits right of centre
                  memory: true
                  children:
                    - Inverter: {name: LeftClear, child: {BinOOD: {name: LeftOOD, bin: left}}}
                    - Inverter: {name: RightClear, child: {BinOOD: {name: RightOOD, bin: right}}}
                    - Inverter: {name: MiddleClear, child: {BinOOD: {name: MiddleOOD, bin: middle}}}
                    - HeatmapLeans: {name: LeansRight, side: right, margin: $lean_margin}
                    - Selector: *step_left
              - Sequence:
                  name: LeansLeft
                  memory: true
                  children:
                    - Inverter: {name: LeftClear, child: {BinOOD: {name: LeftOOD, bin: left}}}
                    - Inverter: {name: RightClear, child: {BinOOD: {name: RightOOD, bin: right}}}
                    - Inverter: {name: MiddleClear, child: {BinOOD: {name: MiddleOOD, bin: middle}}}
                    - HeatmapLeans: {name: LeansLeft, side: left, margin: $lean_margin}
                    - Selector: *step_right
  # The sidestep got the robot going, and soon after (within memory_radius_m of where it began), the trouble is back
  # on the side it stepped away from alone: it was not yet past, or the way bends toward the side it stepped to (a
  # corner). Turn that way again, without turning back, and let the policy creep on under the guard — once.
  SameSideAgain:
    Selector:
      name: SameSideAgain
      memory: true
      children:
        - Sequence:
            name: LeftAgainAfterResuming
            memory: true
            children:
              - TriedHere: {name: LeftResumedHere, action: rotate_left, radius_m: $memory_radius_m, revisit: true}
              - Inverter: {name: RightNotTriedHere, child: {TriedHere: {name: RightTriedHere, action: rotate_right, radius_m: $memory_radius_m}}}
              - Inverter: {name: LeftNotTriedTwice, child: {TriedHere: {name: LeftTriedTwice, action: rotate_left, radius_m: $memory_radius_m, at_least: 2}}}
              - BinOOD: {name: RightOOD, bin: right}
              - Inverter: {name: LeftClear, child: {BinOOD: {name: LeftOOD, bin: left}}}
              - RotateLeft: {angle_deg: $rotate_deg, rate: $rotate_rate, advance_m: 0.0, advance_speed: $advance_speed, turn_back: false, pass_m: 0.0, clearance_m: $guard_clearance_m}
              - Creep: {distance_m: $creep_m, max_speed: $creep_speed, clearance_m: $guard_clearance_m, k_clear: $k_clear}
        - Sequence:
            name: RightAgainAfterResuming
            memory: true
            children:
              - TriedHere: {name: RightResumedHere, action: rotate_right, radius_m: $memory_radius_m, revisit: true}
              - Inverter: {name: LeftNotTriedHere, child: {TriedHere: {name: LeftTriedHere, action: rotate_left, radius_m: $memory_radius_m}}}
              - Inverter: {name: RightNotTriedTwice, child: {TriedHere: {name: RightTriedTwice, action: rotate_right, radius_m: $memory_radius_m, at_least: 2}}}
              - BinOOD: {name: LeftOOD, bin: left}
              - Inverter: {name: RightClear, child: {BinOOD: {name: RightOOD, bin: right}}}
              - RotateRight: {angle_deg: $rotate_deg, rate: $rotate_rate, advance_m: 0.0, advance_speed: $advance_speed, turn_back: false, pass_m: 0.0, clearance_m: $guard_clearance_m}
              - Creep: {distance_m: $creep_m, max_speed: $creep_speed, clearance_m: $guard_clearance_m, k_clear: $k_clear}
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
              - TriedHere: {name: LeftStoppedOnRight, action: rotate_left, radius_m: $memory_radius_m, blocked_on: right}
              - Inverter: {name: LeftNotTriedTwice, child: {TriedHere: {name: LeftTriedTwice, action: rotate_left, radius_m: $memory_radius_m, at_least: 2}}}
              - RotateLeft: {angle_deg: $further_deg, rate: $rotate_rate, advance_m: $further_m, advance_speed: $advance_speed, turn_back: $turn_back, pass_m: $pass_m, clearance_m: $guard_clearance_m}
        - Sequence:
            name: RightFurther
            memory: true
            children:
              - TriedHere: {name: RightStoppedOnLeft, action: rotate_right, radius_m: $memory_radius_m, blocked_on: left}
              - Inverter: {name: RightNotTriedTwice, child: {TriedHere: {name: RightTriedTwice, action: rotate_right, radius_m: $memory_radius_m, at_least: 2}}}
              - RotateRight: {angle_deg: $further_deg, rate: $rotate_rate, advance_m: $further_m, advance_speed: $advance_speed, turn_back: $turn_back, pass_m: $pass_m, clearance_m: $guard_clearance_m}
  # A sidestep tried here did not get past (or the guard stopped it): turn to the other side instead — unless the
  # heatmap puts the trouble on that side alone — and let the policy creep on under the guard.
  OtherSide:
    Selector:
      name: OtherSide
      memory: true
      children:
        - Sequence:
            name: RightInstead
            memory: true
            children:
              - TriedHere: {name: LeftTriedHere, action: rotate_left, radius_m: $memory_radius_m}
              - Inverter: {name: RightNotTriedHere, child: {TriedHere: {name: RightTriedHere, action: rotate_right, radius_m: $memory_radius_m}}}
              - Inverter:             # unless the trouble sits on the right alone
                  name: NotRightOnly
                  child: {Sequence: {name: RightOnly, memory: false, children: [{BinOOD: {name: RightOOD, bin: right}}, {Inverter: {name: MiddleClear, child: {BinOOD: {name: MiddleOOD, bin: middle}}}}, {Inverter: {name: LeftClear, child: {BinOOD: {name: LeftOOD, bin: left}}}}]}}
              - Selector:
                  name: TurnRightOrCreepOn
                  memory: true
                  children:
                    - Sequence:
                        name: TurnRightAndCreep
                        memory: true
                        children:
                          - PathClear: {name: RightClearToCreep, side: right, angle_deg: $rotate_deg, distance_m: $turn_clear_m}
                          - RotateRight: {angle_deg: $rotate_deg, rate: $rotate_rate, advance_m: 0.0, advance_speed: $advance_speed, turn_back: false, pass_m: 0.0, clearance_m: $guard_clearance_m}
                          - Creep: {distance_m: $creep_m, max_speed: $creep_speed, clearance_m: $guard_clearance_m, k_clear: $k_clear}
                    - Sequence: &creep_on
                        name: CreepOn         # the turn would face something near: creep on from here instead
                        memory: true
                        children:
                          - PathClear: {name: AheadClearToCreep, side: left, angle_deg: 0.0, distance_m: $turn_clear_m}
                          - Creep: {distance_m: $creep_m, max_speed: $creep_speed, clearance_m: $guard_clearance_m, k_clear: $k_clear}
        - Sequence:
            name: LeftInstead
            memory: true
            children:
              - TriedHere: {name: RightTriedHere, action: rotate_right, radius_m: $memory_radius_m}
              - Inverter: {name: LeftNotTriedHere, child: {TriedHere: {name: LeftTriedHere, action: rotate_left, radius_m: $memory_radius_m}}}
              - Inverter:             # unless the trouble sits on the left alone
                  name: NotLeftOnly
                  child: {Sequence: {name: LeftOnly, memory: false, children: [{BinOOD: {name: LeftOOD, bin: left}}, {Inverter: {name: MiddleClear, child: {BinOOD: {name: MiddleOOD, bin: middle}}}}, {Inverter: {name: RightClear, child: {BinOOD: {name: RightOOD, bin: right}}}}]}}
              - Selector:
                  name: TurnLeftOrCreepOn
                  memory: true
                  children:
                    - Sequence:
                        name: TurnLeftAndCreep
                        memory: true
                        children:
                          - PathClear: {name: LeftClearToCreep, side: left, angle_deg: $rotate_deg, distance_m: $turn_clear_m}
                          - RotateLeft: {angle_deg: $rotate_deg, rate: $rotate_rate, advance_m: 0.0, advance_speed: $advance_speed, turn_back: false, pass_m: 0.0, clearance_m: $guard_clearance_m}
                          - Creep: {distance_m: $creep_m, max_speed: $creep_speed, clearance_m: $guard_clearance_m, k_clear: $k_clear}
                    - Sequence: *creep_on
  # Back at a place where a backtrack got the robot going (and it drove back into the trouble), no sidestep tried
  # yet, the trouble ahead: side-step after all, away from the side the middle camera's heatmap leans to, however
  # little. A dead end never gets here: its backtracks never end the recovery.
  SecondVisit:
    Sequence:
      name: SecondVisit
      memory: true
      children:
        - TriedHere: {name: BacktrackedHereBefore, action: backtrack, radius_m: $memory_radius_m, revisit: true}
        - Inverter: {name: LeftNotTriedHere, child: {TriedHere: {name: LeftTriedHere, action: rotate_left, radius_m: $memory_radius_m}}}
        - Inverter: {name: RightNotTriedHere, child: {TriedHere: {name: RightTriedHere, action: rotate_right, radius_m: $memory_radius_m}}}
        - Selector:
            name: AheadOrUnplaced   # the trouble lies ahead, or the heatmap places it nowhere (a coarse map far off)
            memory: true
            children:
              - BinOOD: {name: MiddleOOD, bin: middle}
              - Sequence:
                  name: NoSideOOD
                  memory: true
                  children:
                    - Inverter: {name: LeftClear, child: {BinOOD: {name: LeftOOD, bin: left}}}
                    - Inverter: {name: RightClear, child: {BinOOD: {name: RightOOD, bin: right}}}
        - Selector:
            name: AwayFromLean
            memory: true
            children:
              - Sequence:
                  name: LeansRightAtAll
                  memory: true
                  children:
                    - HeatmapLeans: {name: MiddleLeansRight, side: right, region: middle, margin: 0.0}
                    - RotateLeft: {angle_deg: $rotate_deg, rate: $rotate_rate, advance_m: $advance_m, advance_speed: $advance_speed, turn_back: $turn_back, pass_m: $pass_m, clearance_m: $guard_clearance_m}
              - RotateRight: {angle_deg: $rotate_deg, rate: $rotate_rate, advance_m: $advance_m, advance_speed: $advance_speed, turn_back: $turn_back, pass_m: $pass_m, clearance_m: $guard_clearance_m}
