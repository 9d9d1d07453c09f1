"""Parameter models of planning and control; composed by `mission.config.AriadneConfig`."""

from __future__ import annotations

import math

from pydantic import Field

from perception.config import StrictModel


class PlanningConfig(StrictModel):
    """Costmap, A* and frontier exploration (depth-camera paper III-D; Yamauchi 1997)."""

    unknown_traversable: bool = False
    clearance_weight: float = Field(1.0, ge=0, description="extra cost near obstacles")
    clearance_distance_m: float = Field(0.5, ge=0, description="no extra cost beyond this")
    safety_margin_m: float = Field(
        0.1,
        ge=0,
        description="band beyond the robot radius that is allowed but costly (covers"
        " path-following and map error; planning.footprint)",
    )
    margin_weight: float = Field(
        10.0, ge=0, description="extra step cost at the robot radius inside the safety margin"
    )
    margin_speed_fraction: float = Field(
        0.4, gt=0, le=1, description="speed limit at the robot radius, fraction of the top speed"
    )
    retreat_max_m: float = Field(
        5.0,
        gt=0,
        description="a start in collision (or cut off from the goal) backs out along the"
        " recorded trajectory at most this far before planning on (planning.retreat)",
    )
    frontier_min_size_m: float = Field(
        0.75,
        ge=0,
        description="smaller frontiers are not explored (explore_lite's default), nor any"
        " narrower than the robot's width (planning.frontiers.min_frontier_size_m)",
    )
    frontier_distance_weight: float = Field(1.0, ge=0)
    frontier_size_weight: float = Field(0.5, ge=0)
    frontier_progress_timeout_s: float = Field(20.0, gt=0)
    replan_period_s: float = Field(1.0, gt=0)
    occupied_threshold: int = Field(50, ge=1, le=100, description="cells >= this % are obstacles")
    unknown_cost_factor: float = Field(
        1.0, ge=1, description="step-cost multiplier in unknown cells (when traversable)"
    )
    snap_radius_m: float = Field(
        0.5, ge=0, description="start/goal move to the nearest free cell within this"
    )
    frontier_progress_min_m: float = Field(
        0.25, gt=0, description="approach that counts as progress towards a frontier goal"
    )
    frontier_blacklist_radius_m: float = Field(
        0.5, ge=0, description="frontiers near a blacklisted goal are skipped"
    )
    frontier_goal_reach_m: float = Field(
        2.0,
        ge=0,
        description="a frontier's goal may lie this far (beyond the inflated radius) from it;"
        " farther frontiers are unreachable",
    )
    frontier_goal_reached_m: float = Field(0.5, gt=0, description="goal reached within this")
    frontier_min_unknown_area_m2: float = Field(
        0.5, ge=0, description="enclosed unknown pockets smaller than this are not frontiers"
    )
    replan_off_path_m: float = Field(
        1.0, gt=0, description="replan when the robot is farther than this from its path"
    )
    extra_clearance_weight: float = Field(
        3.0, ge=0, description="extra cost near obstacles of an extra (live) obstacle map"
    )
    extra_clearance_distance_m: float = Field(
        1.0, ge=0, description="...up to this distance: detours keep away from unseen depth"
    )


class RobotLimits(StrictModel):
    """The robot's body and motion limits, as planning and control need them (the ``robot``
    section of the configuration; ``mission.config.RobotConfig`` adds the drive model)."""

    radius_m: float = Field(0.3, gt=0, description="circular footprint")
    max_linear_mps: float = Field(0.5, gt=0)
    max_angular_radps: float = Field(1.2, gt=0)
    max_linear_accel_mps2: float = Field(1.0, gt=0)
    max_angular_accel_radps2: float = Field(3.0, gt=0)


class ControllerConfig(StrictModel):
    """Pure-pursuit path follower for a tracked robot, forwards or backwards."""

    lookahead_m: float = Field(0.5, gt=0)
    max_linear_mps: float = Field(0.4, gt=0)
    max_angular_radps: float = Field(1.0, gt=0)
    turn_in_place_rad: float = Field(math.radians(45.0), gt=0)
    goal_tolerance_m: float = Field(0.15, gt=0)
    goal_tolerance_rad: float = Field(math.radians(15.0), gt=0)
    max_linear_accel_mps2: float = Field(0.8, gt=0)
    max_angular_accel_radps2: float = Field(3.0, gt=0)
    heading_gain: float = Field(2.0, gt=0, description="w = gain * heading error when turning")
    turn_in_place_exit_rad: float = Field(
        math.radians(20.0), gt=0, description="leave turn-in-place below this heading error"
    )


class SafetyConfig(StrictModel):
    """The rewind's local safety layer (`planning.safety`): motions and ICP corrections
    checked against the live scan and depth clouds with the physical footprint, and the
    bounded back-off-and-retry on a stall or contact."""

    enabled: bool = True
    min_height_m: float = Field(
        0.08, ge=0, description="depth points below this are floor (base frame z), m"
    )
    max_height_m: float = Field(
        1.0, gt=0, description="depth points above this pass over the robot's body, m"
    )
    range_m: float = Field(3.0, gt=0, description="obstacle points farther than this are ignored")
    voxel_m: float = Field(0.04, gt=0, description="obstacle points thinned to one per cell, m")
    cloud_memory_s: float = Field(
        2.0,
        ge=0,
        description="keep depth clouds this long, moved with odometry (the cameras look"
        " forward; the rewind drives backwards)",
    )
    stale_after_s: float = Field(
        1.5, gt=0, description="newest scan/cloud older than this (a dropout): creep speed"
    )
    stale_speed_mps: float = Field(0.2, gt=0, description="speed limit on stale sensor data")
    contact_margin_m: float = Field(
        0.05,
        ge=0,
        description="translations must keep the footprint this far from every obstacle point"
        " (range noise, latency, the footprint's own uncertainty), m",
    )
    lookahead_m: float = Field(
        0.5, gt=0, description="commanded arcs are checked this far (at least the stop distance)"
    )
    reaction_s: float = Field(0.2, ge=0, description="latency before braking starts, s")
    stop_margin_m: float = Field(0.05, ge=0, description="stop this short of contact, m")
    correction_margin_m: float = Field(
        0.05,
        ge=0,
        description="an ICP correction is limited so that the path ahead keeps this much"
        " clearance beyond the radius in the current scan (stay centred), m",
    )
    path_check_m: float = Field(
        1.5, gt=0, description="length of the path ahead checked for a correction, m"
    )
    stall_timeout_s: float = Field(
        4.0, gt=0, description="commanded but no motion (or blocked) this long: a stall, s"
    )
    backoff_m: float = Field(
        0.5, gt=0, description="on a stall or contact, back off this far along the way came, m"
    )
    backoff_timeout_s: float = Field(15.0, gt=0, description="give a back-off up after this, s")
    max_retries: int = Field(
        3, ge=0, description="back-off-and-retry cycles per waypoint before the rewind fails"
    )


class RewindConfig(StrictModel):
    """Trajectory rewind (homing paper III-C): waypoints, arrival, guards, termination."""

    waypoint_distance_m: float = Field(1.0, gt=0, description="subsample every this distance")
    waypoint_angle_rad: float = Field(math.radians(10.0), gt=0, description="or this rotation")
    d_max_m: float = Field(0.3, gt=0, description="home when within this of p0 (paper: 1 m)")
    use_icp: bool = True
    accept_partial: bool = Field(
        True,
        description="in a degenerate scene (a corridor) apply the ICP correction along the"
        " constrained directions only (across the corridor, heading) instead of none",
    )
    drive_backwards: bool = True
    align_scan: bool = Field(
        True,
        description="add the 2D lidar scan to the clouds aligned at each waypoint (as a"
        " vertical strip at the scan height). The cameras look along the way the robot came"
        " (it drives backwards), so at a corner or junction they see a featureless corridor"
        " and constrain only 2 of 3 DOF; the 360 degree scan also sees the corner: the"
        " along-corridor drift of a long straight is corrected there (issue 15)",
    )
    scan_height_m: float | None = Field(
        None,
        gt=0,
        description="height of the lidar's scan plane above the floor, m (the strip's"
        " centre); filled in from sensors.lidar.height_m by the mission configuration;"
        " None: scans are not aligned",
    )
    scan_strip_m: float = Field(
        0.1,
        gt=0,
        description="half-height of the strip a scan is extruded to (normals of a single"
        " ring of points are undefined; a vertical strip has the wall's horizontal normal), m",
    )
    scan_only: bool | None = Field(
        None,
        description="align the 2D lidar scan alone at each waypoint, in the plane, instead of"
        " depth clouds: for a robot without depth cameras (the paper's robot had RGB-D"
        " cameras, III-C; without scans such a robot would rewind on odometry alone). Filled"
        " in by the mission configuration (true when sensors.depth_cameras is empty); needs"
        " align_scan and scan_height_m",
    )
    scan_align_period_s: float = Field(
        0.5,
        gt=0,
        description="a robot without depth cameras aligns its 2D scan with the waypoint's"
        " this often while it waits for an accepted alignment (a camera robot aligns on each"
        " depth cloud, 2 Hz by default), s",
    )
    waypoint_tolerance_m: float = Field(0.1, gt=0)
    rotation_tolerance_rad: float = Field(
        math.radians(3.0), gt=0, description="an in-place rotation waypoint is reached within this"
    )
    rotation_only_m: float = Field(
        0.05, ge=0, description="waypoints closer than this to the previous one: rotate in place"
    )
    rotation_gain: float = Field(2.0, gt=0, description="w = gain * heading error in place")
    initial_rotation_rad: float = Field(
        math.radians(15.0),
        gt=0,
        description="starting within max_waypoint_offset_m of p_n but facing more than this"
        " away from its recorded heading (a rewind after a partial map return): turn in place"
        " first, so the cameras see what the stored cloud saw",
    )
    start_arrival_m: float = Field(
        0.5,
        ge=0,
        description="starting this close to p_n: align there at once instead of driving the"
        " last few decimetres (which would turn the robot towards them, away from p_n's view)",
    )
    max_waypoint_offset_m: float = Field(
        1.0, gt=0, description="consistency gate: corrected pose within this of the waypoint"
    )
    max_waypoint_offset_rad: float = Field(math.radians(30.0), gt=0)
    shortcuts: bool = Field(
        True,
        description="skip the loops of the recorded trajectory (an exploration's"
        " back-and-forths): at a waypoint whose alignment was accepted, align the same cloud"
        " with a later waypoint's stored cloud recorded at nearly the same pose, and"
        " continue from there when that alignment holds too (`TrajectoryRewinder`)",
    )
    shortcut_radius_m: float = Field(
        0.5,
        gt=0,
        description="a later waypoint is a shortcut candidate within this of the one"
        " reached (odometry poses, plan view)",
    )
    shortcut_max_heading_rad: float = Field(
        math.radians(30.0),
        gt=0,
        description="... and recorded facing within this of it (the clouds see the same view)",
    )
    shortcut_max_height_m: float = Field(
        0.3,
        gt=0,
        description="... and within this height of it (levels: never a floor above or below)",
    )
    shortcut_min_loop_m: float = Field(
        3.0,
        ge=0,
        description="the loop skipped is at least this long (recorded driving, m): a shorter"
        " one is not worth the extra alignment",
    )
    shortcut_max_loop_m: float = Field(
        40.0,
        gt=0,
        description="... and at most this long: the odometry drifts over a loop (0.2-0.5 m"
        " at 10-40 m in the simulated worlds), and the alignment that verifies the shortcut"
        " starts from the odometry's guess",
    )
    shortcut_max_correction_m: float = Field(
        0.6,
        gt=0,
        description="... and moves the estimate by at most this (the loop's drift plus the"
        " offset from the later pose): from a guess off by less than half the spacing of"
        " repeated structure (doors, pillars: ~1 m) ICP converges to the true place, not a"
        " neighbouring look-alike",
    )
    shortcut_search_m: float = Field(
        0.5,
        gt=0,
        description="a shortcut's alignment is also started this far ahead, behind and to"
        " either side of the odometry's guess: the place is verified only if no start"
        " converges elsewhere with nearly the same fitness",
    )
    shortcut_fitness_margin: float = Field(
        0.03,
        ge=0,
        le=1,
        description="... 'nearly': within this of the best start's fitness",
    )
    shortcut_min_fitness: float = Field(
        0.8,
        ge=0,
        le=1,
        description="a shortcut's alignment holds this share of the cloud at least (full"
        " alignments only: a corridor's partial correction does not verify a place)",
    )
    shortcut_tries: int = Field(
        2, ge=0, description="shortcut candidates tried per waypoint (farthest first)"
    )
    home_cloud_wait_s: float = Field(
        2.0, ge=0, description="at p0, wait this long for a cloud to verify the arrival"
    )
    max_attempts: int = Field(
        4, ge=1, description="clouds tried per waypoint while its alignment is rejected"
    )
    home_attempts: int = Field(3, ge=1, description="re-approaches of p0 after a correction")
    max_duration_s: float = Field(1800.0, gt=0, description="give up (failed) after this")
    pace_drive_factor: float = Field(
        1.0,
        gt=0,
        description="a rewind's time per metre between its waypoints, in units of 1 / the"
        " top speed (min of controller and robot max_linear_mps): the turn-back rule's"
        " estimate (`planning.rewind.estimate_rewind`). Fitted with pace_s_per_rad_in_place"
        " to 37 simulated rewinds of 17-603 waypoints (office, catacomb, cave, tunnels,"
        " levels): 1.00, estimate / actual 0.92-1.05; `scripts/rewind_pace.py RECORDINGS`"
        " fits a robot's own",
    )
    pace_s_per_rad_in_place: float = Field(
        3.2,
        ge=0,
        description="a rewind's time per radian of its rotation waypoints (turns on the"
        " spot, within rotation_only_m, each waiting for its alignment), s/rad; heading"
        " changes while driving cost nothing extra (fitted: 0)",
    )
    idle_timeout_s: float = Field(
        20.0,
        gt=0,
        description="the rewind failed (stalled) when its own command has been zero this long"
        " short of p0: waiting without a reason is a fault to report, not a state to stay in",
    )
    safety: SafetyConfig = Field(default_factory=SafetyConfig)
