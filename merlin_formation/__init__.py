"""
Leader-follower formation tracking under communication delay (Ch. 3).

Pure library modules (no rclpy): :mod:`.model`, :mod:`.control`,
:mod:`.history`, :mod:`.delay`, :mod:`.gains`, :mod:`.paths`,
:mod:`.offline`, :mod:`.summary`, :mod:`.scenario`.  The ``*_node`` modules
are the ROS 2 adapters.
"""
