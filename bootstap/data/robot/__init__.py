"""Robot recordings: MCAP logs and ROS bags behind one reader, their camera messages and H.264 topics, and the MCAP clip source."""
