# Baseline: explore, then always rewind the trajectory (homing paper III-C), no map.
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
          - RewindTrajectory: {}
    - Stop: {}
