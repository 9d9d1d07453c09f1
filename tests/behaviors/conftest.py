"""The py_trees blackboard is global: clear it around every behaviour test."""

from __future__ import annotations

import py_trees
import pytest


@pytest.fixture(autouse=True)
def _clear_blackboard():
    py_trees.blackboard.Blackboard.clear()
    yield
    py_trees.blackboard.Blackboard.clear()
