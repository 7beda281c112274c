# Command delay only: the effort stamped k is applied at tick k + 2 (2 ms at 1 kHz).
# Source: ASSUMPTION. Franka's FCI requires an answer within the 1 ms cycle (the real robot then
# applies it one cycle later); a ROS 2 graph over DDS on a non-real-time host adds about another
# millisecond. Two ticks is the delay a ros2_control user on such a host should expect.
description: 2-tick (2 ms) command delay
actuation:
  delay_ticks: 2
