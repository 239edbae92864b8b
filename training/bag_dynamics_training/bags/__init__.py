"""rosbag2 (MCAP) dataset bags: schema, conversion from HDF5, reading back."""
