"""The folder of learned models (DESIGN §7.2, §8): one JSON file per model id.

- **Ids** match :data:`MODEL_ID_PATTERN` (letters, digits, ``_``, ``-``, ``.``; at most
  64 characters; not starting with ``.``), so ``<model_dir>/<id>.json`` can never leave
  the folder and never collides with the store's temporary files (which start with ``.``).
- **Writes are atomic**: the file is written to a temporary sibling, flushed and
  ``fsync``-ed, then renamed over the target (``os.replace``) and the folder is synced.
  A process killed at any moment leaves either the previous file or the new one, whole.
- **Loads are validated**: the JSON must parse, carry this store's format, an id equal to
  its file name, the metadata fields, and a model that :func:`model_from_dict` accepts.
  On start every file is loaded; a bad one is reported in :attr:`ModelStore.problems`
  and skipped. Leftover temporary files of an interrupted write are removed.

The store is thread-safe: one lock guards the in-memory index and the file operations;
fitting and generation happen outside it.
"""

from __future__ import annotations

import json
import math
import re
import threading
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Mapping

from .encoders import EncoderError, Model, model_from_dict
from .files import TEMP_PREFIX, sync_folder, write_atomically

STORE_FORMAT = "motion_primitives_ros.stored_model"
STORE_FORMAT_VERSION = 1
MODEL_ID_PATTERN = re.compile(r"[A-Za-z0-9_-][A-Za-z0-9_.-]{0,63}")
MODEL_ID_RULE = "1 to 64 letters, digits, '_', '-' or '.', not starting with '.'"
_SUFFIX = ".json"


class ModelStoreError(ValueError):
    """A model id is invalid or unknown, or a model file cannot be written or read."""


def check_model_id(model_id: object, field_name: str = "model_id") -> str:
    """``model_id`` if it is a safe id, else a :class:`ModelStoreError` naming ``field_name``."""
    if not isinstance(model_id, str) or not MODEL_ID_PATTERN.fullmatch(model_id):
        raise ModelStoreError(f"{field_name}: {model_id!r} is not a valid model id; valid: {MODEL_ID_RULE}")
    return model_id


@dataclass(frozen=True)
class ModelMetadata:
    """What the store keeps beside a model: where it came from and how well it fits.

    ``joint_names`` are the D axis names (x, y, z for Cartesian models); ``frame_id`` is
    the frame of Cartesian models (empty for joint space); ``training_rmse`` is the median
    RMSE over the training demonstrations (metres or joint units); ``created_ns`` is the
    learning time in nanoseconds since the epoch.
    """

    frame_id: str
    joint_names: tuple[str, ...]
    cartesian: bool
    num_demonstrations: int
    training_rmse: float
    created_ns: int
    bag_path: str = ""
    topics: tuple[str, ...] = ()
    selection: Mapping[str, Any] = field(default_factory=dict)

    def to_state(self) -> dict[str, Any]:
        state = asdict(self)
        state["joint_names"] = list(self.joint_names)
        state["topics"] = list(self.topics)
        state["selection"] = dict(self.selection)
        return state

    @classmethod
    def from_state(cls, state: Any) -> "ModelMetadata":
        if not isinstance(state, Mapping):
            raise ModelStoreError(f"metadata: expected a mapping, got {type(state).__name__}")
        try:
            metadata = cls(
                frame_id=_typed(state, "frame_id", str),
                joint_names=tuple(_typed(state, "joint_names", list)),
                cartesian=_typed(state, "cartesian", bool),
                num_demonstrations=_typed(state, "num_demonstrations", int),
                training_rmse=float(_typed(state, "training_rmse", (int, float))),
                created_ns=_typed(state, "created_ns", int),
                bag_path=_typed(state, "bag_path", str),
                topics=tuple(_typed(state, "topics", list)),
                selection=dict(_typed(state, "selection", dict)),
            )
        except KeyError as exc:
            raise ModelStoreError(f"metadata.{exc.args[0]}: missing") from None
        if not all(isinstance(name, str) and name for name in metadata.joint_names):
            raise ModelStoreError("metadata.joint_names: every name must be a non-empty string")
        if not math.isfinite(metadata.training_rmse) or metadata.training_rmse < 0:
            raise ModelStoreError(f"metadata.training_rmse: {metadata.training_rmse!r} is not a non-negative number")
        return metadata


def _typed(state: Mapping[str, Any], key: str, kind: type | tuple[type, ...]) -> Any:
    value = state[key]
    if isinstance(value, bool) and kind in (int, (int, float)):
        raise ModelStoreError(f"metadata.{key}: expected a number, got {value!r}")
    if not isinstance(value, kind):
        raise ModelStoreError(f"metadata.{key}: expected {getattr(kind, '__name__', 'a number')}, got {value!r}")
    return value


@dataclass(frozen=True, eq=False)
class StoredModel:
    """A fitted model with its id and metadata."""

    model_id: str
    model: Model
    metadata: ModelMetadata

    def to_document(self) -> dict[str, Any]:
        return {
            "format": STORE_FORMAT,
            "version": STORE_FORMAT_VERSION,
            "model_id": self.model_id,
            "metadata": self.metadata.to_state(),
            "model": self.model.to_dict(),
        }

    @classmethod
    def from_document(cls, document: Any, expected_id: str) -> "StoredModel":
        if not isinstance(document, Mapping):
            raise ModelStoreError(f"expected a JSON object, got {type(document).__name__}")
        if document.get("format") != STORE_FORMAT:
            raise ModelStoreError(f"format: expected {STORE_FORMAT!r}, got {document.get('format')!r}")
        if document.get("version") != STORE_FORMAT_VERSION:
            raise ModelStoreError(
                f"version: {document.get('version')!r} is not supported; this release reads {STORE_FORMAT_VERSION}"
            )
        if document.get("model_id") != expected_id:
            raise ModelStoreError(f"model_id: {document.get('model_id')!r} does not match the file name {expected_id!r}")
        metadata = ModelMetadata.from_state(document.get("metadata"))
        try:
            model = model_from_dict(document.get("model"))
        except EncoderError as exc:
            raise ModelStoreError(f"model: {exc}") from None
        if len(metadata.joint_names) != model.dim:
            raise ModelStoreError(
                f"metadata.joint_names: {len(metadata.joint_names)} names for a model of dimension {model.dim}"
            )
        return cls(expected_id, model, metadata)


@dataclass(frozen=True)
class LoadProblem:
    """A file in ``model_dir`` that was skipped on start, and why."""

    path: Path
    reason: str

    def __str__(self) -> str:
        return f"{self.path}: {self.reason}"


class ModelStore:
    """Models in ``folder`` (created if missing), loaded on construction."""

    def __init__(self, folder: str | Path) -> None:
        self.folder = Path(folder).expanduser()
        try:
            self.folder.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise ModelStoreError(f"model_dir: cannot create {self.folder} ({exc.strerror})") from None
        self.folder = self.folder.resolve()
        self._lock = threading.Lock()
        self._models: dict[str, StoredModel] = {}
        self.problems: list[LoadProblem] = []
        self.reload()

    # ------------------------------------------------------------------ reading
    def reload(self) -> list[LoadProblem]:
        """Load every ``*.json`` in the folder again; returns (and keeps) the problems."""
        models: dict[str, StoredModel] = {}
        problems: list[LoadProblem] = []
        with self._lock:
            for leftover in self.folder.glob(f"{TEMP_PREFIX}*"):
                try:
                    leftover.unlink()
                except OSError:
                    pass
            for path in sorted(self.folder.glob(f"*{_SUFFIX}")):
                model_id = path.name[: -len(_SUFFIX)]
                if not MODEL_ID_PATTERN.fullmatch(model_id):
                    problems.append(LoadProblem(path, f"file name is not a valid model id ({MODEL_ID_RULE})"))
                    continue
                try:
                    models[model_id] = self._read(path, model_id)
                except ModelStoreError as exc:
                    problems.append(LoadProblem(path, str(exc)))
            self._models = models
            self.problems = problems
        return problems

    @staticmethod
    def _read(path: Path, model_id: str) -> StoredModel:
        try:
            text = path.read_text(encoding="utf-8")
        except (OSError, UnicodeDecodeError) as exc:
            raise ModelStoreError(f"unreadable ({exc})") from None
        try:
            document = json.loads(text)
        except json.JSONDecodeError as exc:
            raise ModelStoreError(f"corrupt JSON ({exc})") from None
        return StoredModel.from_document(document, model_id)

    def ids(self) -> list[str]:
        with self._lock:
            return sorted(self._models)

    def all(self) -> list[StoredModel]:
        with self._lock:
            return [self._models[key] for key in sorted(self._models)]

    def get(self, model_id: object) -> StoredModel:
        model_id = check_model_id(model_id)
        with self._lock:
            stored = self._models.get(model_id)
            known = sorted(self._models)
        if stored is None:
            listing = ", ".join(known[:20]) + (" …" if len(known) > 20 else "") if known else "none stored"
            raise ModelStoreError(f"model_id: {model_id!r} is unknown; stored models: {listing}")
        return stored

    def path_of(self, model_id: str) -> Path:
        return self.folder / f"{check_model_id(model_id)}{_SUFFIX}"

    # ------------------------------------------------------------------ writing
    def save(self, stored: StoredModel) -> Path:
        """Write ``stored`` atomically (replacing a model of the same id) and index it."""
        target = self.path_of(stored.model_id)
        text = json.dumps(stored.to_document(), allow_nan=False, separators=(",", ":"))
        with self._lock:
            try:
                write_atomically(target, text)
            except OSError as exc:
                raise ModelStoreError(f"model_dir: cannot write {target} ({exc.strerror})") from None
            self._models[stored.model_id] = stored
        return target

    def delete(self, model_id: object) -> None:
        stored = self.get(model_id)
        with self._lock:
            try:
                self.path_of(stored.model_id).unlink(missing_ok=True)
            except OSError as exc:
                raise ModelStoreError(f"model_id: cannot remove the file of {stored.model_id!r} ({exc.strerror})") from None
            self._models.pop(stored.model_id, None)
            sync_folder(self.folder)
