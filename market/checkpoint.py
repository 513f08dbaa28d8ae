"""Checkpoints and streamed runs: a run longer than memory that a kill does not lose.

:class:`Run` drives a :class:`~market.FarmerModel` whose series streams to a store
(:mod:`market.store`) in a run folder, and saves a checkpoint there every ``checkpoint_every``
steps and/or ``checkpoint_seconds`` seconds, on SIGINT, and at the end. :meth:`Run.open` (or
``FarmerModel.resume(folder)``) continues from the last checkpoint: the resumed run's series,
traders and generator are equal, to the bit, to those of a run that was never interrupted.

What a checkpoint holds
-----------------------
The whole state of the market, collected from the objects that own it
(:meth:`market.FarmerModel.state`): every row of the trader book (parameters, ledger,
activity, liveness, kind, Mesa id, P&L at the last capital sweep) with each strategy's
declaration (a linear strategy by its coefficients and kind, so that one defined in a notebook
is rebuilt; any other class by import), memberships, joins and leaves in any number, the
capital rule and its ledger (the market maker's cash, the ruined count, the recorder of
capital by kind), the recorded active sets (``record_active``), the market maker, the
generator's ``bit_generator.state``, Mesa's ``random.Random`` state and id counter; plus the
last ``history`` rows of the series (the trend followers' lookback) and the store's position
(rows, part files with their sizes; bytes and CRC-32 for CSV). Also the run's options, its
digest (:func:`run_digest`, which every Parquet part carries too) and a digest of the source
code that simulates (:func:`source_digest`).

A market that a checkpoint cannot rebuild (a trader class with a Python ``order_rule`` that
declares no ``state_fields``; see ``agents.Trader.state_fields``) is refused by
:meth:`Run.create` before anything is written, naming the class.

File format (``checkpoint.ckpt``, format version :data:`FORMAT_VERSION`)
------------------------------------------------------------------------
``b"FARMCKPT"``, the format version (uint32 LE), the header length (uint64 LE), the header
(UTF-8 JSON), the payload length (uint64 LE), the payload (a numpy ``.npz`` of the arrays) and
the SHA-256 of all the bytes before it. Written through :func:`market.io.atomic_write` with
``fsync`` before the rename, after the store has been synced: a kill at any moment leaves the
previous checkpoint, or the new one, complete and matching the store. Reading checks, in this
order, the magic, the format version (version 1 files, written before the whole state was
saved, are refused with a message saying so), the lengths (truncation), the checksum (any
altered byte); on resume, that the source code is the one that wrote it (refused otherwise,
unless ``accept_code_change=True``), and that the store holds exactly the rows of the
checkpoint, of the same run; each failure is a ``ValueError`` naming the file and what is
wrong.

Interrupting
------------
During :meth:`Run.advance`, SIGINT (Ctrl-C) only sets a flag (in the main thread); the run
stops at the end of the current segment (a fraction of a second), syncs the store, writes a
checkpoint and raises :class:`RunInterrupted` (a ``KeyboardInterrupt``) whose message says
how to resume. A SIGKILL loses the steps since the last checkpoint, which are recomputed, the
same, on resume.
"""

from __future__ import annotations

import hashlib
import io
import json
import os
import shutil
import signal
import struct
import sys
import threading
import time
from importlib import metadata
from pathlib import Path

import numpy as np

from .io import atomic_write
from .store import (
    DEFAULT_CHUNK_STEPS,
    FORMATS,
    STORED_COLUMNS,
    StreamingCollector,
    open_store,
    restore_store,
    series_frame,
    streaming_history,
)

__all__ = ["Run", "RunInterrupted", "read_checkpoint", "CHECKPOINT_NAME", "FORMAT_VERSION",
           "package_version", "run_digest", "source_digest", "RUN_FILES"]

#: The checkpoint file in a run folder.
CHECKPOINT_NAME = "checkpoint.ckpt"

#: Version of the checkpoint layout; a file of another version is refused.
FORMAT_VERSION = 2

#: What makes a folder hold a run: a new run refuses to start over one (unless told to).
RUN_FILES = (CHECKPOINT_NAME, "series.parquet", ".series.parquet.partial", "series.csv",
             ".series.csv.partial")

_MAGIC = b"FARMCKPT"
_PREFIX = struct.Struct("<8sIQ")
_LENGTH = struct.Struct("<Q")
_DIGEST_BYTES = 32

#: A segment of a run (between two looks at the SIGINT flag) lasts about this long.
SEGMENT_SECONDS = 0.25


class RunInterrupted(KeyboardInterrupt):
    """SIGINT stopped a run; a checkpoint was written first (``str()`` says how to resume).

    Attributes
    ----------
    step : int
        The steps done (and saved).
    checkpoint : pathlib.Path
    """

    def __init__(self, message: str, step: int, checkpoint: Path):
        super().__init__(message)
        self.step, self.checkpoint = step, checkpoint

    def __str__(self):
        return str(self.args[0])


def package_version() -> str:
    """This package's version (``farmer-abm``), or ``"unknown"`` when it is not installed."""
    try:
        return metadata.version("farmer-abm")
    except metadata.PackageNotFoundError:
        return "unknown"


# ---------------------------------------------------------------------- digests
#: Keys of the model's state that do not change its series, left out of the run digest.
_NOT_IN_DIGEST = ("seed", "random", "next_id", "record_active")


def _canonical(meta: dict, arrays: dict, skip=()) -> bytes:
    h = hashlib.sha256()
    h.update(json.dumps({k: v for k, v in meta.items() if k not in skip}, sort_keys=True,
                        default=_json_default).encode())
    for name in sorted(arrays):
        arr = np.ascontiguousarray(arrays[name])
        h.update(f"{name}:{arr.dtype.str}:{arr.shape}".encode())
        h.update(arr.tobytes())
    return h.digest()


def run_digest(model) -> str:
    """SHA-256 (hex, 16 bytes) of the market's state that its series depends on.

    Covers everything in :meth:`market.FarmerModel.state` that changes what the market does
    next: its parameters, every trader's row (capital, lag, strategy, holdings, cash, ...),
    activity and membership, each strategy's declaration, the capital rule and its ledger, the
    market maker, the step and the generator's state. Left out: the recorded seed, Mesa's
    ``random.Random`` and id counter, ``record_active`` and the book's change counters, which
    do not. Two markets in the same such state share a digest; a change of any of them
    changes it (``tests/market/test_checkpoint.py``).
    """
    meta, arrays = model.state()
    meta = dict(meta)
    meta["book"] = {k: v for k, v in meta["book"].items()
                    if k not in ("version", "param_version")}
    meta["market_maker"] = {k: v for k, v in meta["market_maker"].items() if k != "unique_id"}
    arrays = {k: v for k, v in arrays.items()
              if not k.startswith("active.") and k != "book.uid"}
    return _canonical(meta, arrays, skip=_NOT_IN_DIGEST).hex()[:32]


def _package_sources() -> list[Path]:
    root = Path(__file__).resolve().parent.parent
    return sorted(p for folder in ("agents", "market") for p in (root / folder).glob("*.py"))


def source_digest(model=None) -> str:
    """SHA-256 (hex, 16 bytes) of the source code that simulates the market.

    The Python files of ``agents/`` and ``market/`` (by name and content), and for a
    ``model``, the source of each of its strategy classes defined outside the package (or,
    where Python cannot show it, the class's declaration). A checkpoint records it; resuming
    after a change of any of that code is refused unless accepted knowingly, since the resumed
    run would no longer equal an uninterrupted one.
    """
    import inspect

    h = hashlib.sha256()
    for path in _package_sources():
        h.update(f"{path.parent.name}/{path.name}".encode())
        h.update(path.read_bytes())
    if model is not None:
        for cls in model.trader_book.strategies:
            if cls.__module__.split(".")[0] in ("agents", "market"):
                continue
            try:
                text = inspect.getsource(cls)
            except (OSError, TypeError):
                text = json.dumps(cls.declaration(), sort_keys=True)
            h.update(text.encode())
    return h.hexdigest()[:32]


# ---------------------------------------------------------------------- the file
def _encode(header: dict, arrays: dict) -> bytes:
    head = json.dumps(header, sort_keys=True, default=_json_default).encode()
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    payload = buf.getvalue()
    body = (_PREFIX.pack(_MAGIC, FORMAT_VERSION, len(head)) + head
            + _LENGTH.pack(len(payload)) + payload)
    return body + hashlib.sha256(body).digest()


def _json_default(value):
    if isinstance(value, np.integer):
        return int(value)
    if isinstance(value, np.floating):
        return float(value)
    raise TypeError(f"not JSON: {value!r}")


def read_checkpoint(path) -> tuple[dict, dict]:
    """Read and check a checkpoint file; return ``(header, arrays)``.

    Raises
    ------
    ValueError
        Naming the file: missing, not a checkpoint, another format version, truncated,
        corrupted (checksum). (A checkpoint written by other code is refused on resume,
        by :meth:`Run.open`.)
    """
    path = Path(path)
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        raise ValueError(f"{path}: no checkpoint here (was the run started with --out "
                         f"into this folder?)") from None
    if len(data) < _PREFIX.size or data[:8] != _MAGIC:
        raise ValueError(f"{path}: not a farmer-abm checkpoint (bad magic bytes)")
    _, version, head_len = _PREFIX.unpack_from(data)
    if version != FORMAT_VERSION:
        old = (" (version 1 checkpoints did not save the whole market: resume them with the "
               "release that wrote them)" if version == 1 else "")
        raise ValueError(f"{path}: checkpoint format version {version}, this package reads "
                         f"version {FORMAT_VERSION}{old}")
    pos = _PREFIX.size + head_len
    if len(data) < pos + _LENGTH.size:
        raise ValueError(f"{path}: truncated checkpoint ({len(data)} bytes, the header alone "
                         f"needs {pos + _LENGTH.size})")
    (payload_len,) = _LENGTH.unpack_from(data, pos)
    end = pos + _LENGTH.size + payload_len
    if len(data) != end + _DIGEST_BYTES:
        raise ValueError(f"{path}: truncated or padded checkpoint ({len(data)} bytes, "
                         f"expected {end + _DIGEST_BYTES})")
    if hashlib.sha256(data[:end]).digest() != data[end:]:
        raise ValueError(f"{path}: checksum mismatch: the checkpoint is corrupted or was "
                         f"altered")
    try:
        header = json.loads(data[_PREFIX.size:pos])
        with np.load(io.BytesIO(data[pos + _LENGTH.size:end]), allow_pickle=False) as npz:
            arrays = {name: npz[name] for name in npz.files}
    except (ValueError, OSError) as exc:
        raise ValueError(f"{path}: unreadable checkpoint content ({exc})") from None
    return header, arrays


def _write_checkpoint(path: Path, header: dict, arrays: dict) -> Path:
    blob = _encode(header, arrays)
    # Durable: on disk before it replaces the previous checkpoint.
    with atomic_write(path, "wb", durable=True) as handle:
        handle.write(blob)
    return path


# ---------------------------------------------------------------------- rebuilding a model
def _rebuild(header: dict, arrays: dict, source: Path):
    from .model import FarmerModel

    try:
        return FarmerModel.from_state(header["state"], arrays)
    except ValueError as exc:
        raise ValueError(f"{source}: {exc}") from None


# ---------------------------------------------------------------------- the run
def _check_count(name: str, value, allow_none: bool = True):
    if value is None and allow_none:
        return None
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
        raise ValueError(f"{name}: expected an integer >= 1, got {value!r}")
    return int(value)


class Run:
    """A model streaming its series to a folder, with checkpoints; see the module docstring.

    Build one with :meth:`create` (a fresh model) or :meth:`open` (resume a folder).

    Attributes
    ----------
    model : market.FarmerModel
        Its ``datacollector`` is a :class:`~market.store.StreamingCollector`.
    folder : pathlib.Path
    store : market.store.ParquetStore or market.store.CsvStore
    options : dict
        ``target_steps`` (the steps the run was asked for in all), ``engine``,
        ``chunk_steps``, ``checkpoint_every``, ``checkpoint_seconds``, ``format``,
        ``history``, and ``extra`` (anything JSON the caller wants kept, e.g. the job's
        parameters).
    """

    def __init__(self, model, folder: Path, store, collector, digest: str, options: dict):
        self.model = model
        self.folder = Path(folder)
        self.store = store
        self.collector = collector
        self.digest = digest
        self.options = options
        self._last_checkpoint = time.monotonic()
        #: The digest of the code that simulates (:func:`source_digest`), as checkpointed.
        self.source = ""
        #: True while :meth:`advance` runs the model (its ``run()`` then runs in memory).
        self.advancing = False
        #: The engine the last advance() ran ("agents" or "compiled").
        self.engine_used: str | None = None

    @property
    def checkpoint_path(self) -> Path:
        """The run's checkpoint file in its folder."""
        return self.folder / CHECKPOINT_NAME

    @classmethod
    def create(cls, model, folder, *, format: str = "parquet",
               chunk_steps: int = DEFAULT_CHUNK_STEPS, checkpoint_every: int | None = None,
               checkpoint_seconds: float | None = 60.0, target_steps: int | None = None,
               engine: str = "auto", extra: dict | None = None,
               overwrite: bool = False) -> Run:
        """Attach a streamed store in ``folder`` to a model that has not run yet.

        Everything is checked before anything is written: a refused call leaves no file and
        no folder behind.

        Parameters
        ----------
        model : market.FarmerModel
            A model at step 0 whose market a checkpoint can rebuild
            (:meth:`market.FarmerModel.checkpoint_refusal`): any linear strategies, Python
            strategies that declare their ``state_fields``, any capital rule, joins and
            leaves before the start.
        folder : path
            The run folder: the store and ``checkpoint.ckpt`` go there.
        format : {"parquet", "csv"}
        chunk_steps : int
            Steps written at a time (memory: about 80 bytes a step of this).
        checkpoint_every : int, optional
            Save a checkpoint every this many steps.
        checkpoint_seconds : float, optional
            And/or every this many seconds of wall time (``None``: never on time).
        target_steps : int, optional
            The steps the whole run is meant to have (what ``--resume`` runs up to).
        engine : {"auto", "agents", "compiled"}
        extra : dict, optional
            JSON data kept in every checkpoint (``options["extra"]``).
        overwrite : bool
            Replace a run already in ``folder`` (its checkpoint and series). Without it, a
            folder holding a run (any of :data:`RUN_FILES`) is refused.

        Raises
        ------
        ValueError
            For a bad option, a model past step 0, a market a checkpoint cannot rebuild
            (naming the trader class), one the streamed series cannot serve, or a folder
            that holds a run.
        """
        from .model import ENGINES

        if format not in FORMATS:
            raise ValueError(f"format: expected one of {FORMATS}, got {format!r}")
        if engine not in ENGINES:
            raise ValueError(f"engine: expected one of {ENGINES}, got {engine!r}")
        chunk_steps = _check_count("chunk_steps", chunk_steps, allow_none=False)
        checkpoint_every = _check_count("checkpoint_every", checkpoint_every)
        if checkpoint_seconds is not None and not (
                isinstance(checkpoint_seconds, (int, float)) and checkpoint_seconds > 0):
            raise ValueError(f"checkpoint_seconds: expected a number > 0, got "
                             f"{checkpoint_seconds!r}")
        if model.steps != 0:
            raise ValueError("model: a streamed run starts from a model at step 0")
        reason = model.checkpoint_refusal()
        if reason is not None:
            raise ValueError(f"model: a checkpoint cannot rebuild this market: {reason}")
        folder = Path(folder)
        held = [name for name in RUN_FILES if (folder / name).exists()]
        if held and not overwrite:
            raise ValueError(f"folder: {folder} already holds a run ({', '.join(held)}); "
                             f"resume it, choose another folder, or pass overwrite=True")
        digest = run_digest(model)
        options = {
            "target_steps": target_steps, "engine": engine, "chunk_steps": chunk_steps,
            "checkpoint_every": checkpoint_every, "checkpoint_seconds": checkpoint_seconds,
            "format": format, "history": max(1024, streaming_history(model)),
            "extra": extra or {},
        }
        # Refuses a market the streamed series cannot serve, before anything is written.
        StreamingCollector.check_model(model, options["history"])
        existed = folder.exists()
        try:
            if overwrite:
                for name in held:
                    path = folder / name
                    if path.is_dir():
                        shutil.rmtree(path)
                    else:
                        path.unlink()
            store = open_store(format, folder, digest)
            collector = StreamingCollector(store, chunk_steps, options["history"], model)
            collector.reserve(0)
            model.datacollector = collector
            run = cls(model, folder, store, collector, digest, options)
            run.source = source_digest(model)
            run.checkpoint()  # the folder is resumable from step 0 on
        except BaseException:
            if not existed:
                shutil.rmtree(folder, ignore_errors=True)
            raise
        model.stream = run
        return run

    @classmethod
    def open(cls, folder, *, accept_code_change: bool = False) -> Run:
        """Resume the run saved in ``folder`` (its ``checkpoint.ckpt`` and store).

        Parameters
        ----------
        folder : path
        accept_code_change : bool
            Resume even though the code that simulates (:func:`source_digest`) changed since
            the checkpoint was written: the continuation then need not equal the run that
            was interrupted. Without it such a resume is refused.

        Raises
        ------
        ValueError
            For a missing, corrupted or foreign checkpoint, one written by other code, or a
            store that does not match it (the message names the file).
        """
        folder = Path(folder)
        source = folder / CHECKPOINT_NAME
        header, arrays = read_checkpoint(source)
        digest = header["run_digest"]
        options = header["options"]
        state = header["state"]
        model = _rebuild(header, arrays, source)
        code = source_digest(model)
        if header.get("source_digest") != code and not accept_code_change:
            raise ValueError(
                f"{source}: written by other code (source digest {header.get('source_digest')}"
                f", farmer-abm {header.get('package_version')}; this code is {code}, "
                f"farmer-abm {package_version()}): the resumed run would not equal the "
                f"interrupted one; resume with the code that wrote it, or accept the change "
                f"knowingly (accept_code_change=True, --accept-code-change)")
        store = restore_store(folder, digest, header["store"], source)
        if store.rows != state["steps"]:
            raise ValueError(f"{source}: the store holds {store.rows} rows, the checkpoint "
                             f"is at step {state['steps']}")
        tail = {name: arrays[f"tail_{name}"] for name in STORED_COLUMNS}
        stored = store.tail(len(tail["price"]))
        for name, values in stored.items():
            if not np.array_equal(values, tail[name]):
                raise ValueError(f"{store.path}: its last rows differ from the checkpoint "
                                 f"{source} ({name}); the store is another run's or altered")
        collector = StreamingCollector(store, options["chunk_steps"], options["history"], model)
        collector.load_tail(tail)
        model.datacollector = collector
        run = cls(model, folder, store, collector, digest, options)
        run.source = code
        model.stream = run
        return run

    # -------------------------------------------------------------- checkpoints
    def checkpoint(self) -> Path:
        """Sync the store and save a checkpoint (atomically); return its path."""
        self.collector.flush(wait=True)
        model = self.model
        n = model.steps
        if self.store.rows != n:
            raise AssertionError(f"store holds {self.store.rows} rows at step {n}")
        meta, arrays = model.state()
        header = {
            "format_version": FORMAT_VERSION,
            "package_version": package_version(),
            "source_digest": self.source,
            "run_digest": self.digest,
            "written": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
            "state": meta,
            "store": self.store.position(),
            "options": self.options,
        }
        k = min(n, self.options["history"])
        for name in STORED_COLUMNS:
            arrays[f"tail_{name}"] = np.ascontiguousarray(
                self.collector.array(name)[n - k : n])
        path = _write_checkpoint(self.checkpoint_path, header, arrays)
        self._last_checkpoint = time.monotonic()
        return path

    def _due(self) -> bool:
        every = self.options["checkpoint_seconds"]
        return every is not None and time.monotonic() - self._last_checkpoint >= every

    # -------------------------------------------------------------- running
    def advance(self, steps: int, progress: bool | None = None,
                engine: str | None = None) -> None:
        """Run ``steps`` more steps, streaming and checkpointing as the options say.

        Raises
        ------
        RunInterrupted
            On SIGINT, after a checkpoint.
        MarketDivergence
            If the market explodes (after a checkpoint of the steps up to it).
        ValueError
            For a bad ``steps``, or a finished run (:meth:`finish`) not reopened
            (:meth:`reopen`) first: its series already have their final name.
        """
        from .model import MarketDivergence, progress_bar

        if isinstance(steps, bool) or not isinstance(steps, (int, np.integer)) or steps < 0:
            raise ValueError(f"steps: expected an integer >= 0, got {steps!r}")
        if self.store.finished and steps > 0:
            raise ValueError(
                f"steps: the run in {self.folder} is finished (its series are in "
                f"{self.store.final_path}); call reopen() before extending it"
            )
        model = self.model
        engine = model.resolve_engine(steps, self.options["engine"] if engine is None
                                      else engine)
        self.engine_used = engine
        self.collector.reserve(steps)
        end = model.steps + steps
        every = self.options["checkpoint_every"]
        flag: list[int] = []
        previous = None
        if threading.current_thread() is threading.main_thread():
            previous = signal.signal(signal.SIGINT, lambda signum, frame: flag.append(signum))
        if progress is None:  # as FarmerModel.run: a bar for long runs on a terminal
            progress = steps >= 10**6 and sys.stderr.isatty()
        bar = progress_bar(steps, bool(progress), desc=f"FarmerModel [{engine}]")
        segment = 1000 if engine == "compiled" else 20
        try:
            while model.steps < end and not flag:
                todo = min(segment, end - model.steps)
                if every:
                    todo = min(todo, every - model.steps % every)
                t0 = time.perf_counter()
                before = model.steps
                self.advancing = True
                try:
                    model.run(todo, progress=False, engine=engine)
                except MarketDivergence:
                    self.checkpoint()
                    raise
                finally:
                    self.advancing = False
                elapsed = time.perf_counter() - t0
                if bar is not None:
                    bar.update(model.steps - before)
                if (every and model.steps % every == 0) or self._due():
                    self.checkpoint()
                if elapsed > 0:
                    segment = max(1, min(4 * todo, int(todo * SEGMENT_SECONDS / elapsed)))
        finally:
            if previous is not None:
                signal.signal(signal.SIGINT, previous)
            if bar is not None:
                bar.close()
        if flag:
            path = self.checkpoint()
            raise RunInterrupted(
                f"interrupted at step {model.steps:,}; checkpoint saved in {path}", model.steps,
                path)

    def finish(self) -> Path:
        """Write the last rows, give the store its final name and save a final checkpoint."""
        self.collector.flush(wait=True)
        path = self.store.finish()
        self.checkpoint()
        self.collector.close()
        return path

    def reopen(self) -> None:
        """Make a finished run extendable (its store is renamed back to the partial name)."""
        self.store.reopen()

    def results(self):
        """The series so far as a lazy :class:`~market.store.SeriesFrame`."""
        self.collector.flush(wait=True)
        return series_frame(self.store)

    def close(self) -> None:
        """Stop the writer thread (the run stays resumable from its last checkpoint).

        Until a run is finished or closed, its writer thread refers to the model, which stays
        in memory; ``with Run.create(...) as run:`` closes it however the block ends.
        """
        self.collector.close()

    def __enter__(self) -> Run:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
