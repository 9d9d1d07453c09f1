# Baseline: explore, then always go home on the map (A* + path following), no check.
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
                - FollowPath: {}
    - Stop: {}
