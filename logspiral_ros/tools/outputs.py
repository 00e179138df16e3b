"""Output files of the offline tools: checked before any work (written whole by
:func:`logspiral_ros.model.files.write_atomic`)."""
from __future__ import annotations

import os
from collections.abc import Collection
from pathlib import Path


class OutputError(ValueError):
    """An output path that cannot be written; the message is one line."""


def plot_formats() -> set[str]:
    """File extensions matplotlib can write (without the dot)."""
    from matplotlib.backend_bases import FigureCanvasBase
    return set(FigureCanvasBase.get_supported_filetypes())


def _writable_ancestor(path: Path, what: str) -> None:
    """The nearest existing ancestor must be a directory we may create files in."""
    parent = path.parent
    while not parent.exists() and parent != parent.parent:
        parent = parent.parent
    if not parent.is_dir():
        raise OutputError(f'{what}: {parent} is not a directory')
    if not os.access(parent, os.W_OK | os.X_OK):
        raise OutputError(f'{what}: {parent} is not writable')


def check_output_file(option: str, path: str | Path,
                      extensions: Collection[str] | None = None) -> Path:
    """A file path that can be written, with one of the extensions (no dot)."""
    path = Path(path)
    what = f'{option} {path}'
    if extensions is not None and path.suffix.lower().lstrip('.') not in extensions:
        allowed = ', '.join('.' + e for e in sorted(extensions))
        raise OutputError(f'{what}: the extension must be one of {allowed}')
    if path.is_dir():
        raise OutputError(f'{what}: is a directory')
    _writable_ancestor(path, what)
    return path


def check_output_dir(option: str, path: str | Path) -> Path:
    """A folder that exists as a writable directory or can be created."""
    path = Path(path)
    what = f'{option} {path}'
    if path.exists():
        if not path.is_dir():
            raise OutputError(f'{what}: exists and is not a directory')
        if not os.access(path, os.W_OK | os.X_OK):
            raise OutputError(f'{what}: is not writable')
        return path
    _writable_ancestor(path, what)
    return path
