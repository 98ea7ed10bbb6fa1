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

from .config import read_guarded  # noqa: F401 - every saved file of the tool is read through it


#: ``DEEPMPC_FIGURES=0`` in the environment: ``certify``, ``simulate`` and ``report`` draw no figures (the report
#: says so); ``1`` or unset: they are drawn. For pipelines that read the JSON files only (and the tool's own tests).
FIGURES_ENV = "DEEPMPC_FIGURES"


def figures_wanted() -> bool:
    """Whether the figures are drawn (:data:`FIGURES_ENV`); ConfigError naming the variable for another value."""
    from .config import ConfigError

    text = (os.environ.get(FIGURES_ENV) or "").strip()
    if text not in ("", "0", "1"):
        shown = text if len(text) <= 40 else text[:40] + "..."
        raise ConfigError(f"{FIGURES_ENV}: expected 0 (no figures) or 1, got {shown!r}")
    return text != "0"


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
    """The arrays as an uncompressed ``.npz``: simulated floats compress by a fifth only, and compressing the
    500 MB of 1000 runs of the paper's config took 16 s of a 146 s job (writing them now takes about one)."""
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    return write_bytes(path, buf.getvalue())


#: The most a saved JSON file of the tool may hold (a certificate of 100000 runs is well below it).
MAX_JSON_BYTES = 256 * 2**20
#: The most a saved array file (``trajectories.npz``, a saved run) may hold.
MAX_NPZ_BYTES = 4 * 2**30


def read_json(path: Path) -> dict:
    """A saved JSON object (``certificate.json``, ``simulation.json``, ``run.json``), read by :func:`read_guarded`.

    Raises
    ------
    ConfigError
        The file cannot be read, is not UTF-8 JSON, or is not a JSON object; the message names the file.
    """
    path = Path(path)
    return json_object(path, read_guarded(path, MAX_JSON_BYTES))


def json_object(path: Path, data: bytes) -> dict:
    """The JSON object in the bytes ``data`` read from ``path``.

    Raises
    ------
    ConfigError
        Not UTF-8 JSON, or not a JSON object; the message names the file.
    """
    from .config import ConfigError

    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError:
        raise ConfigError(f"{path}: not UTF-8 text") from None
    try:
        obj = json.loads(text)
    except json.JSONDecodeError as exc:
        raise ConfigError(f"{path}: not valid JSON ({exc.msg} at line {exc.lineno}, column {exc.colno})") from None
    except RecursionError:
        raise ConfigError(f"{path}: not valid JSON (nested too deeply)") from None
    if not isinstance(obj, dict):
        raise ConfigError(f"{path}: wrong structure: expected an object, got a JSON {_json_kind(obj)}")
    return obj


def _json_kind(value) -> str:
    if isinstance(value, bool):
        return "boolean"
    return {dict: "object", list: "array", str: "string", int: "number", float: "number", type(None): "null"}.get(
        type(value), type(value).__name__)


# --------------------------------------------------------------------------- one generation per results folder

#: The file that says which job wrote a results folder, and what each of its files held.
MANIFEST = "manifest.json"
MANIFEST_SCHEMA = "deepmpc-verify/manifest/v1"
#: The data files of a results folder (the report and the figures are drawn from them).
DATA_FILES = ("config.yaml", "certificate.json", "simulation.json", "trajectories.npz", "run.json")
#: Drawn from the data files: removed first when a job starts writing, so a folder never shows a stale one.
REPORT_FILES = ("report.md", "report.html")


def _sha256(path: Path) -> str:
    import hashlib

    limit = MAX_NPZ_BYTES if path.suffix == ".npz" else MAX_JSON_BYTES
    return hashlib.sha256(read_guarded(path, limit)).hexdigest()


def begin_generation(out: Path, figures: tuple[str, ...] | None = None) -> None:
    """Before a job writes its files into ``out``: the manifest, the report and the figures of the previous job
    are removed, so that a job killed while writing leaves a folder without a manifest (which ``report DIR``
    refuses), never one whose report, figures or manifest speak for other files. ``figures``: the figures the job
    draws (None: every ``fig_*.png``, as ``certify`` redraws them all)."""
    out = Path(out)
    figs = list(out.glob("fig_*.png")) if figures is None else [out / n for n in figures]
    for p in [out / MANIFEST, *(out / n for n in REPORT_FILES), *figs]:
        try:
            p.unlink()
        except (FileNotFoundError, IsADirectoryError):
            pass


def write_manifest(out: Path, names=DATA_FILES, **meta) -> Path:
    """The manifest of the data files ``names`` the job wrote into ``out`` (written last, atomically): their
    SHA-256 and sizes. A data file of another job left in the folder is not in it (``report DIR`` refuses it)."""
    out = Path(out)
    files = {}
    for name in names:
        p = out / name
        if p.is_file():
            files[name] = {"sha256": _sha256(p), "bytes": p.stat().st_size}
    return write_json(out / MANIFEST, {"schema": MANIFEST_SCHEMA, **meta, "files": files})


def manifest_problems(out: Path) -> list[str]:
    """What does not belong to the job recorded in ``out``'s manifest: each data file that differs from its
    recorded SHA-256, is missing, or is present but not recorded; or that there is no (readable) manifest."""
    from .config import ConfigError

    out = Path(out)
    try:
        man = read_json(out / MANIFEST)
    except ConfigError as exc:
        if not (out / MANIFEST).exists() and not (out / MANIFEST).is_symlink():
            return [f"no {MANIFEST}: the job that wrote this folder did not finish (or predates it)"]
        return [str(exc)]
    files = man.get("files")
    if man.get("schema") != MANIFEST_SCHEMA or not isinstance(files, dict):
        return [f"{out / MANIFEST}: not a manifest of this tool"]
    problems = []
    for name in DATA_FILES:
        p, rec = out / name, files.get(name)
        present = p.exists() or p.is_symlink()
        if rec is None:
            if present:
                problems.append(f"{name} is not part of the job that wrote {MANIFEST}")
            continue
        if not present:
            problems.append(f"{name} is missing")
            continue
        try:
            same = isinstance(rec, dict) and _sha256(p) == rec.get("sha256")
        except ConfigError as exc:
            problems.append(str(exc))
            continue
        if not same:
            problems.append(f"{name} differs from what the job that wrote {MANIFEST} saved")
    return problems


# --------------------------------------------------------------------------- an output folder, checked before any work

#: The files a results folder gets (none of them may be a folder).
RESULT_FILES = ("config.yaml", "certificate.json", "simulation.json", "trajectories.npz", "run.json", "report.md",
                "report.html", "fig_states.png", "fig_inputs.png", "fig_learned.png", "fig_phase.png", "fig_value.png",
                "manifest.json")
#: What each command writes into its folder (besides the hidden ``.runs``); a ``fig_*.png`` is a figure of the
#: report, redrawn by ``certify`` (and ``report``).
WRITES = {
    "certify": RESULT_FILES,
    "simulate": ("simulation.json", "trajectories.npz", "run.json", "fig_states.png", "fig_inputs.png",
                 "fig_learned.png", "manifest.json"),
    "frontier": ("frontier.json", "frontier.png"),
}


def os_reason(exc: OSError) -> str:
    return exc.strerror or type(exc).__name__


def _probe(folder: Path) -> None:
    """Create and remove a file in ``folder`` (raises ``OSError`` where that is not possible)."""
    fd, name = tempfile.mkstemp(prefix=".deepmpc-verify-probe-", dir=folder)
    os.close(fd)
    os.unlink(name)


def _existing_ancestor(path: Path, option: str) -> tuple[Path, list[Path]]:
    """The nearest existing folder of ``path`` (itself or an ancestor) and the missing folders below it, top first."""
    from .config import ConfigError, one_line

    shown = one_line(str(path))
    missing: list[Path] = []
    p = path
    while True:
        at = "" if p == path else f": {one_line(str(p))}"
        try:
            if p.is_symlink() and not p.exists():
                raise ConfigError(f"{option}: {shown}{at} is a symbolic link to nothing (dangling)")
            if p.exists():
                if not p.is_dir():
                    raise ConfigError(f"{option}: {shown} exists and is not a folder" if p == path
                                      else f"{option}: {shown}{at} is a file, not a folder")
                return p, missing[::-1]
        except OSError as exc:
            raise ConfigError(f"{option}: {shown}: cannot access {one_line(str(p))} ({os_reason(exc)})") from None
        missing.append(p)
        if p.parent == p:
            raise ConfigError(f"{option}: {shown}: no existing folder above it")
        p = p.parent


def check_writable(folder: Path, path: Path, option: str) -> None:
    """``folder`` takes a new file (a probe is created and removed), else a ``ConfigError`` naming ``option``."""
    from .config import ConfigError, one_line

    try:
        _probe(folder)
    except OSError as exc:
        where = "" if folder == path else f" (cannot create files in {one_line(str(folder))})"
        raise ConfigError(f"{option}: {one_line(str(path))}: not writable{where}: {os_reason(exc)}") from None


def check_out_folder(out: Path, option: str, result_files: tuple[str, ...], created: list | None = None) -> None:
    """Refuse an output folder that cannot be written, before any work, then create it.

    Refused (a ``ConfigError`` naming ``option``): a path under a file, a
    dangling symbolic link, an existing file, a folder (or the nearest
    existing ancestor of a new one) where a probe file cannot be created and
    removed (read-only folder or file system), a result file that is a
    folder, a ``.runs`` that is not a folder. The folders created are
    appended to ``created`` (the CLI removes them again when the job fails).
    """
    from .config import ConfigError, one_line

    out = Path(out)
    base, missing = _existing_ancestor(out, option)
    check_writable(base, out, option)
    for folder in missing:
        try:
            folder.mkdir()
        except FileExistsError:
            if not folder.is_dir():
                raise ConfigError(f"{option}: {one_line(str(out))}: {one_line(str(folder))} exists and is not a "
                                  "folder") from None
            continue
        except OSError as exc:
            raise ConfigError(f"{option}: {one_line(str(out))}: cannot create {one_line(str(folder))} "
                              f"({os_reason(exc)})") from None
        if created is not None:
            created.append(folder)
    if not missing:
        for name in result_files:
            if (out / name).is_dir():
                raise ConfigError(f"{option}: {one_line(str(out / name))} is a folder; the results need that name for "
                                  "a file")
        runs = out / ".runs"
        if (runs.exists() or runs.is_symlink()) and not runs.is_dir():
            raise ConfigError(f"{option}: {one_line(str(runs))} is not a folder; finished runs are kept there")
