"""Stage 1, objects: specs (tasks/objects.toml and users' TOML), MJCF models built from them, YCB assets."""
