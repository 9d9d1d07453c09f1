"""Planning: costmaps, A*, frontiers, path utilities and path-following control.

Plain, typed, numpy-first; never imports py_trees, typer or a robot backend.
"""
