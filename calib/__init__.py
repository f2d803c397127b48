"""Pairs of (``cam2marker``, ``gripper2base``) to ``cam2gripper``: motion selection and hand-eye solvers.

This package imports numpy and scipy only; it never imports ``vision`` or ``robot``.
"""
