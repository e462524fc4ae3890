"""``rtd ingest``: ROS bags -> sequence folders (H.264 stereo video + validated parquet tables)."""

from robotrack_data.ingest.stage import FolderResult, IngestOptions, IngestResult, ingest_bag, ingest_folder

__all__ = ["FolderResult", "IngestOptions", "IngestResult", "ingest_bag", "ingest_folder"]
