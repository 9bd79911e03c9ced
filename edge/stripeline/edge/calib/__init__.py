"""Calibration suite: boards, detection, camera, light plane, motion, belt, checks and pattern modelling."""
