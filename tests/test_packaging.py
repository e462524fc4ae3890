"""The installable package contains every module of the tree and its schemas."""

from __future__ import annotations

import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_every_package_is_listed_in_pyproject():
    config = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]
    listed = set(config["packages"])
    found = {
        ".".join(p.parent.relative_to(ROOT).parts)
        for top in ("robotrack_data", "tracking")
        for p in (ROOT / top).rglob("__init__.py")
    }
    assert found - {"robotrack_data.schemas"} <= listed, f"add to pyproject packages: {sorted(found - listed)}"
    assert config["package-dir"]["robotrack_data.schemas"] == "schemas"
    assert "robotrack_data.schemas" in listed


def test_schemas_ship_with_the_package():
    from robotrack_data.tables import available_schemas

    on_disk = sorted(p.stem for p in (ROOT / "schemas").glob("*.json"))
    assert available_schemas() == on_disk
