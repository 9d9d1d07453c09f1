"""Imported once by the campaign's fork server (`mission.fork_server`): everything a mission
imports, and the numba kernels loaded from their cache, so that each forked mission starts
ticking at once. Nothing here starts a thread or runs Open3D/OpenMP code (the server must be
single-threaded when it forks)."""

from __future__ import annotations

import gtsam  # noqa: F401
import open3d  # noqa: F401
import pyoctomap  # noqa: F401
import scipy.ndimage
import scipy.spatial  # noqa: F401

import mission.cli
import mission.hardware.sim.robot
import mission.runner  # noqa: F401
import perception.world_model  # noqa: F401
from behaviors.registry import behaviours
from perception.consistency import warmup as consistency_warmup
from planning._frontier_kernel import warmup as frontier_warmup
from planning.replanning import warmup as replanning_warmup

behaviours()  # every registered behaviour module
consistency_warmup()
replanning_warmup()  # (loads A* too)
frontier_warmup()
