"""Reproducible pipelines: ``pipelines/*.yaml`` -> a plan of stage instances -> ``rtd run`` / ``rtd status``.

    from robotrack_data.pipeline import build_plan, load_pipeline, run_plan

    plan = build_plan(load_pipeline("pipelines/default.yaml"), "demo/data", sources="demo/raw")
    report = run_plan(plan, LocalExecutor(jobs=2))   # skips what rtd.lock says is up to date

The format is documented in ``pipelines/README.md``; the lock in :mod:`robotrack_data.pipeline.lock`.
"""

from robotrack_data.pipeline.dvc import dvc_document, export_dvc
from robotrack_data.pipeline.errors import LockFileError, PipelineError, StageFailedError
from robotrack_data.pipeline.executors import EXECUTORS, Executor, LocalExecutor, RayExecutor, make_executor
from robotrack_data.pipeline.hashing import HashCache, sha256_file
from robotrack_data.pipeline.lock import LOCK_NAME, LockFile, stale_reason
from robotrack_data.pipeline.plan import Plan, StageInstance, build_plan
from robotrack_data.pipeline.runner import InstanceStatus, RunEvent, RunReport, log_path, plan_status, run_plan
from robotrack_data.pipeline.spec import Pipeline, StageSpec, load_pipeline, parse_pipeline

__all__ = [
    "EXECUTORS",
    "LOCK_NAME",
    "Executor",
    "HashCache",
    "InstanceStatus",
    "LocalExecutor",
    "LockFile",
    "LockFileError",
    "Pipeline",
    "PipelineError",
    "Plan",
    "RayExecutor",
    "RunEvent",
    "RunReport",
    "StageFailedError",
    "StageInstance",
    "StageSpec",
    "build_plan",
    "dvc_document",
    "export_dvc",
    "load_pipeline",
    "log_path",
    "make_executor",
    "parse_pipeline",
    "plan_status",
    "run_plan",
    "sha256_file",
    "stale_reason",
]
