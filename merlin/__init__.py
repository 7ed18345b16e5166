"""
The ``merlin`` ROS 2 package: shared entry point and ROS glue.

The mathematics lives in :mod:`merlin_formation`, :mod:`merlin_convoy` and
:mod:`merlin_bridge`; this package holds only the command dispatcher and the
helpers that every node shares.
"""
