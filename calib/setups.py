"""The two hand-eye setups: which of camera and marker the robot carries.

``eye-in-hand``: the camera rides on the gripper, P_i = ``cam2marker`` and the
unknowns are ``cam2gripper`` (X) and ``marker2base``. ``eye-to-hand``: the
camera stands still and the marker rides on the gripper, P_i = ``marker2cam``
and the unknowns are ``cam2base`` and ``marker2gripper``. Imports nothing, so
that the file formats (session.yaml's ``setup``) and the estimators share it.
"""

from __future__ import annotations

__all__ = ["SETUPS"]

#: ``setup`` values of session.yaml and ``--setup`` (the first is the default).
SETUPS = ("eye-in-hand", "eye-to-hand")
