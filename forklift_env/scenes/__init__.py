"""Built-in scene files (YAML), loaded by name through ``forklift_env.load_scene``."""
