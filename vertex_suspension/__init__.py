"""vertex_suspension: physics, estimation and diagnosis of the VERTEX rover's suspension.

Layered (docs/architecture.md): interfaces < model < estimation < sim < ros < diagnosis < tools
< cli. Everything but :mod:`vertex_suspension.ros.node` is pure Python/numpy and never imports
rclpy.
"""
__version__ = "0.1.0"
