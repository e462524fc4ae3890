"""Dataset releases: ``rtd release`` (archives, datapackage.json, croissant.json, card, CITATION.cff,
SHA256SUMS) and ``rtd verify`` (every hash, table schema and video frame count).

    from robotrack_data.release import make_release, verify_release

    make_release("demo/data", "1.0.0", "releases/demo-1.0.0", authors=("Doe, Jane",))
    report = verify_release("releases/demo-1.0.0")
    assert report.ok, report.failures
"""

from robotrack_data.release.archive import check_member, safe_extract, write_archive
from robotrack_data.release.build import ReleaseResult, make_release, parquet_schema_name
from robotrack_data.release.errors import ReleaseError
from robotrack_data.release.metadata import croissant, datapackage, dataset_card, table_schema
from robotrack_data.release.verify import Failure, VerifyReport, verify_release

__all__ = [
    "Failure",
    "ReleaseError",
    "ReleaseResult",
    "VerifyReport",
    "check_member",
    "croissant",
    "datapackage",
    "dataset_card",
    "make_release",
    "parquet_schema_name",
    "safe_extract",
    "table_schema",
    "verify_release",
    "write_archive",
]
