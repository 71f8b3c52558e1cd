"""Cameras estimated from the people in view: rig recovery (``rig.py``) and its bundle adjustment."""
