# tf2_msgs/TFMessage (ROS 2 geometry2, BSD-3-Clause): what /tf and /tf_static carry.
geometry_msgs/TransformStamped[] transforms
