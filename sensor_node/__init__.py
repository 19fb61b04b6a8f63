"""The sensor node (Fig. 1, left): the robot's plant, sensor trigger and actuator buffer
(the sans-IO cores) and the wall-clock process that drives them (:mod:`sensor_node.shell`)."""
