"""Typed configuration: one pydantic model per concern under one root (`AriadneConfig`).

Sources, lowest priority first: the defaults below, a YAML file (``--config``), then
environment variables ``ARIADNE_<SECTION>__<KEY>=value`` (values parsed as YAML, so
``ARIADNE_CONSISTENCY__ALPHA=0.05`` or ``ARIADNE_SIMULATOR__FAULTS='[...]'``). Unknown keys
and invalid values raise `ConfigError` naming the file, line, key path and reason.
"""

from __future__ import annotations

import math
import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any, Literal

import yaml
from pydantic import Field, ValidationError, model_validator
from pydantic_settings import BaseSettings, PydanticBaseSettingsSource, SettingsConfigDict

from behaviors.config import ExecutiveSettings
from mission.errors import ConfigError
from perception.config import (
    ConsistencyConfig,
    LocalizationConfig,
    MapMatchingConfig,
    MappingConfig,
    OdometryCalibrationConfig,
    RegistrationConfig,
    SlamConfig,
    StrictModel,
)
from planning.config import ControllerConfig, PlanningConfig, RewindConfig, RobotLimits

ENV_PREFIX = "ARIADNE_"


class RobotConfig(RobotLimits):
    """The robot's body and limits (`planning.config.RobotLimits`) and its drive model."""

    height_m: float = Field(
        0.5, gt=0, description="body height: headroom below this is a wall (worlds with height)"
    )
    drive: Literal["tracked", "synchro"] = "tracked"
    # Synchro drive (sonar mapping paper 3.1): commanded straight lines are arcs of curvature
    # 1/r = A sin(phi + B), phi = drive (wheel) direction relative to the chassis, which keeps
    # its initial orientation; odometry does not see the arc. Used only when drive == "synchro".
    synchro_curvature_amplitude_per_m: float = Field(
        0.004, description="A in 1/r = A sin(phi + B), 1/m (synchro drive only)"
    )
    synchro_curvature_phase_rad: float = Field(
        0.6, description="B in 1/r = A sin(phi + B), rad (synchro drive only)"
    )


class DepthCameraConfig(StrictModel):
    """One forward depth camera (homing paper IV: two Asus Xtions)."""

    yaw_rad: float = Field(0.0, description="camera yaw relative to the base x axis")
    height_m: float = Field(0.4, gt=0, description="optical centre above the floor")
    pitch_rad: float = Field(0.0, description="positive looks down")
    hfov_rad: float = Field(math.radians(58.0), gt=0, lt=math.pi)
    vfov_rad: float = Field(math.radians(45.0), gt=0, lt=math.pi)
    width_px: int = Field(160, ge=2)
    height_px: int = Field(120, ge=2)
    min_range_m: float = Field(0.5, ge=0)
    max_range_m: float = Field(4.5, gt=0)
    noise_z2_coeff: float = Field(0.0012, ge=0, description="depth sigma = coeff * z^2, m")


def _default_cameras() -> list[DepthCameraConfig]:
    # Yawed +-16 deg so the two 58 deg frusta cover about [-pi/4, pi/4] with a small overlap.
    return [
        DepthCameraConfig(yaw_rad=math.radians(16.0)),
        DepthCameraConfig(yaw_rad=math.radians(-16.0)),
    ]


class LidarConfig(StrictModel):
    enabled: bool = True
    beams: int = Field(360, ge=4)
    fov_rad: float = Field(2 * math.pi, gt=0, le=2 * math.pi)
    min_range_m: float = Field(0.1, ge=0)
    max_range_m: float = Field(8.0, gt=0)
    height_m: float = Field(0.3, gt=0)
    noise_sigma_m: float = Field(0.01, ge=0)
    rate_hz: float = Field(10.0, gt=0)


class SonarConfig(StrictModel):
    """Sonar ring (sonar mapping paper): first echo within each transducer's cone."""

    enabled: bool = False
    transducers: int = Field(24, ge=1)
    cone_rad: float = Field(math.radians(15.0), gt=0)
    max_range_m: float = Field(5.0, gt=0)
    min_range_m: float = Field(0.15, ge=0)
    specular_incidence_rad: float = Field(math.radians(60.0), gt=0, description="miss above this")
    noise_sigma_m: float = Field(0.02, ge=0)
    rate_hz: float = Field(5.0, gt=0)
    rays_per_cone: int = Field(5, ge=1, description="rays cast across each cone; first echo wins")
    height_m: float = Field(0.3, gt=0, description="transducer height above the floor")


class ImuConfig(StrictModel):
    """Attitude (roll, pitch) from the IMU, modelled in worlds with height (depth-camera
    paper III-C: "the IMU estimates the roll and pitch angles"); gravity-referenced, with a
    constant bias drawn per seed and white noise per reading. The simulator's odometry
    projects the tracks' travel along the surface with this measured pitch."""

    noise_sigma_rad: float = Field(math.radians(0.2), ge=0, description="per reading")
    bias_sigma_rad: float = Field(math.radians(0.1), ge=0, description="constant, per seed")


class SensorsConfig(StrictModel):
    depth_cameras: list[DepthCameraConfig] = Field(default_factory=_default_cameras)
    depth_rate_hz: float = Field(2.0, gt=0)
    lidar: LidarConfig = Field(default_factory=LidarConfig)
    sonar: SonarConfig = Field(default_factory=SonarConfig)
    imu: ImuConfig = Field(default_factory=ImuConfig)


class NoiseConfig(StrictModel):
    """Odometry error model of the tracked robot on dusty, uneven ground.

    Per physics step with commanded (track) motion d (m) and dtheta (rad), the true motion is
    d + N(0, slip_linear_sigma^2 |d|) and dtheta + N(0, slip_angular_sigma^2 |dtheta|)
    + N(0, heading_sigma^2 |d|) + curvature_bias_per_m * d; odometry reports
    d * (1 + scale_bias) and dtheta. Random parts grow like random walks (sqrt of distance).
    """

    slip_linear_sigma: float = Field(0.02, ge=0, description="m per sqrt(m) driven")
    slip_angular_sigma: float = Field(0.05, ge=0, description="rad per sqrt(rad) turned")
    heading_sigma: float = Field(0.006, ge=0, description="heading random walk, rad per sqrt(m)")
    curvature_bias_per_m: float = Field(0.0012, description="systematic heading drift rad/m")
    scale_bias: float = Field(0.01, description="odometry over-reports distance by this fraction")
    slip_burst_factor: float = Field(10.0, ge=1, description="noise multiplier during slip-burst")
    # Synchro drive (robot.drive == "synchro", sonar mapping paper 3.1): all wheels are steered
    # together and roll instead of skidding through turns, the rotation is read from the
    # steering encoder, and "odometry information is highly accurate concerning the driven
    # distance"; the heading error is dominated by the systematic arcs
    # (RobotConfig.synchro_curvature_*, which replace curvature_bias_per_m). On the same ground
    # its random errors are therefore a fraction of the tracks' above: heading_sigma and
    # slip_angular_sigma scale by synchro_heading_factor (0.006 -> 0.001 rad/sqrt(m), i.e.
    # ~0.007 rad over 50 m against ~0.2 rad of arc at the default A), slip_linear_sigma and
    # scale_bias by synchro_distance_factor. Factors, not absolute values, so that a quieter
    # or rougher ground (or a noise-free test) scales both drives alike.
    synchro_heading_factor: float = Field(
        1.0 / 6.0, ge=0, description="synchro: heading_sigma, slip_angular_sigma x this"
    )
    synchro_distance_factor: float = Field(
        0.25, ge=0, description="synchro: slip_linear_sigma, scale_bias x this"
    )

    def drive_profile(self, drive: str) -> tuple[float, float, float, float]:
        """(slip_linear_sigma, slip_angular_sigma, heading_sigma, scale_bias) of ``drive``."""
        if drive == "synchro":
            h, d = self.synchro_heading_factor, self.synchro_distance_factor
            return (
                d * self.slip_linear_sigma,
                h * self.slip_angular_sigma,
                h * self.heading_sigma,
                d * self.scale_bias,
            )
        return self.slip_linear_sigma, self.slip_angular_sigma, self.heading_sigma, self.scale_bias


class SimulatorConfig(StrictModel):
    world: str = Field("office", description="generator name or map_server YAML path")
    seed: int = 1
    dt_s: float = Field(0.05, gt=0, description="physics step")
    wall_height_m: float = Field(2.0, gt=0)
    noise: NoiseConfig = Field(default_factory=NoiseConfig)
    faults: list[str] = Field(default_factory=list, description="e.g. false-loop-closure@150:1.0")
    dynamic_obstacles: list[tuple[float, float, float]] = Field(
        default_factory=list,
        description="(x, y, appear_time_s) boxes placed at run time, world frame",
    )
    obstacle_half_size_m: float = Field(0.3, gt=0, description="half side of dynamic obstacles")


class ExecutiveConfig(ExecutiveSettings):
    """The executive's settings; those behaviours read are `behaviors.config.ExecutiveSettings`."""

    battery_capacity_s: float = Field(3600.0, gt=0, description="simulated battery life")
    tree: str = "default"
    state_period_s: float = Field(
        2.0, gt=0, description="rewrite state.json (resume point) this often, mission time"
    )
    map_flush_period_s: float = Field(
        30.0, gt=0, description="rewrite graph.g2o, map.pgm/yaml, keyframe index this often"
    )
    verify_home_m: float = Field(
        1.0, gt=0, description="sim: 'home' only if truly within this of the start (paper d_max)"
    )
    progress_period_s: float = Field(1.0, gt=0, description="live progress update period")
    jobs: Literal["auto", "lockstep", "threads"] = Field(
        "auto",
        description="long leaf work (checks, A* home, frontier selection): threads = off the "
        "tick thread; lockstep = at submission, due lockstep_job_ticks later (deterministic); "
        "auto = lockstep in the simulator, threads on a robot",
    )
    lockstep_job_ticks: int = Field(
        0, ge=0, description="lockstep: a job's result is due this many ticks after submission"
    )


class TelemetryConfig(StrictModel):
    """What a running mission shows (`mission.telemetry`: the recording's ``mission.rrd``,
    the live viewer, the ROS 2 outputs)."""

    map_period_s: float = Field(
        1.0, gt=0, description="send the 2D map to the observers at most this often, mission s"
    )
    # 0.2 m: at 0.1 m the clouds were 11.3 of mission.rrd's 15.5 MB on the demo mission,
    # and the recording 4.7 MB a simulated minute against issue 19's 4 MB (the keyframe
    # store keeps the rewind's own clouds; these are for looking at and for the ROS topic)
    cloud_voxel_m: float = Field(
        0.2, gt=0, description="keyframe clouds shown (viewer, /ariadne/keyframes) at this voxel, m"
    )
    record_rrd: bool = Field(True, description="write mission.rrd (Rerun) into every recording")


class Ros2Config(StrictModel):
    """ROS 2 backend (`--robot ros2`) and the simulator node (`ariadne sim serve --ros2`).

    Topic names are resolved in ``namespace``; remap by editing them here (or with
    ``ARIADNE_ROS2__ODOM_TOPIC=/robot/odom``). Sensor frames other than ``base_frame`` need a
    static mount transform in ``sensor_frames``.
    """

    node_name: str = "ariadne"
    namespace: str = ""
    odom_topic: str = "/odom"
    cloud_topic: str = "/points"
    scan_topic: str = "/scan"
    cmd_vel_topic: str = "/cmd_vel"
    estop_topic: str = Field("/ariadne/estop", description="std_msgs/Bool; true latches a stop")
    status_topic: str = Field("/ariadne/status", description="std_msgs/String JSON, monitoring")
    tree_topic: str = Field("/ariadne/tree", description="std_msgs/String JSON tree snapshot")
    ground_truth_topic: str = Field(
        "/ariadne/sim/ground_truth", description="nav_msgs/Odometry, published by the sim node"
    )
    battery_topic: str = Field(
        "/battery_state", description="sensor_msgs/BatteryState -> extras['battery_fraction']"
    )
    sim_status_topic: str = Field(
        "/ariadne/sim/status", description="std_msgs/String JSON from the sim node (evaluation)"
    )
    base_frame: str = "base_link"
    odom_frame: str = "odom"
    map_frame: str = Field("map", description="SLAM's frame: /map, plans and TF map -> odom")
    map_topic: str = Field("/map", description="nav_msgs/OccupancyGrid, transient local")
    plan_topic: str = Field("/ariadne/plan", description="nav_msgs/Path: the plan home")
    rewind_path_topic: str = Field(
        "/ariadne/rewind_path", description="nav_msgs/Path: the rewind's waypoints (odom frame)"
    )
    keyframes_topic: str = Field(
        "/ariadne/keyframes", description="sensor_msgs/PointCloud2: each keyframe's cloud, map"
    )
    consistency_topic: str = Field(
        "/ariadne/consistency",
        description="visualization_msgs/MarkerArray: the last check and its flagged scans",
    )
    publish_tf: bool = Field(True, description="publish TF map -> odom (from SLAM) on /tf")
    tf_post_date_s: float = Field(
        0.1, ge=0, description="map -> odom is stamped this far ahead (tf lookups at 'now')"
    )
    read_tf_static: bool = Field(
        True, description="sensor mounts from /tf_static (sensor_frames override them)"
    )
    use_cloud: bool = Field(True, description="subscribe sensor_msgs/PointCloud2")
    use_scan: bool = Field(True, description="subscribe sensor_msgs/LaserScan")
    sensor_frames: dict[str, list[float]] = Field(
        default_factory=dict,
        description="frame_id -> [x, y, z, roll, pitch, yaw] of that sensor in the base frame",
    )
    sim_cloud_frame: str | None = Field(
        None,
        description="sim node: publish the depth cloud in this frame (mount on /tf_static)",
    )
    sim_cloud_mount: list[float] = Field(
        default_factory=lambda: [0.1, 0.0, 0.4, 0.0, 0.0, 0.0],
        description="sim node: [x, y, z, roll, pitch, yaw] of sim_cloud_frame in the base frame",
    )
    sensor_qos: Literal["sensor_data", "reliable"] = Field(
        "sensor_data", description="best-effort keep-last-5 (sensor data) or reliable"
    )
    qos_depth: int = Field(10, ge=1)
    watchdog_timeout_s: float = Field(
        1.0, gt=0, description="zero velocity when the executive has not ticked for this long"
    )
    stale_data_timeout_s: float = Field(
        1.0, gt=0, description="zero velocity when odometry/sensors are older than this"
    )
    watchdog_rate_hz: float = Field(20.0, gt=0, description="watchdog and cmd_vel repeat rate")
    status_rate_hz: float = Field(2.0, gt=0)
    startup_timeout_s: float = Field(
        15.0, gt=0, description="wait this long for the first odometry and sensor messages"
    )
    cmd_timeout_s: float = Field(
        0.5, gt=0, description="sim node: stop the robot when /cmd_vel is silent this long"
    )
    domain_id: int | None = Field(
        None, ge=0, le=232, description="ROS_DOMAIN_ID; None = environment or 0"
    )
    localhost_only: bool = Field(False, description="discovery on loopback only")
    use_sim_time: bool = Field(False, description="follow /clock (the sim node publishes it)")
    rmw_implementation: str = "rmw_fastrtps_cpp"


class AriadneConfig(BaseSettings):
    """The whole configuration. Dump with ``ariadne config dump``."""

    model_config = SettingsConfigDict(
        extra="forbid",
        validate_assignment=True,
        env_prefix=ENV_PREFIX,
        env_nested_delimiter="__",
    )

    robot: RobotConfig = Field(default_factory=RobotConfig)
    sensors: SensorsConfig = Field(default_factory=SensorsConfig)
    simulator: SimulatorConfig = Field(default_factory=SimulatorConfig)
    mapping: MappingConfig = Field(default_factory=MappingConfig)
    slam: SlamConfig = Field(default_factory=SlamConfig)
    consistency: ConsistencyConfig = Field(default_factory=ConsistencyConfig)
    registration: RegistrationConfig = Field(default_factory=RegistrationConfig)
    localization: LocalizationConfig = Field(default_factory=LocalizationConfig)
    odometry_calibration: OdometryCalibrationConfig = Field(
        default_factory=OdometryCalibrationConfig
    )
    map_matching: MapMatchingConfig = Field(default_factory=MapMatchingConfig)
    planning: PlanningConfig = Field(default_factory=PlanningConfig)
    controller: ControllerConfig = Field(default_factory=ControllerConfig)
    rewind: RewindConfig = Field(default_factory=RewindConfig)
    executive: ExecutiveConfig = Field(default_factory=ExecutiveConfig)
    telemetry: TelemetryConfig = Field(default_factory=TelemetryConfig)
    ros2: Ros2Config = Field(default_factory=Ros2Config)

    @model_validator(mode="after")
    def _rewind_scan_height(self) -> AriadneConfig:
        # the rewind aligns the lidar's scans at the height they are taken (one value, the
        # sensor's mount, rather than a copy in the rewind section to keep in step)
        if self.rewind.scan_height_m is None and self.sensors.lidar.enabled:
            self.rewind.scan_height_m = self.sensors.lidar.height_m
        if self.rewind.scan_only is None:
            self.rewind.scan_only = not self.sensors.depth_cameras and self.sensors.lidar.enabled
        return self

    @classmethod
    def settings_customise_sources(
        cls,
        settings_cls: type[BaseSettings],
        init_settings: PydanticBaseSettingsSource,
        env_settings: PydanticBaseSettingsSource,
        dotenv_settings: PydanticBaseSettingsSource,
        file_secret_settings: PydanticBaseSettingsSource,
    ) -> tuple[PydanticBaseSettingsSource, ...]:
        # Environment is merged explicitly in `load_config` (so unknown ARIADNE_ variables
        # are errors and values parse as YAML); only the init values count here.
        return (init_settings,)


def _deep_merge(base: dict[str, Any], override: Mapping[str, Any]) -> dict[str, Any]:
    out = dict(base)
    for key, value in override.items():
        if isinstance(value, Mapping) and isinstance(out.get(key), Mapping):
            out[key] = _deep_merge(dict(out[key]), value)
        else:
            out[key] = value
    return out


def _env_overrides(environ: Mapping[str, str]) -> tuple[dict[str, Any], dict[str, str]]:
    """Nested dict from ``ARIADNE_A__B=v`` variables, and the variable name of each path."""
    tree: dict[str, Any] = {}
    origin: dict[str, str] = {}
    for name, raw in environ.items():
        if not name.startswith(ENV_PREFIX):
            continue
        path = [p.lower() for p in name[len(ENV_PREFIX) :].split("__") if p]
        if not path:
            continue
        try:
            value = yaml.safe_load(raw) if raw.strip() else raw
        except yaml.YAMLError:
            value = raw
        node = tree
        for part in path[:-1]:
            node = node.setdefault(part, {})
            if not isinstance(node, dict):
                raise ConfigError(f"environment: {name}: conflicts with another variable")
        node[path[-1]] = value
        origin[".".join(path)] = name
    return tree, origin


def _yaml_line(node: yaml.Node | None, path: tuple[str | int, ...]) -> int | None:
    """1-based line of the YAML node at ``path`` (or of its deepest existing parent)."""
    line = None
    for key in path:
        if isinstance(node, yaml.MappingNode):
            nxt = None
            for k, v in node.value:
                if isinstance(k, yaml.ScalarNode) and k.value == str(key):
                    line, nxt = k.start_mark.line + 1, v
                    break
            node = nxt
        elif isinstance(node, yaml.SequenceNode) and isinstance(key, int) and key < len(node.value):
            node = node.value[key]
            line = node.start_mark.line + 1
        else:
            break
        if node is None:
            break
    return line


def format_validation_error(
    exc: ValidationError,
    source: str,
    yaml_root: yaml.Node | None = None,
    env_origin: Mapping[str, str] | None = None,
) -> str:
    """One line per problem: ``source:line: key.path: reason``."""
    lines = []
    for err in exc.errors():
        loc = tuple(err["loc"])
        dotted = ".".join(str(p) for p in loc)
        reason = err["msg"]
        if err["type"] == "extra_forbidden":
            reason = "unknown key"
        env_name = None
        if env_origin:
            for k, v in env_origin.items():
                if dotted == k or dotted.startswith(k + "."):
                    env_name = v
        if env_name:
            lines.append(f"environment {env_name}: {dotted}: {reason}")
            continue
        line = _yaml_line(yaml_root, loc) if yaml_root is not None else None
        where = f"{source}:{line}" if line else source
        lines.append(f"{where}: {dotted}: {reason}")
    return "; ".join(lines)


def overrides(
    world: str | None = None, seed: int | None = None, **sections: Mapping[str, Any]
) -> dict[str, dict[str, Any]]:
    """Nested overrides for :func:`load_config`: ``simulator.world`` / ``simulator.seed``
    when given, then each section's values (``sensors={"depth_cameras": []}``). Values that
    are None are left out (an option not given), and so are sections left empty.
    """
    out: dict[str, dict[str, Any]] = {}
    for name, values in (("simulator", {"world": world, "seed": seed}), *sections.items()):
        kept = {k: v for k, v in values.items() if v is not None}
        if kept:
            out.setdefault(name, {}).update(kept)
    return out


def load_config(
    path: str | Path | None = None,
    environ: Mapping[str, str] | None = None,
    overrides: Mapping[str, Any] | None = None,
) -> AriadneConfig:
    """Build the effective configuration.

    :param path: optional YAML file; an empty file means "all defaults".
    :param environ: environment to read ``ARIADNE_*`` from (default ``os.environ``).
    :param overrides: nested values applied last (e.g. from CLI flags).
    :raises ConfigError: unreadable file, bad YAML, unknown key or invalid value.
    """
    data: dict[str, Any] = {}
    yaml_root = None
    source = "<defaults>"
    if path is not None:
        p = Path(path)
        source = str(p)
        try:
            text = p.read_text()
        except OSError as exc:
            raise ConfigError(f"{p}: cannot read configuration: {exc.strerror or exc}") from None
        try:
            yaml_root = yaml.compose(text, Loader=yaml.SafeLoader)
            loaded = yaml.safe_load(text)
        except yaml.YAMLError as exc:
            mark = getattr(exc, "problem_mark", None)
            where = f"{p}:{mark.line + 1}:{mark.column + 1}" if mark else str(p)
            problem = getattr(exc, "problem", None) or str(exc)
            raise ConfigError(f"{where}: invalid YAML: {problem}") from None
        if loaded is None:
            loaded = {}
        if not isinstance(loaded, dict):
            raise ConfigError(f"{p}:1: the configuration must be a mapping of sections")
        data = loaded
    env_tree, env_origin = _env_overrides(os.environ if environ is None else environ)
    data = _deep_merge(data, env_tree)
    if overrides:
        data = _deep_merge(data, overrides)
    try:
        return AriadneConfig(**data)
    except ValidationError as exc:
        raise ConfigError(format_validation_error(exc, source, yaml_root, env_origin)) from None


def dump_config(config: AriadneConfig) -> str:
    """YAML text of the configuration that `load_config` reloads to an equal object."""
    return yaml.safe_dump(config.model_dump(mode="json"), sort_keys=False)
