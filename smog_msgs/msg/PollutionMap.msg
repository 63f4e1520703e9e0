# A pollution map on a regular grid in the ENU map frame (header.frame_id, usually "map").
# Cells are row-major: cell = row * width + col, row 0 is the southernmost row, col 0 the
# westernmost column. Cell (row, col) has its centre at
#   origin.x + (col + 0.5) * resolution (m east),  origin.y + (row + 0.5) * resolution (m north).

std_msgs/Header header

# Who sent it, proven (Auth.msg), when the map is sent on its own (/smog/background,
# /smog/analysis, /smog/variance); empty inside a GlobalState, whose own auth covers it.
Auth auth

# Number of columns (west to east) and rows (south to north).
uint32 width
uint32 height

# Cell size, metres per cell.
float64 resolution

# South-west corner of the map, map frame, ENU, metres (z is the sensing height).
geometry_msgs/Point origin

# What data holds: "concentration" (ppm) or "variance" (ppm^2), or a user label.
string quantity

# Physical unit of data, e.g. "ppm" or "ppm^2".
string unit

# width * height values, row-major as above; NaN marks an unknown cell.
float32[] data
