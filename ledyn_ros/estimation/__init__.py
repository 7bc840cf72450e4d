"""Online estimation from what the arm reports (ROS-free, plain values): the payload's inertial
parameters from joint torques (``payload.py``)."""
