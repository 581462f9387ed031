# The paper's authors' system as they deployed it (GoAnywhereNUS/visualnav-transformer, branch gnm_vae): their
# detector's alarm (the Kalman-filtered KL rising by more than 10 over 40 ticks) stops the policy at once, and their
# recovery policy drives until the KL is back below the mean of the first 10 KLs of that window: a backtrack when
# every column band is hot, else a turn toward the band with the fewest hot pixels, within 30° and 60 ticks; then
# help. Run it with their detector: `--detector vib_kl_authors` (ood/authors.py, recovery/authors.py). No guard,
# no memory, no route reading: none of those is theirs.
name: infer_authors
description: the paper's authors' deployed detection and recovery (with --detector vib_kl_authors)
parameters:
  - n_consecutive: 1    # their rule flags the tick it fires
  - grace_m: 0.0        # and a recovery's end is theirs: the KL below the base
  - goal_radius_m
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
                  - Sequence:
                      name: Attempt
                      memory: true
                      children:
                        - AuthorsRecovery
                        - ResumeNavigation
                  - GetHelp
