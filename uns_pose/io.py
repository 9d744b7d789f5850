"""Atomic file writes, meshes on disk, JSON encoding and cache keys, shared by every stage.

JSON is strict: non-finite floats are written as the strings ``"inf"``, ``"-inf"`` and ``"nan"``
(:func:`to_jsonable`) and read back with :func:`json_float` — the one encoding of, say, tau = inf."""

from __future__ import annotations

import dataclasses
import errno
import gzip
import hashlib
import json
import math
import os
import tempfile
from pathlib import Path
from typing import Any, Callable, TypeVar

import numpy as np

from uns_pose.errors import UnsPoseError
from uns_pose.progress import notice

T = TypeVar("T")


def atomic_write_bytes(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` through a temporary file in the same folder and a rename, so a
    crash never leaves a half-written cache entry behind."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
        os.chmod(tmp, 0o644)  # mkstemp creates 0600; caches and data are meant to be shared
        os.replace(tmp, path)
    except OSError as exc:
        Path(tmp).unlink(missing_ok=True)
        if exc.errno in (errno.ENOSPC, errno.EFBIG, errno.EDQUOT):
            raise UnsPoseError(f"{path}: cannot write ({exc.strerror}); its previous version, if any, is kept") from None
        raise
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def to_jsonable(value: Any) -> Any:
    """Numpy arrays, paths and dataclasses to plain JSON types."""
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return {k: to_jsonable(v) for k, v in dataclasses.asdict(value).items()}
    if isinstance(value, dict):
        return {str(k): to_jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [to_jsonable(v) for v in value]
    if isinstance(value, np.ndarray):
        return to_jsonable(value.tolist())
    if isinstance(value, (np.floating, np.integer, np.bool_)):
        return to_jsonable(value.item())
    if isinstance(value, float) and not math.isfinite(value):
        return "nan" if math.isnan(value) else ("inf" if value > 0 else "-inf")
    if isinstance(value, Path):
        return str(value)
    return value


def json_float(value: Any) -> float:
    """A float written by :func:`to_jsonable` (a number, ``"inf"``, ``"-inf"`` or ``"nan"``) -> float."""
    return float(value)


def atomic_write_json(path: Path, payload: Any, *, gzipped: bool = False) -> None:
    text = json.dumps(to_jsonable(payload), indent=None if gzipped else 2).encode()
    atomic_write_bytes(path, gzip.compress(text, mtime=0) if gzipped else text)


def config_key(config: Any, *extra: Any) -> str:
    """A short stable hash of a config dataclass (and any extra inputs) that keys a cache entry."""
    blob = json.dumps([to_jsonable(config), *[to_jsonable(e) for e in extra]], sort_keys=True)
    return hashlib.sha256(blob.encode()).hexdigest()[:16]


def file_digest(path: Path) -> str | None:
    """The sha256 of a file's content (None if it does not exist): the part of a cache key that
    says an input file changed. Content, not size and mtime, so a copied, moved or restored OUT
    keeps every cache. A file is read once per process while its size, mtime and inode stay the
    same (those only say when it must be read again, never what it holds)."""
    path = Path(path)
    try:
        st = path.stat()
    except FileNotFoundError:
        return None
    seen = (str(path.resolve()), st.st_size, st.st_mtime_ns, st.st_ino)
    if seen not in _DIGESTS:
        digest = hashlib.sha256()
        with path.open("rb") as f:
            for chunk in iter(lambda: f.read(1 << 20), b""):
                digest.update(chunk)
        _DIGESTS[seen] = digest.hexdigest()
    return _DIGESTS[seen]


_DIGESTS: dict[tuple, str] = {}


def write_mesh(path: Path, vertices: np.ndarray, faces: np.ndarray, vertex_colors: np.ndarray | None = None) -> Path:
    """Write a triangle mesh atomically; the format follows the suffix (``.ply``, ``.glb``, ``.obj``).

    vertices (V, 3), faces (F, 3), vertex_colors (V, 3) or (V, 4) uint8 or None."""
    import trimesh

    path = Path(path)
    mesh = trimesh.Trimesh(np.asarray(vertices, np.float64), np.asarray(faces, np.int64), process=False)
    if vertex_colors is not None:
        mesh.visual.vertex_colors = np.asarray(vertex_colors, np.uint8)
    atomic_write_bytes(path, mesh.export(file_type=path.suffix.lstrip(".").lower()))
    return path


def read_mesh(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """(V, 3) float64 vertices and (F, 3) int64 faces of a mesh file, exactly as stored."""
    import trimesh

    path = Path(path)
    if not path.is_file():
        raise UnsPoseError(f"{path}: mesh file is missing")
    try:
        mesh = trimesh.load(path, process=False, force="mesh")
    except Exception as exc:
        raise UnsPoseError(f"{path}: not a readable mesh ({type(exc).__name__}: {exc})") from None
    return np.asarray(mesh.vertices, np.float64), np.asarray(mesh.faces, np.int64)


def read_cache(path: Path, load: Callable[[Path], T], *, notify: Callable[[str], None] | None = None) -> T | None:
    """``load(path)`` for a cache entry; None when it is absent, and None with one notice naming it
    when it is there but does not load (truncated, corrupt, from an older version): every cache
    read treats damage as a miss, so the stage recomputes the entry instead of failing."""
    path = Path(path)
    if not path.is_file():
        return None
    try:
        return load(path)
    except Exception as exc:  # any way a damaged file fails to parse is the same miss
        reason = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        if reason.startswith(str(path)):
            reason = reason[len(str(path)) :].lstrip(": ")
        (notify or notice)(f"notice: cache {path} does not load ({reason}); recomputing it")
        return None


def read_json(path: Path) -> Any:
    """The JSON value in ``path``, raising :class:`UnsPoseError` naming it when it is malformed."""
    try:
        return json.loads(Path(path).read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise UnsPoseError(f"{path}: malformed JSON ({getattr(exc, 'msg', type(exc).__name__)})") from None


def load_tensors(path: Path) -> Any:
    """``torch.load`` of a tensors-only file (``weights_only``: a pickle that would run code is
    refused, never run), on the CPU, without torch's warnings about unusual pickle protocols: the
    caller turns a failure into its own one-line error."""
    import warnings

    import torch

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return torch.load(Path(path), map_location="cpu", weights_only=True)


def save_tensors(path: Path, payload: Any) -> None:
    """``torch.save`` of tensors, numbers and strings, written atomically (read with :func:`load_tensors`)."""
    import io

    import torch

    buffer = io.BytesIO()
    torch.save(payload, buffer)
    atomic_write_bytes(Path(path), buffer.getvalue())
