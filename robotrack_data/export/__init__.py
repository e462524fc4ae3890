"""Exports of rtd data into the formats of other tools (``rtd export``).

- :mod:`robotrack_data.export.lerobot`: a dataset as a LeRobot v3 dataset (``rtd export lerobot``).
- :mod:`robotrack_data.export.mcap`: a sequence and a track as a ROS 2 MCAP for Foxglove and Rerun
  (``rtd export mcap``).

The PyTorch datasets are in :mod:`robotrack_data.torch`.
"""
