"""Where the shared reference data lives (used by conftest and by scripts that run outside pytest)."""
from __future__ import annotations

import os
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def shared_dir() -> Path:
    """$IMUKIN_SHARED_DATA, else ``shared/data`` beside the clone (or beside a parent folder, so a git
    worktree under e.g. /work/wt/NAME finds /work/shared/data); the default ../shared/data if none exists."""
    env = os.environ.get("IMUKIN_SHARED_DATA")
    if env:
        return Path(env)
    for d in ROOT.parents:
        if (d / "shared" / "data").is_dir():
            return d / "shared" / "data"
    return ROOT.parent / "shared" / "data"
