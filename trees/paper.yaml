# The homing paper's two-stage procedure (III): after exploring, plan A* home on the map,
# test the map consistency along that path once, then execute the plan if consistent or
# rewind the trajectory if not. No fallback: a failed map-based return fails the mission.
sequence:
  name: mission
  memory: true
  children:
    - failure_is_success:
        name: exploration_phase
        child: {include: explore_only}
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
                - FollowPath: {}
          - sequence:
              name: home_by_rewind
              memory: true
              children:
                # only when the check said "inconsistent" (not when FollowPath failed)
                - inverter:
                    name: map_inconsistent
                    child: {PathHomeConsistent: {}}
                - RewindTrajectory: {}
    - Stop: {}
