"""vertex_suspension: physics, estimation and diagnosis of the VERTEX rover's suspension.

The core (everything but :mod:`vertex_suspension.node`) is pure Python/numpy and never
imports rclpy.
"""
__version__ = "0.1.0"
