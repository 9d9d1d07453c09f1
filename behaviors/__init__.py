"""py_trees behaviours of the Ariadne mission executive and their registry.

Import the pieces you need (`behaviors.registry`, `behaviors.loader`, ...); this package
``__init__`` stays empty so importing it costs nothing.
"""
