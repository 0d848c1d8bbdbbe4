# Bird's-eye-view motion of every cell around the vehicle, laid out like nav_msgs/OccupancyGrid.
#
# Cell (row, col) covers x in [origin.x + col*resolution, origin.x + (col+1)*resolution) and
# y in [origin.y + row*resolution, origin.y + (row+1)*resolution) of header.frame_id (base_link),
# so a cell's linear index is row * width + col, as in OccupancyGrid.data.

std_msgs/Header header          # frame base_link, stamp of the input LiDAR sweep
nav_msgs/MapMetaData info       # resolution (m/cell), width (cols, along x), height (rows, along y), origin

# Horizons of the displacement layers in seconds: positive is future, negative is past (e.g. [0.5, 1.0, -0.5]).
float32[] horizons

# Displacement (dx, dy) in metres of each cell over each horizon, in header.frame_id axes at the stamp of the
# sweep: the motion of what is in the cell in the world, with the ego vehicle's own motion removed (a parked car
# reads 0 while the vehicle drives past it; a car driving beside the vehicle at the same speed reads its speed x the
# horizon). Past sweeps were brought into this frame with the ego poses before the prediction.
# Size len(horizons) * height * width * 2, index ((h * height + row) * width + col) * 2 + {0: dx, 1: dy}.
float32[] displacement

# 1 where the cell holds at least one point of the input sweep (the cells the motion is defined on), else 0.
# Size height * width.
uint8[] valid

# Identifier of the model checkpoint that produced this grid (e.g. "motionnet-v000042").
string checkpoint_id
