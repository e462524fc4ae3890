"""Versioned table schemas, one JSON file per table (installed as ``robotrack_data.schemas``)."""
