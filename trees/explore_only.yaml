# The exploration phase, shared by the shipped trees through `include: explore_only`:
# explore frontiers until the exploration budget is spent, nothing is left to explore,
# or the battery runs low. On its own it is a tree that explores and then stops.
selector:
  name: explore_until_done
  memory: false
  children:
    - MissionTimeExceeded: {name: exploration_budget_spent, budget: explore}
    - ExplorationComplete: {}
    - BatteryBelow: {name: battery_low, fraction: 0.4}
    - Explore: {replan_period_s: 2.0}
