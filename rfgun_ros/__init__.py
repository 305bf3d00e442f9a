"""rfgun_ros: simulation and temperature control of an FEL RF gun with ROS 2.

Importing this package never imports rclpy.
"""

__version__ = '0.1.0'
