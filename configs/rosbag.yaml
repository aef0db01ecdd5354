# A ROS bag with a planar 2D lidar (sensor_msgs/LaserScan) and wheel odometry (nav_msgs/Odometry),
# as most indoor robots record: what `pfslam run --data BAG` starts from.
#   pfslam run --data my_robot.bag
#   pfslam run --data my_ros2_bag/ --set dataset.params.scan_topic=/front/scan
# The odometry model takes its yaw from the gyro when the bag has a sensor_msgs/Imu topic
# (yaw: auto), and the correlation search and likelihood field of the CARMEN configs (the same
# sensor class: a 2D scanner on a wheeled robot). A lidar mounted tilted (KAIST's) needs a
# height band: --set scan.z_min=0.5 --set scan.z_max=30.
extends: carmen
dataset:
  name: rosbag
  params: {path: robot.bag}
motion:
  name: odometry
  params: {alpha1: 0.05, alpha2: 0.001, alpha3: 0.01, alpha4: 0.01, yaw: auto}
