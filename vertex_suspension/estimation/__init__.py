"""Estimation core: glitch filter, unscented Kalman filter, margins. No ROS imports."""
