"""Which code made a result: the git commit of the checkout the package runs from.

``code_commit()`` is the commit's hash, with ``+dirty`` when tracked files differ from it, or
``unknown`` outside a git checkout (an installed wheel, a copied tree). Results rows, run configs,
training runs and checkpoint manifests carry it.
"""

from __future__ import annotations

import functools
import subprocess
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


@functools.lru_cache(maxsize=1)
def code_commit() -> str:
    """The commit of the checkout holding this package ('unknown' without git or outside a checkout)."""
    if not (ROOT / ".git").exists():
        return "unknown"
    try:
        head = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "HEAD"], capture_output=True, text=True,
                              timeout=10, check=True).stdout.strip()
        dirty = subprocess.run(["git", "-C", str(ROOT), "status", "--porcelain", "--untracked-files=no"],
                               capture_output=True, text=True, timeout=10, check=True).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    return head + ("+dirty" if dirty else "") if head else "unknown"
