"""Behaviour trees shipped with Ariadne (YAML data, found with importlib.resources)."""
