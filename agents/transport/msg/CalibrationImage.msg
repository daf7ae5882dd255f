# Reply of camera/image: one grey image in the frame of the camera's point clouds, with the intrinsics
# that project that frame onto it (what hand-eye calibration detects its board in), the camera pose
# the agent uses now (base frame) and where it comes from. header.stamp is the capture time.
uint16 VERSION=1
std_msgs/Header header
uint16 version
string request_id
sensor_msgs/Image image
sensor_msgs/CameraInfo info
geometry_msgs/PoseStamped camera_pose
string pose_source
