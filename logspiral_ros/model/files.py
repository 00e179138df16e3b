"""Output files written whole: a reader (or a user after Ctrl-C) finds the old file or the
new one, never half of one."""
from __future__ import annotations

import os
import threading
from collections.abc import Callable
from pathlib import Path


def write_atomic(path: str | Path, write: Callable[[Path], object]) -> Path:
    """``write(tmp)`` to a temporary file beside ``path``, then rename it onto ``path`` (a
    rename within one folder is atomic); on any failure, Ctrl-C too, the temporary is
    removed and ``path`` is as it was. The temporary is named for this process and thread
    (no two writers share one), is created by ``write`` (the usual permissions, not
    mkstemp's 0600) and ends in ``path``'s extension (matplotlib picks the format from it).
    Creates the parent folders."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f'.{path.stem}.tmp{os.getpid()}-{threading.get_ident()}'
                         f'{path.suffix}')
    try:
        write(tmp)
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return path
