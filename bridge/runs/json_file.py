"""A run directory's JSON files (run.json, summary.json), written whole or not at all.

The launcher rewrites run.json as children start (their PIDs, ports, Zenoh endpoints) while
watchers read it: a test waiting for the endpoints, a campaign waiting for summary.json, a
user's script. Written in place, a reader could catch the file truncated and empty between
the truncation and the write (seen as a JSONDecodeError in the hostile-input test). Written to
a temporary file in the same directory and renamed over the old one (``os.replace``, atomic
on POSIX), a reader sees the old file or the new one.
"""
from __future__ import annotations

import json
import os
from pathlib import Path


def write_json(path: Path, obj, indent: int = 2) -> None:
    """``path.write_text(json.dumps(obj, indent=indent))``, atomically."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_text(json.dumps(obj, indent=indent))
    os.replace(tmp, path)
