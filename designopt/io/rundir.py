"""Run directories: one per run, created by the first write, every file written atomically.

A run that fails before writing anything (e.g. config validation) leaves no directory
behind, and a crash mid-write leaves the previous version of a file intact, never a
truncated one. With `--force` an existing directory is reused file by file; files the new
run does not write are left as they were.
"""

from __future__ import annotations

import hashlib
import io
import json
import os
import platform
import uuid
from datetime import datetime, timezone
from pathlib import Path
from typing import Optional

import casadi
import numpy as np
import yaml

from designopt.errors import RunDirError
from designopt.schema import to_plain
from designopt.version import __version__

_STAMP = "%Y%m%dT%H%M%SZ"


def default_run_dir(config_path, root="results", *, now: datetime | None = None) -> Path:
    """`<root>/<config stem>-<UTC YYYYmmddTHHMMSSZ>`, suffixed `-2`, `-3`, ... if taken.

    Only directories that exist count as taken, and run directories appear at their first
    write, so two runs of one config started in the same second before either writes can
    still pick the same name.
    """
    stamp = (now or datetime.now(timezone.utc)).astimezone(timezone.utc).strftime(_STAMP)
    base = Path(root) / f"{Path(config_path).stem}-{stamp}"
    candidate, n = base, 1
    while candidate.exists():
        n += 1
        candidate = base.with_name(f"{base.name}-{n}")
    return candidate


def prepare_run_dir(out, config_path, *, force: bool) -> Path:
    """The directory a run writes to: `out`, or `default_run_dir(config_path)` if None.

    Creates nothing (see `RunDir`). Refuses a non-empty `out` unless `force`.
    """
    if out is None:
        out = default_run_dir(config_path)
        _require_writable(out)
        return out
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise RunDirError(f"{out} exists and is not a directory; choose another --out")
    if out.is_dir() and any(out.iterdir()) and not force:
        raise RunDirError(f"refusing to write into non-empty {out}; pass --force to overwrite or choose another --out")
    _require_writable(out)
    return out


def _require_writable(out: Path) -> None:
    """The run directory can be created and written: its nearest existing ancestor is a writable
    directory (checked before the run, so a long computation never ends on an unwritable path)."""
    node = out
    while not node.exists():
        if node.parent == node:
            break
        node = node.parent
    if not node.is_dir():
        raise RunDirError(f"cannot create {out}: {node} is a file, not a directory; choose another --out")
    if not os.access(node, os.W_OK | os.X_OK):
        raise RunDirError(f"cannot write {out}: {node} is not writable (permission denied); choose another --out")


class RunDir:
    """Writes the files of one run into `path`, creating the directory on the first write.

    File names are relative to `path` and may contain subdirectories. Every `write_*` returns
    the path written.
    """

    def __init__(self, path, *, started: datetime | None = None):
        self.path = Path(path)
        self.started = started or datetime.now(timezone.utc)

    def write_text(self, name: str, text: str) -> Path:
        return self._write_bytes(name, text.encode("utf-8"))

    def write_bytes(self, name: str, data: bytes) -> Path:
        return self._write_bytes(name, data)

    def write_json(self, name: str, obj) -> Path:
        """JSON with indent 2 in insertion order; numpy values become numbers/lists.

        Non-finite floats are written as Python's json writes them (NaN, Infinity).
        """
        return self.write_text(name, json.dumps(to_plain(obj), indent=2) + "\n")

    def write_yaml(self, name: str, obj) -> Path:
        return self.write_text(name, _yaml_text(obj))

    def write_csv(self, name: str, header: list[str], rows) -> Path:
        """A numeric table; `header` names carry units (`t_s`, `x_m`) and rows are 2-D.

        Values are written with repr, the shortest text that reads back to the same float.
        """
        table = np.asarray(rows, dtype=float)
        if table.ndim != 2 or table.shape[1] != len(header):
            raise ValueError(f"{name}: {len(header)} header columns but rows have shape {table.shape}")
        if any("," in h or "\n" in h for h in header):
            raise ValueError(f"{name}: header names must not contain commas or newlines: {header}")
        lines = [",".join(header), *(",".join(map(repr, row)) for row in table.tolist())]
        return self.write_text(name, "\n".join(lines) + "\n")

    def save_figure(self, name: str, fig, **savefig_kwargs) -> Path:
        """Save a matplotlib figure in the format its suffix names (`.png`, `.pdf`, `.svg`).

        Rendering goes through a memory buffer, so any backend works; figures made with
        `matplotlib.figure.Figure()` need no pyplot or GUI at all.
        """
        suffix = Path(name).suffix
        if not suffix:
            raise ValueError(f"{name}: figure name needs a suffix such as .png")
        buffer = io.BytesIO()
        fig.savefig(buffer, format=suffix[1:], **savefig_kwargs)
        return self._write_bytes(name, buffer.getvalue())

    def log_path(self, name: str) -> Path:
        """The path of a log file appended to while running; creates the directory."""
        return self._target(name)

    def write_provenance(self, config_plain: dict, config_text_original: str, argv: list[str]) -> str:
        """Write config.yaml (what ran), config_original.yaml and manifest.json.

        Returns the sha256 of config.yaml's text, which manifest.json records as well.
        """
        resolved = _yaml_text(config_plain)
        digest = hashlib.sha256(resolved.encode("utf-8")).hexdigest()
        self.write_text("config.yaml", resolved)
        self.write_text("config_original.yaml", config_text_original)
        self.write_json(
            "manifest.json",
            {
                "designopt_version": __version__,
                "started_utc": self.started.astimezone(timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ"),
                "argv": list(argv),
                "python_version": platform.python_version(),
                "casadi_version": casadi.__version__,
                "numpy_version": np.__version__,
                "config_sha256": digest,
            },
        )
        return digest

    @classmethod
    def for_result(cls, run_dir, config_plain: dict, *, force: bool = False) -> "RunDir":
        """The run directory a result is saved into (``save(run_dir)`` of the library's results):
        a command's own RunDir as it is; a path, refused when it is a non-empty directory unless
        ``force``, with the exact config written there (config.yaml, manifest.json) first."""
        if isinstance(run_dir, RunDir):
            return run_dir
        out = cls(prepare_run_dir(run_dir, None, force=force))
        out.write_provenance(config_plain, _yaml_text(config_plain), ["designopt library: result.save"])
        return out

    def config_sha256(self) -> Optional[str]:
        """The sha256 of the run's config.yaml (manifest.json's config_sha256); None before it is written."""
        path = self.path / "config.yaml"
        return hashlib.sha256(path.read_bytes()).hexdigest() if path.is_file() else None

    def _target(self, name: str) -> Path:
        relative = Path(name)
        if relative.is_absolute() or ".." in relative.parts:
            raise ValueError(f"run file names must stay inside the run directory, got {name!r}")
        target = self.path / relative
        target.parent.mkdir(parents=True, exist_ok=True)
        return target

    def _write_bytes(self, name: str, data: bytes) -> Path:
        try:
            return self._write_atomically(self._target(name), data)
        except OSError as err:   # disk full, permissions changed mid-run: one line, exit 2
            raise RunDirError(f"cannot write {self.path / name}: {err.strerror or err}") from None

    @staticmethod
    def _write_atomically(target: Path, data: bytes) -> Path:
        # A unique hidden sibling keeps os.replace on one filesystem, hence atomic. os.open with
        # 0o666 lets the umask set the permissions (tempfile.mkstemp would leave them 0600).
        temporary = target.with_name(f".{target.name}.{uuid.uuid4().hex}.tmp")
        fd = os.open(temporary, os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_BINARY", 0), 0o666)
        try:
            with os.fdopen(fd, "wb") as stream:
                stream.write(data)
                stream.flush()
                os.fsync(stream.fileno())
            os.replace(temporary, target)
        except BaseException:
            temporary.unlink(missing_ok=True)
            raise
        return target


def write_new_file(out: Path, data: str | bytes, *, force: bool) -> Path:
    """Write ``data`` (text as UTF-8) to the file ``out`` atomically; refuse an existing file unless
    ``force``, and a directory always (an export, an animation: files a user names)."""
    out = Path(out)
    if out.is_dir():
        raise RunDirError(f"{out}: is a directory; expected a file path for --out")
    if out.exists() and not force:
        raise RunDirError(f"{out}: exists; pass --force to overwrite it or choose another --out")
    try:
        return RunDir(out.parent).write_bytes(out.name, data.encode("utf-8") if isinstance(data, str) else data)
    except OSError as err:
        raise RunDirError(f"{out}: cannot write: {err.strerror or err}") from None


def command_of(run_dir: Path):
    """The designopt command that wrote ``run_dir`` (manifest.json's argv), None if it cannot say."""
    try:
        argv = json.loads((Path(run_dir) / "manifest.json").read_text(encoding="utf-8")).get("argv")
    except (OSError, UnicodeDecodeError, json.JSONDecodeError, AttributeError):
        return None
    if isinstance(argv, list) and len(argv) > 1 and isinstance(argv[1], str):
        return argv[1]
    return None


def _yaml_text(obj) -> str:
    return yaml.safe_dump(to_plain(obj), sort_keys=False, allow_unicode=True)
