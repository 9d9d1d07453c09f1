"""6D Monte Carlo localization on the upper level's loop (depth-camera paper IV-A,
Scenario 3), in the world's true 3D model."""

from __future__ import annotations

import math

import numpy as np

from mission.trials.levels import reference_level_map, run_mcl_upper_loop, sample_mesh


def test_mesh_samples_lie_on_the_triangles_with_their_normals() -> None:
    v = np.array([[0, 0, 0], [2, 0, 0], [0, 1, 0], [0, 0, 1], [0, 1, 1]], dtype=float)
    t = np.array([[0, 1, 2], [0, 3, 4]])  # a floor triangle (up) and a wall in x = 0
    pts, n = sample_mesh(v, t, 0.05)
    floor = n[:, 2] > 0.9
    assert abs(floor.sum() / 400 - 1.0) < 0.15  # ~ area 1 m^2 / 0.05^2
    assert np.allclose(pts[floor, 2], 0.0) and np.allclose(pts[~floor, 0], 0.0)
    assert np.all(pts[floor, 0] / 2 + pts[floor, 1] <= 1.0 + 1e-9)


def test_reference_map_holds_both_floors_where_the_gallery_crosses_the_underpass() -> None:
    from mission.config import load_config
    from mission.hardware.sim.world import load_world

    world = load_world("levels", 1)
    cfg = load_config(None, environ={})
    ref = reference_level_map(world, cfg, 0.0)
    x0, y0, x1, y1 = world.features["underpasses"][0]["box"]
    p = world.start.inverse().transform_points(np.array([[0.5 * (x0 + x1), 0.5 * (y0 + y1)]]))
    floors = ref.floor_heights_at(np.vstack([p, p]), np.array([0.0, 1.3]))
    assert abs(floors[0]) < 0.05 and abs(floors[1] - 1.3) < 0.05


def test_mcl_6d_tracks_a_lap_of_the_upper_level_within_a_decimetre() -> None:
    r = run_mcl_upper_loop(seed=1, laps=1, particles=200)
    s = r.summary()
    assert r.laps == 1 and r.collisions == 0 and r.upper_level_s > 60.0
    assert s["mean_m"] <= 0.10  # the paper: "better than 1 decimeter"
    assert s["z_mean_abs_m"] <= 0.05
    assert s["roll_mean_abs_deg"] <= 1.0 and s["pitch_mean_abs_deg"] <= 1.0
    assert s["odometry_final_m"] > 3 * s["mean_m"]  # odometry alone drifts further
    assert math.isfinite(s["max_m"])
