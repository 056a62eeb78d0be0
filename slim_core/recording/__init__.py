"""Recording, visualization and offline analysis: rosbag2/MCAP bags, Rerun, replay, analyze."""
