"""The kinematic simulator (DESIGN.md, "Hardware abstraction").

- ``world.py``: `World` (ground-truth grid, wall height, start pose, cached Open3D mesh and
  RaycastingScene), `load_world(name_or_path, seed)`, ``WORLD_GENERATORS``.
- ``generators.py``: seeded ``office``, ``catacomb`` and ``cave`` generators.
- ``robot.py``: `SimRobot(config, world=None)`, the `Robot` protocol plus ground truth,
  collisions, faults, dynamic obstacles and ``get_state``/``set_state`` for resume.
- ``sensors.py``: depth cameras, lidar and sonar ring as precomputed ray sets.
- ``drive.py``: open-loop drives (``ariadne sim drive``); ``render.py``: world pictures.

Nothing heavy is imported here; import the submodules you need.
"""
