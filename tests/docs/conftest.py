"""What the documentation tests share: the repository root and the rule for a missing tool."""

from __future__ import annotations

import importlib.util
import os
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


def _importable(name: str) -> bool:
    """Whether ``name`` can be imported; False too when a parent package is missing (for a
    dotted name, ``find_spec`` imports the parent and raises)."""
    try:
        return importlib.util.find_spec(name) is not None
    except ModuleNotFoundError:
        return False


def require(*modules: str) -> None:
    """Skip unless ``modules`` are importable, or fail where the docs are required.

    The documentation tools come with the ``docs`` extra (``pip install -e ".[docs]"``), the
    dashboard's with ``viz``.
    ``.ci/run`` installs it and sets ``FARMER_REQUIRE_DOCS=1``, so that in CI a missing tool is
    a failure, not a silent skip.
    """
    missing = [m for m in modules if not _importable(m)]
    if not missing:
        return
    extra = "viz" if missing == ["solara"] else "docs"
    reason = (f"{', '.join(missing)} not installed: pip install -e \".[{extra}]\" "
              f"(.ci/run installs it)")
    if os.environ.get("FARMER_REQUIRE_DOCS") == "1":
        pytest.fail(f"the documentation tests are required here but cannot run: {reason}")
    pytest.skip(reason)
