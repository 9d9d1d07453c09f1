# Map matching (sonar mapping paper 3.2) tuned for a ring of sonars, e.g.
#   ariadne map build LOG --frontend map-matching --config configs/sonar-map-matching.yaml
#   ariadne run --config configs/sonar-map-matching.yaml ...   (with slam.frontend: map_matching)
# Sonar returns are sparse and noisy: a longer temporary map (6 m of travel), a search window
# that grows with the travel since the last full correction, fewer required edge cells and a
# rotation that must clearly beat no rotation. Measured (scripts/sonar_office_sweep.py,
# office, synchro drive, calibrated odometry): map consistent on 10/10 seeds (1-10) and 9/10
# (11-20); with the defaults (laser) 4/10. Laser logs such as ACES prefer the defaults.
map_matching:
  max_range_m: 5.0
  min_features: 20
  min_match_fraction: 0.4
  window_m: 6.0
  search_xy_m: 1.5
  search_xy_drift_fraction: 0.03
  min_rotation_gain: 0.05
