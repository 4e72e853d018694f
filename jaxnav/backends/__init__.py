"""World backends other than the analytic raycast world (SPEC §1 "Second backend (MJX)").

``mjcf``: MuJoCo scenes (MJCF) from jaxnav maps (NumPy, no MuJoCo import needed to write one).
``mjx``: ``MjxNavEnv``, the MuJoCo MJX world behind the ``NavEnv`` interface
(``jaxnav.make(name, backend="mjx")``; imports ``mujoco`` only there).
"""
