# One capture: the point cloud in the camera frame, the container-frame height map on the requested
# grid (32FC1 image, row = iy, column = ix, metres above the container floor), the camera pose used
# (base frame) and where it came from. header.stamp is the capture time.
uint16 VERSION=1
std_msgs/Header header
uint16 version
string request_id
sensor_msgs/PointCloud2 cloud
sensor_msgs/Image height_map
float64 origin_x_m
float64 origin_y_m
float64 cell_size_m
float64 filled_fraction
geometry_msgs/PoseStamped camera_pose
string pose_source
