"""Run directories: written atomically, chunk by chunk, the manifest last; read back whole.

A run directory holds ``samples.parquet``, ``trajectories.parquet``, ``steps.parquet``
and ``manifest.json``. Chunks are written atomically (temporary file, then rename) as
workers finish them; the final tables are assembled from the chunks and the manifest is
written last, so a directory without a complete manifest is never mistaken for a run.
Every Parquet file also carries the run's metadata in its schema, so a file copied out
of its directory still says what produced it.
"""

from __future__ import annotations

import errno
import fcntl
import hashlib
import json
import os
import platform
import shlex
import shutil
import subprocess
import tempfile
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from datetime import UTC, datetime
from importlib import metadata as importlib_metadata
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq

from satmpc_bench.core.errors import ResultsError, UserError, WriteError
from satmpc_bench.storage.schema import (
    COLUMNS,
    FLOAT_LIST,
    INT_LIST,
    SORT_KEYS,
    STRING_LIST,
    TABLES,
)
from satmpc_bench.storage.upgrade import upgraded

# Arrow's default allocator (mimalloc) keeps a heap per thread and returns little of it:
# the final assembly left the driver 120 MB above its floor for 20 MB allocated at most,
# and reading a table back doubled its size in resident memory. jemalloc returns it
# (20,000 samples, assembly: +138 MB with mimalloc, +61 with the system's malloc, +32
# with jemalloc; a report of 200,000: 475 MB peak, 524 with malloc); the system's malloc
# where a pyarrow build has no jemalloc (docs/performance-log.md, "memory pool"). A
# user's own choice (ARROW_DEFAULT_MEMORY_POOL) stands.
if "ARROW_DEFAULT_MEMORY_POOL" not in os.environ:
    try:
        pa.set_memory_pool(pa.jemalloc_memory_pool())
    except NotImplementedError:
        pa.set_memory_pool(pa.system_memory_pool())

# 2: trajectories gained u_gap_max / u_gap_mean (the real-time iteration's distance to
# the converged u(0)); version-1 runs are read with those columns empty.
# 3: a sample's class is a list (the bound of each input, ``bound``), and retries are
# fields, not text: samples' ``first_retried_from``, trajectories' ``retried_nlps`` and
# ``retried_from`` (version-2 runs said "(retry from X)" in first_status and detail, and
# "upper,none" in bound); older runs are read into this form (storage.upgrade).
# 4: samples gained each draw's decision route and seconds (``decision_routes``,
# ``decision_seconds``); version-3 runs are read with those columns empty.
SCHEMA_VERSION = 4
READABLE_VERSIONS = (1, 2, 3, 4)
MANIFEST = "manifest.json"
CHUNK_DIR = "chunks"
META_KEY = b"satmpc_bench"

_ARROW_TYPES = {
    "int64": pa.int64(),
    "float64": pa.float64(),
    "string": pa.string(),
    "bool": pa.bool_(),
    FLOAT_LIST: pa.list_(pa.float64()),
    INT_LIST: pa.list_(pa.int64()),
    STRING_LIST: pa.list_(pa.string()),
}
SCHEMAS: dict[str, pa.Schema] = {
    table: pa.schema([(name, _ARROW_TYPES[kind]) for name, kind in columns])
    for table, columns in COLUMNS.items()
}


@dataclass(frozen=True)
class Run:
    """A complete run read back from disk."""

    path: Path
    manifest: dict[str, Any]
    samples: pd.DataFrame
    trajectories: pd.DataFrame

    @property
    def has_steps(self) -> bool:
        """Does the run directory keep its per-step table (Fig. 2 and 3 need it)?"""
        return has_steps(self.path)

    def steps(self) -> pd.DataFrame:
        """Per-step data, read on demand (it is the largest table; a reference run may
        be kept without it, as the library systems' are in the repository), checked
        against the manifest's checksum when it is read."""
        verify_tables(self.path, self.manifest, ("steps",))
        return _read_table(self.path, "steps", self.manifest.get("schema_version"))


def has_steps(run_dir: Path) -> bool:
    """Does the run directory keep its per-step table? A reference run may be kept
    without it (the library systems' in the repository are)."""
    return (run_dir / "steps.parquet").is_file()


def versions() -> dict[str, str]:
    """Versions of the interpreter and of every package that can change a number."""
    out = {"python": platform.python_version()}
    for pkg in ("satmpc-bench", "casadi", "numpy", "pandas", "pyarrow", "joblib", "pydantic"):
        try:
            out[pkg] = importlib_metadata.version(pkg)
        except importlib_metadata.PackageNotFoundError:
            out[pkg] = "not installed"
    return out


def git_commit(package: Path | None = None) -> str:
    """The commit of the source tree this package runs from, or 'unknown'; "-dirty" where
    the package's own files differ from it (results, docs and tests written beside it
    do not make a run's code another one: `make systems` writes five runs into the tree
    one after the other, and every run after the first was marked dirty)."""
    here = package if package is not None else Path(__file__).resolve().parent.parent
    try:
        out = subprocess.run(
            ["git", "rev-parse", "HEAD"], cwd=here, capture_output=True, text=True, timeout=5
        )
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    if out.returncode != 0:
        return "unknown"
    commit = out.stdout.strip()
    try:
        dirty = subprocess.run(
            ["git", "status", "--porcelain", "--untracked-files=no", "--", "."],
            cwd=here,
            capture_output=True,
            text=True,
            timeout=5,
        )
    except (OSError, subprocess.SubprocessError):
        return commit + "-unknown-state"  # the commit is known, whether it is clean is not
    return commit + ("-dirty" if dirty.returncode == 0 and dirty.stdout.strip() else "")


def atomic_write_bytes(path: Path, data: bytes) -> None:
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    umask = os.umask(0)
    os.umask(umask)
    os.fchmod(fd, 0o666 & ~umask)  # mkstemp makes 0600; results are for everyone to read
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def write_json(path: Path, data: dict[str, Any]) -> None:
    """A JSON document written atomically (its folder made if missing), or a one-line
    UserError naming the path and the reason."""
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        atomic_write_bytes(path, (json.dumps(data, indent=2) + "\n").encode())
    except OSError as err:
        raise UserError(f"{path}: cannot write: {err.strerror or err}") from None


def to_table(name: str, df: pd.DataFrame, meta: dict[str, Any] | None) -> pa.Table:
    schema = SCHEMAS[name]
    if len(df) == 0:  # an empty frame has no element types to convert from
        table = schema.empty_table()
    else:
        table = pa.Table.from_pandas(df[schema.names], schema=schema, preserve_index=False)
    if meta is not None:
        table = table.replace_schema_metadata({META_KEY: json.dumps(meta).encode()})
    return table


def rows_to_table(name: str, rows: Mapping[str, Sequence[Any]]) -> pa.Table:
    """A table straight from a worker's column lists, the same as :func:`to_table` of
    their DataFrame (NaN is null, as from pandas) without making one: the driver converts
    every chunk, and the DataFrame alone cost more than Arrow's conversion
    (docs/performance-log.md, "rows_to_table")."""
    schema = SCHEMAS[name]
    if not rows or len(rows[schema.names[0]]) == 0:
        return schema.empty_table()
    arrays = [pa.array(rows[f.name], type=f.type, from_pandas=True) for f in schema]
    return pa.Table.from_arrays(arrays, schema=schema)


# Parquet's dictionary encoding does not pay on these tables: plain pages compress
# better under zstd and cost less to write (docs/performance-log.md, "USE_DICTIONARY").
# The columns read back the same.
USE_DICTIONARY = False


def _write_table(path: Path, table: pa.Table, compression: str = "zstd") -> dict[str, Any]:
    """Write a table atomically; its record: rows, bytes and SHA-256 of the file."""
    sink = pa.BufferOutputStream()
    pq.write_table(table, sink, compression=compression, use_dictionary=USE_DICTIONARY)
    data = sink.getvalue().to_pybytes()
    atomic_write_bytes(path, data)
    return {"rows": table.num_rows, "bytes": len(data), "sha256": hashlib.sha256(data).hexdigest()}


def _in_final_order(name: str, table: pa.Table) -> pa.Table:
    """A chunk's rows in the order of the final table (its sort keys), in its schema.

    Done as each chunk is written, while the workers compute the next ones, so that
    assembling the final tables (the run's serial tail) only reads and writes
    (docs/performance-log.md, "_in_final_order").
    """
    order = [(k, "ascending") for k in SORT_KEYS[name]]
    return table.sort_by(order).cast(SCHEMAS[name])


def file_digest(path: Path) -> tuple[int, str]:
    """(bytes, SHA-256) of a file."""
    h = hashlib.sha256()
    size = 0
    with path.open("rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
            size += len(block)
    return size, h.hexdigest()


def chunk_damage(chunks: Path, number: int) -> str | None:
    """Why chunk ``number`` cannot be used (None: every table verifies against the
    record written with it: its bytes and SHA-256, so the rows recorded are the file's)."""
    record_file = chunks / f"chunk-{number:06d}.json"
    try:
        record = json.loads(record_file.read_text(encoding="utf-8"))
        tables = record["tables"]
    except FileNotFoundError:
        return "no record of it was written (cut short)"
    except (OSError, ValueError, KeyError, TypeError):
        return "its record is damaged"
    for name in TABLES:
        file = chunks / f"{name}-{number:06d}.parquet"
        want = tables.get(name) if isinstance(tables, dict) else None
        if not isinstance(want, dict):
            return f"its record has no {name} table"
        if not file.is_file():
            return f"{file.name} is missing"
        size, digest = file_digest(file)
        if size != want.get("bytes"):
            return f"{file.name} has {size} bytes, {want.get('bytes')} were written"
        if digest != want.get("sha256"):
            return f"{file.name}'s checksum differs from the one written"
    return None


# Chunk files live until the run is assembled: written and read once, uncompressed
# (zstd's time per chunk, to write and again to read, buys nothing for a file read once;
# the final tables keep it: docs/performance-log.md, "CHUNK_COMPRESSION").
CHUNK_COMPRESSION = "none"
# Bytes (in Arrow) per row group of a final table: chunks are gathered to at least this
# much before they are written (one row group per chunk of 100 samples cost 3x the time
# to write and made larger files); memory stays one row group, whatever the run's size.
# Counted in bytes, not rows: a sample row (its lists) is ten times a step row, and
# 65,536 sample rows held the driver 76 MB above its floor (60,000 samples), 8 MB groups
# 47 MB (4 MB: 37 MB, for 0.4 % more file; docs/performance-log.md, "ROW_GROUP_BYTES").
ROW_GROUP_BYTES = 8 * 2**20


RUN_START = "run.json"


LOCK = ".lock"
# Fault injection for the disk-full test: writing chunk number N fails with ENOSPC.
WRITE_FAULT_ENV = "SATMPC_BENCH_ENOSPC_AT"


class DirectoryLock:
    """One writer per run directory: an exclusive ``flock`` on ``<dir>/.lock``, which
    names its holder (process, host, start time).

    The kernel drops the lock when its process ends, however it ends (SIGKILL, the OOM
    killer), so a lock file whose process is gone is simply taken over; ``note`` then
    says whose it was. On a file system without ``flock`` (some network mounts) the
    lock is not enforced (``note`` says so).
    """

    def __init__(self, directory: Path) -> None:
        self.directory = directory
        self.note = ""
        self._fd: int | None = None
        file = directory / LOCK
        try:
            fd = os.open(file, os.O_RDWR | os.O_CREAT, 0o644)
        except OSError as err:  # a read-only directory, a permission
            raise UserError(f"{directory}: cannot write here: {err.strerror or err}") from None
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = _describe(_holder(file))
            os.close(fd)
            raise UserError(
                f"{directory}: another run is writing here ({holder}): wait for it to "
                "finish or stop it; nothing was changed"
            ) from None
        except OSError as err:  # no flock here: go on unprotected, and say so
            self.note = f"{directory}: cannot lock ({err.strerror}): one writer at a time, please"
        old = _holder(file)
        if old is not None and old.get("pid") != os.getpid():
            self.note = (
                f"{directory}: took over the lock of {_describe(old)} (that process is gone)"
            )
        info = {"pid": os.getpid(), "host": platform.node(),
                "since": datetime.now(UTC).isoformat(timespec="seconds")}  # fmt: skip
        os.ftruncate(fd, 0)
        os.pwrite(fd, (json.dumps(info) + "\n").encode(), 0)
        self._fd = fd

    def release(self) -> None:
        """Let the next writer in (the lock file goes, then the lock)."""
        if self._fd is None:
            return
        (self.directory / LOCK).unlink(missing_ok=True)
        os.close(self._fd)
        self._fd = None

    def __del__(self) -> None:
        self.release()


def _holder(file: Path) -> dict[str, Any] | None:
    """What a lock file says of its holder (None when it names no one)."""
    try:
        info = json.loads(file.read_text(encoding="utf-8") or "{}")
    except (OSError, ValueError):
        return None
    return info if isinstance(info, dict) and "pid" in info else None


def _describe(info: dict[str, Any] | None) -> str:
    if info is None:
        return "a process that did not say who it is"
    return f"process {info.get('pid')} on {info.get('host', '?')} since {info.get('since', '?')}"


def _entries(path: Path) -> list[Path]:
    """A directory's entries but its lock file."""
    return [p for p in path.iterdir() if p.name != LOCK]


class RunWriter:
    """Writes one run directory: chunks as they arrive, then the final tables.

    ``run.json`` (the metadata, written first) marks a run in progress; ``resume`` picks
    such a directory up again, refusing when its config differs from the one given.
    The directory is locked (:class:`DirectoryLock`) from before anything in it is
    touched until the run is finalized or :meth:`release` is called.
    """

    def __init__(
        self, path: Path, meta: dict[str, Any], force: bool = False, resume: bool = False
    ) -> None:
        self.path = path
        self.chunks = path / CHUNK_DIR
        self.checksums: dict[str, str] = {}
        self.damaged: list[tuple[int, str]] = []
        if path.exists() and not path.is_dir():
            raise UserError(f"{path}: exists and is not a directory")
        if resume and not path.is_dir():
            raise UserError(f"{path}: no such run directory")
        if not resume and path.is_dir() and _entries(path) and not force:
            raise UserError(
                f"{path}: output directory exists and is not empty "
                "(use --resume to finish an interrupted run, --force to replace it, "
                "or choose another --out)"
            )
        try:
            path.mkdir(parents=True, exist_ok=True)
        except OSError as err:
            raise UserError(f"{path}: cannot create the output directory: {err.strerror}") from None
        self.lock = DirectoryLock(path)
        try:
            self._open(meta, force, resume)
        except OSError as err:  # a full disk or a permission before the first chunk
            self.lock.release()
            raise UserError(f"{path}: cannot write: {err.strerror or err}") from None
        except BaseException:
            self.lock.release()
            raise

    def release(self) -> None:
        """Unlock the directory (after finalize, or when a run stops early)."""
        self.lock.release()

    def _open(self, meta: dict[str, Any], force: bool, resume: bool) -> None:
        path = self.path
        if resume:
            self.meta = self._resume(meta)
            return
        if _entries(path):  # --force: everything but our lock goes
            for entry in _entries(path):
                if entry.is_dir() and not entry.is_symlink():
                    shutil.rmtree(entry)
                else:
                    entry.unlink()
        self.chunks.mkdir(parents=True, exist_ok=True)
        self.meta = meta
        atomic_write_bytes(path / RUN_START, (json.dumps(meta, indent=2) + "\n").encode())

    def _resume(self, meta: dict[str, Any]) -> dict[str, Any]:
        path = self.path
        old = _resumable_meta(path)
        diff = _first_difference(results_config(old.get("config")),
                                 results_config(meta["config"]), "config")  # fmt: skip
        if diff is not None:
            raise UserError(
                f"{path}: cannot resume: {diff} differs from the interrupted run "
                f"(to finish it as recorded: satmpc-bench run --out {path} --resume)"
            )
        if (path / MANIFEST).is_file():
            old = self._reopen(old)
        self.chunks.mkdir(parents=True, exist_ok=True)
        for tmp in self.chunks.glob(".*.tmp"):
            tmp.unlink()  # a write cut short: the chunk is redone
        old["resumed"] = [*old.get("resumed", []), meta["started_at"]]
        old["versions"], old["git_commit"] = meta["versions"], meta["git_commit"]
        return dict(old)

    def _reopen(self, manifest: dict[str, Any]) -> dict[str, Any]:
        """Turn a complete run with failed chunks back into an interrupted one.

        The chunks that completed are written back from the final tables, ``run.json``
        follows, and only then does the manifest go: at every moment the directory is
        either a complete run or a resumable one. The failed chunks are then missing and
        get computed again.
        """
        size = int(manifest["config"]["parallel"]["chunk_size"])
        tables = {name: pq.read_table(self.path / f"{name}.parquet") for name in TABLES}
        samples = tables["samples"].to_pandas()
        chunk_of = samples["sample_id"] // size
        failed = set(chunk_of[samples["status"] == "worker_failed"])
        self.chunks.mkdir(parents=True, exist_ok=True)
        records: dict[int, dict[str, Any]] = {}
        for name, table in tables.items():
            ids = table.column("sample_id").to_numpy() // size
            for number in sorted(set(chunk_of) - failed):
                part = table.filter(pa.array(ids == number)).replace_schema_metadata(None)
                file = self.chunks / f"{name}-{number:06d}.parquet"
                records.setdefault(number, {})[name] = _write_table(file, part)
        for number, record in records.items():
            # (cut from the final tables: already in their order)
            doc = (json.dumps({"chunk": number, "tables": record, "sorted": True}) + "\n").encode()
            atomic_write_bytes(self.chunks / f"chunk-{number:06d}.json", doc)
        old = {k: v for k, v in manifest.items() if k not in ("complete", "rows")}
        atomic_write_bytes(self.path / RUN_START, (json.dumps(old, indent=2) + "\n").encode())
        (self.path / MANIFEST).unlink()
        return old

    def done_chunks(self) -> set[int]:
        """Chunk numbers whose every table is on disk and verifies against its record.

        A chunk that does not (truncated by a failing disk or a partial copy, altered,
        or cut short before its record) is removed and listed in ``damaged`` with the
        reason: it is computed again, and a damaged file is never read into the results.
        """
        self.damaged = []
        seen = {int(f.stem.rsplit("-", 1)[1]) for f in self.chunks.glob("*-*.parquet")}
        seen |= {int(f.stem.rsplit("-", 1)[1]) for f in self.chunks.glob("chunk-*.json")}
        done = set()
        for number in sorted(seen):
            why = chunk_damage(self.chunks, number)
            if why is None:
                done.add(number)
                continue
            self.damaged.append((number, why))
            for f in self.chunks.glob(f"*-{number:06d}.*"):
                f.unlink()
        return done

    def write_chunk(self, number: int, frames: Mapping[str, pd.DataFrame | pa.Table]) -> None:
        """The chunk's tables, then its record (rows, bytes, SHA-256 of each): a chunk
        without a verifying record does not count as done."""
        try:
            self._write_chunk(number, frames)
        except OSError as err:
            raise WriteError(
                f"{self.path}: cannot write chunk {number}: {err.strerror or err}; the "
                "finished chunks are kept"
            ) from None

    def _write_chunk(self, number: int, frames: Mapping[str, pd.DataFrame | pa.Table]) -> None:
        if os.environ.get(WRITE_FAULT_ENV) == str(number):  # the disk-full test's hook
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        record: dict[str, Any] = {}
        for name in TABLES:
            frame = frames[name]
            table = frame if isinstance(frame, pa.Table) else to_table(name, frame, None)
            file = self.chunks / f"{name}-{number:06d}.parquet"
            record[name] = _write_table(file, _in_final_order(name, table), CHUNK_COMPRESSION)
        doc = (json.dumps({"chunk": number, "tables": record, "sorted": True}) + "\n").encode()
        atomic_write_bytes(self.chunks / f"chunk-{number:06d}.json", doc)

    def _assemble(self, name: str, meta: dict[str, Any]) -> int:
        """Stream one table's chunks into its final file, one chunk in memory at a time.

        Chunks hold consecutive sample ranges and ``sample_id`` leads every sort key, so
        sorting each chunk and writing them in chunk order is the global sort. Returns
        the number of rows.
        """
        schema = SCHEMAS[name].with_metadata({META_KEY: json.dumps(meta).encode()})
        files = sorted(self.chunks.glob(f"{name}-*.parquet"))  # zero-padded: chunk order
        target = self.path / f"{name}.parquet"
        tmp = target.with_name(f".{target.name}.tmp")
        rows = 0
        with pq.ParquetWriter(
            tmp, schema, compression="zstd", use_dictionary=USE_DICTIONARY
        ) as writer:
            group: list[pa.Table] = []
            grouped = 0
            for f in files:
                # ParquetFile.read: half of read_table's cost on a small file (no dataset
                # layer). Chunks written sorted say so in their record; older ones (a
                # resumed run) are sorted here.
                table = pq.ParquetFile(f).read()
                if not self._sorted_chunk(f):
                    table = _in_final_order(name, table)
                group.append(table.cast(schema))
                rows += table.num_rows
                grouped += table.nbytes
                if grouped >= ROW_GROUP_BYTES:
                    writer.write_table(pa.concat_tables(group))
                    group, grouped = [], 0
            if group or not files:
                writer.write_table(pa.concat_tables(group) if group else schema.empty_table())
        os.replace(tmp, target)
        self.checksums[name] = file_digest(target)[1]
        return rows

    def _sorted_chunk(self, file: Path) -> bool:
        """Was this chunk file written in the final row order (its record says so)?"""
        number = file.stem.rsplit("-", 1)[1]
        try:
            record = json.loads((self.chunks / f"chunk-{number}.json").read_text("utf-8"))
        except (OSError, ValueError):
            return False
        return isinstance(record, dict) and record.get("sorted") is True

    def finalize(self, meta: dict[str, Any]) -> dict[str, Any]:
        """Assemble the tables from the chunks, write the manifest last, drop the chunks."""
        try:
            return self._finalize(meta)
        except OSError as err:
            raise WriteError(
                f"{self.path}: cannot write the final tables: {err.strerror or err}; every "
                "chunk is kept"
            ) from None

    def _finalize(self, meta: dict[str, Any]) -> dict[str, Any]:
        # One table after another: Arrow reads, compresses and writes on its own threads
        # either way, and a thread per table cost a heap per thread (20,000 samples: 18 MB
        # more at the peak, and no faster; docs/performance-log.md, "memory pool").
        counts = {name: self._assemble(name, meta) for name in TABLES}
        manifest = {**meta, "complete": True, "rows": counts,
                    "sha256": {name: self.checksums[name] for name in TABLES}}  # fmt: skip
        atomic_write_bytes(self.path / MANIFEST, (json.dumps(manifest, indent=2) + "\n").encode())
        shutil.rmtree(self.chunks)
        (self.path / RUN_START).unlink(missing_ok=True)
        self.release()
        return manifest


def _json_object(file: Path, error: type[UserError], what: str) -> dict[str, Any]:
    """A JSON object read from ``file``, or ``error`` saying ``file: what: why``."""
    try:
        data = json.loads(file.read_text(encoding="utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError) as err:
        raise error(f"{file}: {what}: {err}") from None
    if not isinstance(data, dict):
        raise error(f"{file}: {what}: not a JSON object")
    return data


def _resumable_meta(path: Path) -> dict[str, Any]:
    """The recorded metadata of a run that ``--resume`` can finish, or why it cannot.

    That is an interrupted run (``run.json``, no manifest) or a complete run with chunks
    lost with their workers (``worker_failed`` samples), whose chunks are retried.
    """
    if (path / MANIFEST).is_file():
        manifest = read_manifest(path)
        status = pq.read_table(path / "samples.parquet", columns=["status"]).column("status")
        if "worker_failed" not in set(status.to_pylist()):
            raise UserError(f"{path}: the run is already complete; nothing to resume")
        return manifest
    start = path / RUN_START
    if not path.is_dir():
        raise UserError(f"{path}: no such run directory")
    if not start.is_file():
        raise UserError(f"{path}: no {RUN_START}: not an interrupted run of this tool")
    old = _json_object(start, UserError, "corrupt")
    if old.get("schema_version") != SCHEMA_VERSION:
        raise UserError(
            f"{start}: schema_version {old.get('schema_version')!r} is not {SCHEMA_VERSION}"
        )
    return old


def recorded_config(path: Path) -> tuple[Any, Path]:
    """The resolved config a resumable run recorded, and the file it came from."""
    meta = _resumable_meta(path)  # or says why the directory cannot be resumed
    return meta.get("config"), path / (MANIFEST if (path / MANIFEST).is_file() else RUN_START)


def results_config(config: Any) -> Any:
    """The config less what cannot change a number (how many workers, which backend)."""
    if not isinstance(config, dict) or not isinstance(config.get("parallel"), dict):
        return config
    kept = {
        k: v for k, v in config["parallel"].items() if k not in ("jobs", "backend", "scheduler")
    }
    return {**config, "parallel": kept}


def _first_difference(a: Any, b: Any, where: str) -> str | None:
    if isinstance(a, dict) and isinstance(b, dict):
        for key in sorted(set(a) | set(b)):
            d = _first_difference(a.get(key), b.get(key), f"{where}.{key}")
            if d is not None:
                return d
        return None
    return None if a == b else where


def cpu_model() -> str:
    """The processor's name (timings are this machine's, not comparable across machines)."""
    try:
        for line in Path("/proc/cpuinfo").read_text(errors="replace").splitlines():
            key, _, value = line.partition(":")
            if key.strip() in ("model name", "Hardware", "Processor") and value.strip():
                return value.strip()
    except OSError:
        pass
    return platform.processor() or platform.machine() or "unknown"


def installed_packages() -> dict[str, str]:
    """Every package of the environment with its version: what a re-run must install."""
    out: dict[str, str] = {}
    for dist in importlib_metadata.distributions():
        name = dist.metadata["Name"]
        if name:
            out[str(name).lower()] = dist.version
    return dict(sorted(out.items()))


def new_meta(config: dict[str, Any], command: list[str]) -> dict[str, Any]:
    """Metadata recorded with every run: enough to re-run it exactly."""
    return {
        "schema_version": SCHEMA_VERSION,
        "tool": "satmpc-bench",
        "config": config,
        "versions": versions(),
        "git_commit": git_commit(),
        "command": command,
        "host": {"platform": platform.platform(), "cpus": os.cpu_count(), "cpu": cpu_model()},
        "packages": installed_packages(),
        "started_at": datetime.now(UTC).isoformat(timespec="seconds"),
    }


def _list_as_arrow(t: pa.DataType) -> pd.ArrowDtype | None:
    return pd.ArrowDtype(t) if pa.types.is_list(t) else None


def _read_table(
    path: Path,
    name: str,
    version: int | None = SCHEMA_VERSION,
    columns: Sequence[str] | None = None,
) -> pd.DataFrame:
    """One table as a DataFrame; only ``columns`` (those the file has) where given and
    the run is of schema version 3 or later (an older one is upgraded whole)."""
    file = path / f"{name}.parquet"
    if not file.is_file():
        raise ResultsError(f"{file}: missing (the run directory is incomplete)")
    modern = version is None or version >= 3  # older: upgraded whole, lists as NumPy
    if not modern:
        columns = None
    try:
        if columns is not None:
            present = set(pq.read_schema(file).names)
            table = pq.read_table(file, columns=[c for c in columns if c in present])
        else:
            table = pq.read_table(file)
        # List columns stay Arrow arrays (pd.ArrowDtype; an element reads as a list):
        # as NumPy objects, one array per row and column, they were three quarters of a
        # report's memory (200,000 samples: 585 MB read, 327 MB so). A null cell reads
        # as pd.NA (``reporting.report.has_class`` knows it). The steps keep NumPy
        # cells: the plots read one sample's, element by element.
        arrow = modern and name != "steps"
        df: pd.DataFrame = table.to_pandas(types_mapper=_list_as_arrow if arrow else None)
        del table
    except (pa.ArrowInvalid, OSError) as err:
        msg = str(err).splitlines()[0] if str(err) else type(err).__name__
        raise ResultsError(f"{file}: not a readable Parquet file: {msg}") from None
    if not modern:
        df = upgraded(name, df)
    for col in columns or SCHEMAS[name].names:  # columns an older version did not have
        if col not in df:
            df[col] = np.nan
    return df


def read_manifest(path: Path) -> dict[str, Any]:
    """The manifest of a complete run, or a ResultsError saying what is wrong."""
    if not path.exists():
        raise ResultsError(f"{path}: no such run directory")
    if not path.is_dir():
        raise ResultsError(f"{path}: not a directory")
    file = path / MANIFEST
    if not file.is_file() and (path / RUN_START).is_file():
        # An interrupted run (its start marker and finished chunks are there): say how to
        # finish it, as the run itself said when it stopped.
        raise ResultsError(
            f"{path}: the run did not finish (interrupted); its finished chunks are kept: "
            f"finish it with: satmpc-bench run --out {shlex.quote(str(path))} --resume"
        )
    if not file.is_file():
        raise ResultsError(f"{path}: no {MANIFEST}: not a run directory, or the run did not finish")
    manifest = _json_object(file, ResultsError, "corrupt manifest")
    version = manifest.get("schema_version")
    if version not in READABLE_VERSIONS:
        readable = ", ".join(map(str, READABLE_VERSIONS))
        raise ResultsError(
            f"{file}: schema_version {version!r} is not supported (this tool reads {readable})"
        )
    if manifest.get("complete") is not True:
        raise ResultsError(f"{file}: the run is not complete")
    return manifest


def verify_tables(
    path: Path, manifest: Mapping[str, Any], names: Sequence[str] | None = None
) -> None:
    """Each final table (of ``names``; default all) against the checksum its manifest
    recorded (runs written since the checksums were recorded; older ones have none)."""
    sums = manifest.get("sha256")
    if not isinstance(sums, dict):
        return
    for name, want in sums.items():
        if names is not None and name not in names:
            continue
        file = path / f"{name}.parquet"
        if not file.is_file():
            raise ResultsError(f"{file}: missing (the run directory is incomplete)")
        if file_digest(file)[1] != want:
            raise ResultsError(
                f"{file}: damaged (its checksum differs from the manifest's): restore it, "
                "or compute the run again"
            )


def read_run(path: Path, columns: Mapping[str, Sequence[str]] | None = None) -> Run:
    """Read a complete run directory (samples and trajectories; steps on demand).

    ``columns``: per table, only these (a report needs a few of each: at 200,000 samples
    the others were a third of its memory); the Run then holds just them."""
    manifest = read_manifest(path)
    verify_tables(path, manifest, ("samples", "trajectories"))
    version = manifest.get("schema_version")
    want = columns or {}
    samples, trajectories = (
        _read_table(path, name, version, want.get(name)) for name in ("samples", "trajectories")
    )
    return Run(path, manifest, samples, trajectories)


def newest_run(results_dir: Path) -> Path:
    """The most recently finished run below ``results_dir``."""
    runs = [m.parent for m in results_dir.glob(f"**/{MANIFEST}")]
    if not runs:
        raise ResultsError(f"{results_dir}: no finished run found (give RUN_DIR)")
    return max(runs, key=lambda p: (p / MANIFEST).stat().st_mtime)
