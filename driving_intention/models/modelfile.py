"""Model files: one numpy ``.npz`` of plain arrays plus a JSON header -- never a pickle.

Layout (format ``driving_intention/model``, version 1):

* ``__meta__``: uint8 array holding UTF-8 JSON with ``format``, ``version``, ``kind``,
  ``feature_set``, ``decision``, ``meta`` (training data, settings, measured figures);
* one float64 / int64 array per model parameter, named as in `IntentionModel.arrays()`
  (``decision.*`` arrays belong to the decision).

`load_model` opens the file with ``allow_pickle=False`` (an object array in it is refused, so no
code from a file is ever run), refuses members that are not ``.npy`` arrays and files that would
unpack to more than `MAX_UNPACKED_BYTES`, then checks the header (types of its fields included)
and every array's shape and values (`IntentionModel.validate`) and raises `ModelError` saying what
is wrong.
"""
from __future__ import annotations

import io
import json
import zipfile
from pathlib import Path

import numpy as np

from .model import IntentionModel, ModelError

FORMAT = "driving_intention/model"
VERSION = 1
MAX_UNPACKED_BYTES = 256 * 1024 * 1024   # a model is kilobytes; more is a corrupt file or a zip bomb
_PARAMS = {"column_index", "mean", "scale", "startprob", "transmat", "log_prior", "weights", "means", "covars",
           "codebook", "emissionprob", "component_class"}


def save_model(model: IntentionModel, path: str | Path) -> Path:
    model.validate()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    header = {"format": FORMAT, "version": VERSION, "kind": model.kind, "feature_set": model.feature_set,
              "decision": model.decision, "meta": model.meta}
    arrays = {k: np.asarray(v) for k, v in model.arrays().items()}
    arrays["__meta__"] = np.frombuffer(json.dumps(header, indent=1, sort_keys=True).encode(), dtype=np.uint8)
    buf = io.BytesIO()
    np.savez_compressed(buf, **arrays)
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_bytes(buf.getvalue())
    tmp.replace(path)
    return path


def read_header(path: str | Path) -> dict:
    return _open(Path(path))[0]


def _open(path: Path):
    if not path.exists():
        raise ModelError(f"model file not found: {path}")
    if not path.is_file():
        raise ModelError(f"model path is not a file: {path}")
    with open(path, "rb") as f:
        magic = f.read(4)
    if magic[:2] == b"\x80\x04" or magic[:1] == b"\x80":
        raise ModelError(f"{path}: this is a Python pickle, not a model file (.npz); pickles are never loaded")
    if magic != b"PK\x03\x04":
        raise ModelError(f"{path}: not an .npz model file (no zip header)")
    try:
        with zipfile.ZipFile(path) as zf:
            infos = zf.infolist()
        total = sum(i.file_size for i in infos)
        if total > MAX_UNPACKED_BYTES:
            raise ModelError(f"{path}: would unpack to {total / 2**20:.0f} MiB (more than "
                             f"{MAX_UNPACKED_BYTES / 2**20:.0f} MiB); not a model file, refused")
        odd = [i.filename for i in infos if not i.filename.endswith(".npy")]
        if odd:
            raise ModelError(f"{path}: holds members that are not .npy arrays: {odd[:5]}")
        with np.load(path, allow_pickle=False) as z:
            names = list(z.files)
            if "__meta__" not in names:
                raise ModelError(f"{path}: no __meta__ header (not a driving_intention model file)")
            raw = z["__meta__"]
            arrays = {n: z[n] for n in names if n != "__meta__"}
        for n, a in [("__meta__", raw)] + list(arrays.items()):
            if not isinstance(a, np.ndarray):   # np.load hands back raw bytes for a member without .npy magic
                raise ModelError(f"{path}: member {n!r} is not a .npy array")
    except ModelError:
        raise
    except ValueError as exc:
        if "pickle" in str(exc).lower() or "object" in str(exc).lower():
            raise ModelError(f"{path}: holds an object array that would need pickle to load; refused") from None
        raise ModelError(f"{path}: unreadable array ({exc})") from None
    except (zipfile.BadZipFile, zipfile.LargeZipFile, EOFError, OSError, KeyError, NotImplementedError,
            RuntimeError) as exc:
        raise ModelError(f"{path}: truncated or corrupt .npz ({type(exc).__name__}: {exc})") from None
    except (TypeError, IndexError, MemoryError, OverflowError) as exc:
        raise ModelError(f"{path}: unreadable array ({type(exc).__name__}: {exc})") from None
    if raw.dtype != np.uint8 or raw.ndim != 1:
        raise ModelError(f"{path}: __meta__ must be a 1-D uint8 array of JSON text")
    try:
        header = json.loads(raw.tobytes().decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ModelError(f"{path}: __meta__ is not valid JSON ({exc})") from None
    if not isinstance(header, dict):
        raise ModelError(f"{path}: __meta__ must be a JSON object")
    return header, arrays


def load_model(path: str | Path) -> IntentionModel:
    path = Path(path)
    header, arrays = _open(path)
    if header.get("format") != FORMAT:
        raise ModelError(f"{path}: format is {header.get('format')!r}, expected {FORMAT!r}")
    if header.get("version") != VERSION:
        raise ModelError(f"{path}: model file version {header.get('version')!r} is not supported "
                         f"(this build reads version {VERSION}); retrain or convert the model")
    for key in ("kind", "feature_set", "decision"):
        if key not in header:
            raise ModelError(f"{path}: header misses {key!r}")
    for key, typ, what in (("kind", str, "a string"), ("feature_set", str, "a string"),
                           ("decision", dict, "a mapping"), ("meta", (dict, type(None)), "a mapping")):
        if not isinstance(header.get(key), typ):
            raise ModelError(f"{path}: header field {key!r} must be {what}, got {type(header.get(key)).__name__}")
    settings = (header.get("meta") or {}).get("settings", {})
    if not isinstance(settings, dict):
        raise ModelError(f"{path}: meta.settings must be a mapping, got {type(settings).__name__}")
    problem = _settings_problem(settings)
    if problem:
        raise ModelError(f"{path}: meta.settings: {problem}")
    unknown = [n for n in arrays if n not in _PARAMS and not n.startswith("decision.")]
    if unknown:
        raise ModelError(f"{path}: unknown arrays {sorted(unknown)}")
    for n, a in arrays.items():
        if a.dtype.kind not in "fiub":
            raise ModelError(f"{path}: array {n!r} has dtype {a.dtype}, expected a numeric array")
    kw = {n: arrays.get(n) for n in _PARAMS}
    for req in ("column_index", "mean", "scale", "startprob", "transmat", "log_prior"):
        if kw[req] is None:
            raise ModelError(f"{path}: misses the array {req!r}")
    model = IntentionModel(
        kind=header["kind"], feature_set=header["feature_set"],
        decision=header["decision"] if isinstance(header["decision"], dict) else {},
        decision_arrays={n[len("decision."):]: a for n, a in arrays.items() if n.startswith("decision.")},
        meta=header.get("meta") or {}, **kw)
    try:
        return model.validate()
    except ModelError as exc:
        raise ModelError(f"{path}: {exc}") from None
    except (ValueError, TypeError, KeyError, IndexError, AttributeError) as exc:
        raise ModelError(f"{path}: {type(exc).__name__}: {exc}") from None


def _settings_problem(settings: dict) -> str | None:
    """What the runtime reads from the training settings (smoothing, region) must be usable."""
    import math

    from ..features import RegionParams
    sm = settings.get("smooth_s", 0.5)
    if not (isinstance(sm, (int, float)) and not isinstance(sm, bool) and math.isfinite(sm) and sm >= 0):
        return f"smooth_s must be a non-negative number, got {sm!r}"
    region = settings.get("region")
    if region is not None:
        if not isinstance(region, dict):
            return f"region must be a mapping, got {type(region).__name__}"
        try:
            RegionParams(**region).validate()
        except (TypeError, ValueError) as exc:
            return f"region: {exc}"
    return None
