# Ariadne's default mission (homing paper, Fig. 1 and III).
# Explore while a rate-limited path-local consistency check watches the way home; when the
# exploration budget is spent, exploration is complete, or the check finds the map
# inconsistent along the way home, go home: by map if a fresh check finds the path
# consistent (and keeps finding it so while driving home), otherwise by rewinding the
# trajectory. The rewind is also the fallback when the map-based return fails, and it
# finishes the last part when the arrival check finds the start elsewhere than the map.
sequence:
  name: mission
  memory: true
  children:
    - failure_is_success:
        # exploration ends on: budget spent, time to turn back, nothing left, battery low,
        # Explore failing, or the monitor finding the map inconsistent (the parallel fails)
        name: exploration_phase
        child:
          parallel:
            name: explore_and_monitor
            policy: success_on_one
            children:
              - selector:
                  name: explore_until_done
                  memory: false
                  children:
                    - MissionTimeExceeded: {name: exploration_budget_spent, budget: explore}
                    # turn back while a rewind home (the slowest way home, and the fallback
                    # when the map fails) still fits the mission's time limit
                    - TurnBackDue: {name: turn_back}
                    - ExplorationComplete: {}
                    - BatteryBelow: {name: battery_low, fraction: 0.4}
                    - Explore: {replan_period_s: 2.0}
              - success_is_running:
                  name: monitor_map
                  child:
                    rate_limit:
                      name: every_20s
                      period_s: 20.0
                      child:
                        selector:
                          name: check_path_if_planned
                          memory: false
                          children:
                            # no path home on the map yet: nothing to check this time
                            - inverter:
                                name: no_path_home_yet
                                child: {PlanPathHome: {name: plan_home_periodic}}
                            - CheckPathConsistency: {name: check_path_periodic}
    - selector:
        name: go_home
        memory: true
        children:
          - IsHome: {name: already_home}
          - sequence:
              name: home_by_map
              memory: true
              children:
                - PlanPathHome: {}
                - CheckPathConsistency: {}
                - parallel:
                    # keep checking the way home while driving it: a map that turns
                    # inconsistent on the way (SLAM fails during homing) hands over to the
                    # rewind, like a failed map-based return
                    name: follow_and_monitor
                    policy: success_on_one
                    children:
                      - FollowPath: {}
                      - success_is_running:
                          name: monitor_way_home
                          child:
                            rate_limit:
                              name: every_10s
                              period_s: 10.0
                              child:
                                selector:
                                  name: recheck_path_if_planned
                                  memory: false
                                  children:
                                    - inverter:
                                        name: no_path_home_now
                                        child: {PlanPathHome: {name: plan_home_homing}}
                                    - CheckPathConsistency: {name: check_path_homing}
                # the map says home: check it with the first keyframe's data (a map bent
                # along a tunnel passes the consistency test); a start found elsewhere
                # fails here and the rewind below finishes from the measured pose
                - VerifyArrival: {}
          - sequence:
              name: home_by_rewind
              memory: true
              children:
                # why did the map return fail? A fresh check along the way home (replanned,
                # or the last plan if the map no longer allows one) records it in the event
                # log and the result; its verdict never keeps the rewind from running
                - failure_is_success:
                    name: diagnose_map
                    child:
                      sequence:
                        name: recheck_map
                        memory: true
                        children:
                          - failure_is_success:
                              name: replan_if_possible
                              child: {PlanPathHome: {name: plan_home_diagnose}}
                          - CheckPathConsistency: {name: check_path_diagnose}
                - RewindTrajectory: {}
    - Stop: {}
