"""The versioned layout of summary.json: its JSON Schema (draft 2020-12) and its version number.

The schema ships inside the package (``bullet_transfer/report/summary.schema.json``, package
data), so an installed bullet-transfer can check a summary without the source checkout::

    from bullet_transfer.report.schema import validate_summary
    validate_summary(json.load(open("RUN/summary.json")))   # raises on a summary that does not fit

Validation needs the ``jsonschema`` package (not a dependency of the package; the ``dev`` extra
installs it). Reading the schema needs nothing but the standard library. Keep this module free of
torch, numpy and the rest of the package: a downstream script imports it on its own.
"""

from __future__ import annotations

import json
from importlib.resources import files
from typing import Any

__all__ = ["SCHEMA_FILE", "SCHEMA_VERSION", "summary_schema", "validate_summary"]

SCHEMA_VERSION = 1  # summary.json's schema_version; raise it with any change that is not a new optional key
SCHEMA_FILE = "summary.schema.json"


def summary_schema() -> dict[str, Any]:
    """The JSON Schema of summary.json, as shipped with the package."""
    return json.loads(files("bullet_transfer.report").joinpath(SCHEMA_FILE).read_text(encoding="utf-8"))


def validate_summary(doc: Any) -> None:
    """Raise ``jsonschema.ValidationError`` when ``doc`` (a loaded summary.json) does not fit the
    schema of this version, ``ImportError`` when jsonschema is not installed."""
    from jsonschema import Draft202012Validator

    schema = summary_schema()
    Draft202012Validator.check_schema(schema)
    Draft202012Validator(schema).validate(doc)
