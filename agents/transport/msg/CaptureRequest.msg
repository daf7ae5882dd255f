# Ask the camera agent for one capture; the height map is computed on this grid (container frame,
# cell (i, j) covers x in [origin_x + i*cell_size, ...), y likewise).
uint16 VERSION=2
std_msgs/Header header
uint16 version
string request_id
float64 origin_x_m
float64 origin_y_m
float64 cell_size_m
uint32 nx
uint32 ny
# the asking client's liveliness token: a camera reserved by another client refuses the capture
string client_key
