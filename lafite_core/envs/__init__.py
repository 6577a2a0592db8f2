"""Environments: the tasks, the Panda env, its fast physics, the vector env and rendering."""
