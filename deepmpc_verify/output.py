"""Atomic result files: write to a temporary file in the same folder, then rename; and reading them back.

A file is written with the permissions of any file the user creates (``0o666``
less the process's umask), not the ``0o600`` of :func:`tempfile.mkstemp`.

Reading a saved file that is damaged or not what the tool wrote (not
JSON, a list instead of an object, ...) is a
:class:`~deepmpc_verify.config.ConfigError` naming the file.
"""

from __future__ import annotations

import io
import json
import os
import tempfile
from pathlib import Path

import numpy as np

from certificates.jsonable import jsonable as _jsonable


def dumps(obj) -> str:
    """Deterministic JSON (sorted keys, non-finite floats as null)."""
    return json.dumps(_jsonable(obj), indent=2, sort_keys=True, allow_nan=False) + "\n"


def current_umask() -> int:
    """The process's umask, read without changing it where the system says it (Linux), else set and restored."""
    try:
        with open("/proc/self/status", encoding="ascii") as fh:
            for line in fh:
                if line.startswith("Umask:"):
                    return int(line.split()[1], 8)
    except (OSError, ValueError):
        pass
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def file_mode() -> int:
    """The mode a new result file gets: ``0o666`` less the umask (what ``open(path, "w")`` would give)."""
    return 0o666 & ~current_umask()


def write_bytes(path: Path, data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically (a temporary file in the same folder, then a rename), mode :func:`file_mode`."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        try:
            os.fchmod(fd, file_mode())
        except OSError:  # a file system without modes (vfat): it keeps mkstemp's 0o600, the safe side
            pass
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise
    return path


def write_json(path: Path, obj) -> Path:
    return write_bytes(path, dumps(obj).encode())


def write_text(path: Path, text: str) -> Path:
    return write_bytes(path, text.encode())


def write_npz(path: Path, arrays: dict[str, np.ndarray]) -> Path:
    buf = io.BytesIO()
    np.savez_compressed(buf, **arrays)
    return write_bytes(path, buf.getvalue())


def read_json(path: Path) -> dict:
    """A saved JSON object (``certificate.json``, ``simulation.json``, ``run.json``).

    Raises
    ------
    ConfigError
        The file cannot be read, is not UTF-8 JSON, or is not a JSON object; the message names the file.
    """
    from .config import ConfigError

    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except UnicodeDecodeError:
        raise ConfigError(f"{path}: not UTF-8 text") from None
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read ({exc.strerror or type(exc).__name__})") from None
    try:
        data = json.loads(text)
    except json.JSONDecodeError as exc:
        raise ConfigError(f"{path}: not valid JSON ({exc.msg} at line {exc.lineno}, column {exc.colno})") from None
    except RecursionError:
        raise ConfigError(f"{path}: not valid JSON (nested too deeply)") from None
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: wrong structure: expected an object, got a JSON {_json_kind(data)}")
    return data


def _json_kind(value) -> str:
    if isinstance(value, bool):
        return "boolean"
    return {dict: "object", list: "array", str: "string", int: "number", float: "number", type(None): "null"}.get(
        type(value), type(value).__name__)
