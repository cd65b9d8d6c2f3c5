"""The one place bag files are opened: every file a read touches, checked, by descriptor.

rosbags opens the paths it is given (and, for a rosbag2 folder, the paths its
``metadata.yaml`` names). Handing it the caller's path would let a request escape the
allowed folders or hang the service:

- a data file inside an allowed folder may be a symlink to anywhere; only resolving the
  top path would not see it;
- SQLite opens ``file:`` URIs and percent-decodes them, so ``%2E%2E%2F`` in a ``.db3``
  name becomes ``../``;
- a symlink swapped in between a check and an open is followed;
- a FIFO or a device named ``x.mcap`` blocks or never ends.

So :func:`staged_bag` resolves every file (``metadata.yaml`` and every data file it lists),
refuses those outside ``allowed`` and those that are not regular files, opens each with
``O_NOFOLLOW | O_NONBLOCK``, checks the descriptor (``fstat``: a regular file; and, where
``/proc`` shows it, the path it really opened) and gives rosbags a private folder of
safely named entries that lead to those descriptors: a symlink to ``/proc/self/fd/N``
for MCAP (the kernel reopens the same file, not a path) and a copy read from the
descriptor for SQLite (whose own path handling would resolve the link back to a name).
The folder's ``metadata.yaml`` is rewritten from the bounded parse of the original.

MCAP chunks are decompressed by rosbags through its table
``rosbags.rosbag2.storage_mcap.DECOMPRESSORS``; :func:`bound_decompression` replaces its
zstd and lz4 entries by decompressors that stop at the chunk's declared size and refuse
chunks larger than :data:`MAX_CHUNK_BYTES` or :data:`MAX_CHUNK_RATIO` times their
compressed size (a decompression bomb).
"""

from __future__ import annotations

import os
import shutil
import stat
import tempfile
from collections.abc import Iterator, Sequence
from contextlib import ExitStack, contextmanager
from pathlib import Path, PurePath
from typing import Any

from ..bounded import FILE_LIMITS, Limits, ParseError, brief, clip, load_yaml
from .model import BagError

BAG_SUFFIXES = (".mcap", ".db3")
MAX_METADATA_BYTES = 1 << 20
#: Largest uncompressed MCAP chunk (bytes) and largest uncompressed/compressed ratio: writers
#: use chunks of about 1 MB, and recorded messages compress far less than 200 times; rosbags
#: walks a chunk's records one by one in Python, so the size also bounds the time of one chunk.
MAX_CHUNK_BYTES = 32 << 20
MAX_CHUNK_RATIO = 200
_METADATA_LIMITS = Limits(max_chars=MAX_METADATA_BYTES, max_depth=16, max_nodes=200_000,
                          max_int_digits=FILE_LIMITS.max_int_digits)
_PROC_FD = Path("/proc/self/fd")


class BagAccessError(BagError):
    """A bag file is outside the allowed folders, not a regular file, or changed while opened."""


class DecompressionLimitError(BagError):
    """An MCAP chunk would decompress beyond its declared size or the limits of this module."""


def _inside(path: Path, roots: Sequence[Path] | None) -> bool:
    return roots is None or any(path == root or path.is_relative_to(root) for root in roots)


def _outside_message(shown: Path, resolved: Path, roots: Sequence[Path]) -> str:
    return (f"{clip(str(shown))} (resolved {clip(str(resolved))}) is outside the allowed directories "
            f"{[str(root) for root in roots]}; add its folder to allowed_bag_dirs")


def _kind(mode: int) -> str:
    for test, name in ((stat.S_ISFIFO, "a FIFO"), (stat.S_ISCHR, "a character device"),
                       (stat.S_ISBLK, "a block device"), (stat.S_ISSOCK, "a socket"), (stat.S_ISDIR, "a folder")):
        if test(mode):
            return name
    return "not a regular file"


def open_verified(path: Path, roots: Sequence[Path] | None) -> int:
    """A read-only descriptor of the regular file at ``path``, resolved inside ``roots``.

    Raises:
        BagAccessError: outside ``roots``, not a regular file, replaced while opening, or
            unreadable.
    """
    try:
        resolved = path.resolve(strict=True)
    except FileNotFoundError:
        raise BagAccessError(f"{clip(str(path))}: no such file or folder") from None
    except (OSError, RuntimeError, ValueError) as exc:
        raise BagAccessError(f"{clip(str(path))}: cannot be resolved ({type(exc).__name__}: {exc})") from exc
    if not _inside(resolved, roots):
        raise BagAccessError(_outside_message(path, resolved, roots or ()))
    flags = os.O_RDONLY | getattr(os, "O_NOFOLLOW", 0) | getattr(os, "O_NONBLOCK", 0) | getattr(os, "O_CLOEXEC", 0)
    try:
        descriptor = os.open(resolved, flags)
    except OSError as exc:
        raise BagAccessError(f"{clip(str(path))}: cannot be opened ({exc.strerror}); "
                             "it may have been replaced by a symlink") from exc
    try:
        mode = os.fstat(descriptor).st_mode
        if not stat.S_ISREG(mode):
            raise BagAccessError(f"{clip(str(path))}: {_kind(mode)}, not a regular file; a bag's files must be regular files")
        opened = _opened_path(descriptor)
        if opened is not None and opened != resolved:
            if not _inside(opened, roots):
                raise BagAccessError(_outside_message(path, opened, roots or ()) + " (it changed while it was opened)")
            raise BagAccessError(f"{clip(str(path))}: changed while it was opened (now {clip(str(opened))})")
    except BaseException:
        os.close(descriptor)
        raise
    return descriptor


def _opened_path(descriptor: int) -> Path | None:
    """The path the kernel opened for ``descriptor`` (None where ``/proc`` does not say)."""
    try:
        return Path(os.readlink(_PROC_FD / str(descriptor)))
    except OSError:
        return None


def read_descriptor(descriptor: int, limit: int, what: str) -> bytes:
    """The whole file behind ``descriptor``, refused past ``limit`` bytes."""
    data = bytearray()
    os.lseek(descriptor, 0, os.SEEK_SET)
    while len(data) <= limit:
        block = os.read(descriptor, min(1 << 20, limit + 1 - len(data)))
        if not block:
            return bytes(data)
        data += block
    raise BagAccessError(f"{what}: larger than {limit} bytes")


def _entry(descriptor: int, target: Path) -> None:
    """Make ``target`` lead to the open file: a /proc link for MCAP, else a copy."""
    if target.suffix == ".mcap" and _PROC_FD.is_dir():
        os.symlink(_PROC_FD / str(descriptor), target)
        return
    os.lseek(descriptor, 0, os.SEEK_SET)
    with os.fdopen(os.dup(descriptor), "rb") as source, open(target, "xb") as copy:
        shutil.copyfileobj(source, copy, 1 << 20)


def _suffix(path: Path | PurePath) -> str:
    return path.suffix if path.suffix in BAG_SUFFIXES else ""


@contextmanager
def staged_bag(path: str | Path, allowed: Sequence[Path] | None = None) -> Iterator[Path]:
    """A path for rosbags that leads only to verified descriptors of the bag at ``path``.

    ``path`` is a rosbag2 folder or a bare ``.mcap`` / ``.db3`` file; ``allowed`` the
    resolved folders every file must lie in (None: anywhere). The staging folder is
    removed on exit.

    Raises:
        BagError: (:class:`BagAccessError`) a file is missing, outside ``allowed``, not a
            regular file or changed while opened; (plain) the folder is not a bag.
    """
    path = Path(path)
    bound_decompression()
    try:
        is_folder = path.is_dir()
        present = is_folder or path.exists() or path.is_symlink()
    except OSError as exc:
        raise BagAccessError(f"{clip(str(path))}: cannot be read ({exc.strerror or exc})") from exc
    if not present:
        raise BagAccessError(f"{clip(str(path))}: no such file or folder")
    with ExitStack() as stack:
        stage = Path(tempfile.mkdtemp(prefix="mpr-bag-"))
        stack.callback(shutil.rmtree, stage, True)
        if not is_folder:
            if path.suffix not in BAG_SUFFIXES:
                raise BagError(f"{clip(str(path))}: not a bag (expected a rosbag2 folder, a .mcap or a .db3 file)")
            descriptor = open_verified(path, allowed)
            stack.callback(os.close, descriptor)
            target = stage / f"bag{path.suffix}"
            _entry(descriptor, target)
            yield target
            return
        try:
            folder = path.resolve(strict=True)
        except (OSError, RuntimeError) as exc:
            raise BagAccessError(f"{clip(str(path))}: cannot be resolved ({exc})") from exc
        if not _inside(folder, allowed):
            raise BagAccessError(_outside_message(path, folder, allowed or ()))
        if not (folder / "metadata.yaml").exists() and not (folder / "metadata.yaml").is_symlink():
            raise BagError(f"{clip(str(path))}: not a bag (a rosbag2 folder has a metadata.yaml)")
        descriptor = open_verified(folder / "metadata.yaml", allowed)
        stack.callback(os.close, descriptor)
        document = _metadata(read_descriptor(descriptor, MAX_METADATA_BYTES, f"{folder}/metadata.yaml"), folder)
        information = document["rosbag2_bagfile_information"]
        names: dict[str, str] = {}
        for index, listed in enumerate(information["relative_file_paths"]):
            name = PurePath(listed).name  # rosbags reads the file of this name beside metadata.yaml
            data = open_verified(folder / name, allowed)
            stack.callback(os.close, data)
            names[listed] = f"data_{index}{_suffix(PurePath(name))}"
            _entry(data, stage / names[listed])
        information["relative_file_paths"] = list(names.values())
        for entry in information.get("files") or []:
            if isinstance(entry, dict) and entry.get("path") in names:
                entry["path"] = names[entry["path"]]
        import yaml

        (stage / "metadata.yaml").write_text(yaml.safe_dump(document), encoding="utf-8")
        yield stage


def _metadata(data: bytes, folder: Path) -> dict[str, Any]:
    """The parsed metadata.yaml of ``folder``, with the fields staging relies on checked."""
    where = f"{clip(str(folder))}/metadata.yaml"
    try:
        document = load_yaml(data.decode("utf-8"), _METADATA_LIMITS)
    except (UnicodeDecodeError, ParseError) as exc:
        raise BagError(f"{where}: {exc}") from None
    information = document.get("rosbag2_bagfile_information") if isinstance(document, dict) else None
    if not isinstance(information, dict):
        raise BagError(f"{where}: no rosbag2_bagfile_information mapping")
    listed = information.get("relative_file_paths")
    if not isinstance(listed, list) or not listed or not all(isinstance(name, str) and name for name in listed):
        raise BagError(f"{where}: relative_file_paths must be a non-empty list of file names")
    mode = str(information.get("compression_mode") or "").lower()
    if mode not in ("", "none"):
        raise BagError(f"{where}: compression_mode {brief(mode)} is not read here (it would decompress without "
                       "a bound); decompress the bag first (ros2 bag convert) or record with MCAP chunk compression")
    return document


# ---------------------------------------------------------------------- decompression
def _bounded(kind: str, data: bytes, size: int) -> bytes:
    if size > MAX_CHUNK_BYTES or size > MAX_CHUNK_RATIO * max(len(data), 1):
        raise DecompressionLimitError(
            f"an MCAP chunk declares {size} bytes from {len(data)} compressed; at most {MAX_CHUNK_BYTES} bytes "
            f"and {MAX_CHUNK_RATIO} times the compressed size are read (a decompression bomb?)")
    if kind == "zstd":
        try:
            from compression import zstd  # type: ignore[import-not-found]  # Python 3.14
        except ImportError:
            from backports import zstd  # type: ignore[import-not-found,no-redef]
        decompressor: Any = zstd.ZstdDecompressor()
    else:
        from lz4.frame import LZ4FrameDecompressor  # type: ignore[import-untyped]

        decompressor = LZ4FrameDecompressor()
    raw = decompressor.decompress(data, max_length=size)
    if not decompressor.eof or len(raw) != size:
        raise DecompressionLimitError(
            f"an MCAP chunk does not decompress to its declared {size} bytes (got {len(raw)}"
            f"{' and more' if not decompressor.eof else ''})")
    return raw


def bound_decompression() -> None:
    """Replace rosbags' zstd and lz4 MCAP chunk decompressors by bounded ones (idempotent)."""
    from rosbags.rosbag2 import storage_mcap

    table = storage_mcap.DECOMPRESSORS
    if getattr(table.get("zstd"), "bounded", False):
        return

    def bounded(kind: str):
        def decompress(data: bytes, size: int) -> bytes:
            return _bounded(kind, data, size)
        decompress.bounded = True  # type: ignore[attr-defined]
        return decompress

    table["zstd"], table["lz4"] = bounded("zstd"), bounded("lz4")
