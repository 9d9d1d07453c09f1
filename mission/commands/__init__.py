"""CLI command groups; each module's `register(app)` adds its commands (see `mission.cli`)."""
