"""Files written atomically (temp file in the same folder, then rename) and read defensively."""

from __future__ import annotations

import contextlib
import io
import json
import os
import tempfile
from pathlib import Path

import numpy as np

from mixioc.core.errors import MixiocError

HEADER_KEY = "__header__"


def default_cache_dir() -> Path:
    """Where mixioc keeps what it can remake (experts' HJB solutions, demonstration pools,
    JAX's compiled programs): $MIXIOC_CACHE, else ~/.cache/mixioc."""
    return Path(os.environ.get("MIXIOC_CACHE") or Path.home() / ".cache" / "mixioc")


_UMASK = os.umask(0)
os.umask(_UMASK)


@contextlib.contextmanager
def atomic_path(path):
    """Yield a temporary path beside `path`; on success it replaces `path` in one rename.

    A crash at any moment leaves either the old file or the new one, never half of either.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    handle, temporary = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    os.close(handle)
    try:
        yield Path(temporary)
        with open(temporary, "rb") as written:
            os.fsync(written.fileno())
        os.chmod(temporary, 0o666 & ~_UMASK)  # mkstemp makes 0600; give the usual mode
        os.replace(temporary, path)
    finally:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(temporary)


def atomic_write_text(path, text: str) -> None:
    with atomic_path(path) as temporary:
        temporary.write_text(text)


def atomic_write_npz(path, header: dict, arrays: dict[str, np.ndarray]) -> None:
    """An npz of `arrays` plus a JSON `header` stored as bytes under `__header__`."""
    encoded = np.frombuffer(json.dumps(header).encode(), dtype=np.uint8)
    with atomic_path(path) as temporary, open(temporary, "wb") as stream:
        np.savez(stream, **{HEADER_KEY: encoded}, **arrays)


def read_npz(path, expected_format: str, max_version: int, what: str):
    """Read a file written by `atomic_write_npz`; any damage becomes one `MixiocError`."""
    path = Path(path)
    if not path.is_file():
        raise MixiocError(f"{what} {path} does not exist")
    try:
        # Read the bytes first: np.load on a damaged file can leave its handle open.
        with np.load(io.BytesIO(path.read_bytes()), allow_pickle=False) as archive:
            arrays = {name: archive[name] for name in archive.files}  # reads every CRC
    except Exception as error:  # noqa: BLE001 - zipfile and numpy raise many kinds on damage
        if isinstance(error, MemoryError):
            raise
        problem = type(error).__name__
        raise MixiocError(f"{what} {path} is corrupt or truncated ({problem})") from None
    if HEADER_KEY not in arrays:
        raise MixiocError(f"{what} {path} is not a mixioc file (no header)")
    try:
        header = json.loads(arrays.pop(HEADER_KEY).tobytes().decode())
    except (UnicodeDecodeError, json.JSONDecodeError):
        raise MixiocError(f"{what} {path} has a corrupt header") from None
    if not isinstance(header, dict) or header.get("format") != expected_format:
        found = header.get("format") if isinstance(header, dict) else None
        raise MixiocError(f"{path} is not a {what} (format {found!r}, expected "
                          f"{expected_format!r})")
    version = header.get("version")
    if not isinstance(version, int) or not 1 <= version <= max_version:
        raise MixiocError(f"{what} {path} has version {version!r}; this mixioc reads up to "
                          f"version {max_version}")
    return header, arrays
