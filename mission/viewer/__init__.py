"""Seeing a mission with Rerun (``rerun-sdk``): live (``ariadne run --view``) and afterwards
(every recording's ``mission.rrd``, ``ariadne view DIR``).

- `mission.viewer.rerun_observer`: the telemetry observer that logs the mission to a Rerun
  recording stream (a file, a spawned viewer or a viewer at a URL), and its layout;
- `mission.viewer.replay`: the same telemetry rebuilt from a recording directory, for
  recordings made before ``mission.rrd`` existed;
- `mission.viewer.web`: Rerun's web viewer served on loopback (``ariadne view --web``).

Heavy imports (rerun, pyarrow) happen when a viewer is made, not when this package is.
"""
