"""Stereo infrared frames to ``cam2marker``: the camera pose in the marker frame."""
