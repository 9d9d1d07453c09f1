"""Perception: geometry, scans and clouds, mapping, SLAM, registration, consistency, localization.

Plain, typed, numpy-first; never imports py_trees, typer or a robot backend.
"""
