"""Recordings -> demo sets: sources (MCAP, rosbag2, CSV), message paths, the mapping, resampling, inspect."""
