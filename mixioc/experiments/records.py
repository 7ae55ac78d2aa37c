"""What every sweep keeps on disk: a manifest that refuses to mix settings, and a results CSV
rewritten atomically after each finished group, so an interrupted sweep resumes."""

from __future__ import annotations

import csv
import datetime
import io
import json
import platform
import subprocess
from pathlib import Path

from mixioc.core.errors import MixiocError
from mixioc.core.io import atomic_write_text


def cpu_model() -> str:
    """The machine's CPU model (lscpu's 'Model name'), which every recorded result names."""
    try:
        out = subprocess.run(["lscpu"], capture_output=True, text=True).stdout
        return next(line.split(":", 1)[1].strip() for line in out.splitlines()
                    if line.startswith("Model name"))
    except (OSError, StopIteration):
        return platform.processor()


VECTOR_EXTENSIONS = ("sse4_2", "avx", "avx2", "fma", "avx512f", "avx512_bf16", "amx_tile")
"""The CPU flags a run records: XLA compiles for the vector units it finds, so two CPUs of one
model name can round a long fit differently."""


def cpu_vector_extensions() -> list[str]:
    """Which of `VECTOR_EXTENSIONS` this CPU has (/proc/cpuinfo's flags; none where it cannot
    be read)."""
    try:
        with open("/proc/cpuinfo") as stream:
            flags = next(line.split(":", 1)[1].split() for line in stream
                         if line.startswith("flags"))
    except (OSError, StopIteration, IndexError):
        return []
    return [name for name in VECTOR_EXTENSIONS if name in flags]


def code_version() -> dict:
    """The commit of the mixioc checkout that runs (short hash) and whether its library
    files differ from it; the commit None where mixioc does not run from a git checkout."""
    root = Path(__file__).resolve().parents[2]

    def git(*argv) -> str | None:
        try:
            done = subprocess.run(["git", "-C", str(root), *argv], capture_output=True,
                                  text=True, timeout=30)
        except (OSError, subprocess.SubprocessError):
            return None
        return done.stdout.strip() if done.returncode == 0 else None

    top = git("rev-parse", "--show-toplevel")
    commit = git("rev-parse", "--short", "HEAD")
    # An installed copy (site-packages) inside someone's repository is not that commit.
    if commit is None or top is None or Path(top).resolve() != root:
        return {"commit": None}
    return {"commit": commit,
            "uncommitted_library_changes": bool(git("status", "--porcelain", "--", "mixioc"))}


RUNS = "runs.json"
"""Each folder's record of the invocations that wrote it, one entry per start."""


def utc_now() -> str:
    return datetime.datetime.now(datetime.UTC).strftime("%Y-%m-%d %H:%M:%S UTC")


def record_invocation(out: Path, entry: dict) -> None:
    """Append `entry` (what one start of a sweep did: its command, commit, CPU, times) to
    out/runs.json, atomically; an unreadable record is kept aside as runs.json.unreadable
    and a new one started."""
    path = Path(out) / RUNS
    try:
        entries = json.loads(path.read_text()) if path.is_file() else []
    except (OSError, json.JSONDecodeError, UnicodeDecodeError):
        entries = None
    if not isinstance(entries, list):
        path.replace(path.with_name(RUNS + ".unreadable"))
        entries = []
    atomic_write_text(path, json.dumps(entries + [entry], indent=2) + "\n")


def claim(out: Path, digest: str, described: dict) -> None:
    """Write out/sweep.json, refusing a folder that holds a sweep with another digest."""
    out.mkdir(parents=True, exist_ok=True)
    manifest = out / "sweep.json"
    if manifest.is_file():
        try:
            previous = json.loads(manifest.read_text())
        except (OSError, json.JSONDecodeError):
            previous = None
        if previous and previous.get("digest") != digest:
            raise MixiocError(f"{out} holds a sweep with other settings; use another --out or "
                              "delete it")
    atomic_write_text(manifest, json.dumps({"digest": digest, **described}, indent=2,
                                           default=str))


def read_rows(path: Path, columns) -> list[dict]:
    """The rows of a results CSV (none if it does not exist), refusing a file with other
    columns or one that cannot be read."""
    if not path.is_file():
        return []
    try:
        with path.open(newline="") as stream:
            rows = list(csv.DictReader(stream))
    except (OSError, csv.Error, UnicodeDecodeError) as error:
        raise MixiocError(f"{path} is unreadable ({error}); move it away to start afresh") from None
    if rows and set(rows[0]) != set(columns):
        raise MixiocError(f"{path} has columns {sorted(rows[0])}, not a sweep's results")
    return rows


def write_rows(path: Path, rows: list[dict], columns, order) -> None:
    """Write `rows` sorted by `order` (a key function) as a CSV, atomically."""
    buffer = io.StringIO()
    writer = csv.DictWriter(buffer, fieldnames=columns, lineterminator="\n")
    writer.writeheader()
    writer.writerows(sorted(rows, key=order))
    atomic_write_text(path, buffer.getvalue())


class ResultTable:
    """A results CSV that a sweep appends to: rows keyed by their cells, kept sorted, and
    rewritten atomically after every block, so an interrupted sweep resumes where it
    stopped and no row is ever written twice."""

    def __init__(self, path: Path, columns, key):
        self.path = Path(path)
        self.columns = tuple(columns)
        self.key = key
        self.rows = read_rows(self.path, self.columns)
        self.done = {key(row) for row in self.rows}

    def add(self, rows: list[dict]) -> None:
        fresh = [row for row in rows if self.key(row) not in self.done]
        if not fresh:
            return
        self.rows.extend(fresh)
        self.done.update(self.key(row) for row in fresh)
        write_rows(self.path, self.rows, self.columns, self.key)
