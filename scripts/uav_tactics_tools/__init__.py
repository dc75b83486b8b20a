"""
Tools of the uav_tactics workspace: launcher, recorder, report, monitor.

Importable by the scripts in ``scripts/`` (which put this folder on ``sys.path`` by being run
from it) and by the workspace tests. Pure modules (no rclpy): ``launcher``, ``topics``,
``bagio``, ``criteria``, ``figures``, ``supervisor``, ``splitbag``. ROS glue: ``graph``,
``recorder_node``, ``monitor_node``.
"""
