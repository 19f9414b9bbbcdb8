"""The safe container of model state: tensors and plain data only, read within bounds.

A policy artifact (worker/policies.py) and, later, a checkpoint are one zip of
- `*.safetensors`: tensors (safetensors: a JSON header of names, dtypes, shapes and offsets, then
  the raw bytes; loading it allocates the tensors and runs nothing), and
- `*.json`: plain data (numbers, strings, lists, objects).
Nothing in it is unpickled, imported or called: whoever uploaded it can make loading fail, never
make it run code. Reading it is bounded (`Limits`): the zip's member count, each member's
declared and actual size, its compression ratio and the whole; a zip bomb is refused before it
is inflated.

`flatten` / `restore` turn a nested state (a module's or an optimizer's state_dict: dicts, lists,
tensors, numbers) into a JSON tree whose tensors are named references into the safetensors file,
and back. Torch and safetensors are imported only by the functions that need them, so that
`read_json` (what `autorl best` uses for meta.json) works on a client-only install.
"""

from __future__ import annotations

import io
import json
import struct
import zipfile
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    import torch

__all__ = [
    "ArtifactError",
    "Limits",
    "flatten",
    "pack",
    "read_json",
    "read_members",
    "restore",
    "unpack",
]

_MiB = 1 << 20


class ArtifactError(ValueError):
    """An artifact this code will not load: its message says why and what to do."""


@dataclass(frozen=True)
class Limits:
    """What reading one artifact may allocate.

    The defaults fit every policy the worker trains with room to spare: a SAC Humanoid policy
    with its optimizer states is ~10 MB of tensors, meta.json a few KB. The whole is the
    server's own upload limit (AUTORL_MAX_ARTIFACT_BYTES, 256 MiB by default)."""

    max_bytes: int = 256 * _MiB  # the zip itself
    max_members: int = 16
    max_json_bytes: int = 4 * _MiB  # each .json member, inflated
    max_tensor_bytes: int = 256 * _MiB  # each other member (.safetensors), inflated
    max_total_bytes: int = 512 * _MiB  # all members, inflated
    # Inflated / stored size, checked on members over 1 MiB: float tensors barely compress
    # (stored, ratio 1) and JSON deflates ~5-10x; a zip bomb is 1000x and more.
    max_ratio: float = 50.0


DEFAULT_LIMITS = Limits()
_EOCD = b"PK\x05\x06"  # the zip's end-of-central-directory record


def _declared_members(blob: bytes) -> int:
    """The member count the zip's directory declares, read before zipfile builds its list (a
    tiny zip can declare millions of entries). zip64 (more than 65535, or over 4 GiB) is
    refused: no artifact needs it."""
    at = blob.rfind(_EOCD, max(0, len(blob) - 65_557))
    if at < 0 or len(blob) < at + 22:
        raise ArtifactError("not a zip file (no end-of-directory record)")
    (total,) = struct.unpack_from("<H", blob, at + 10)
    if total == 0xFFFF:
        raise ArtifactError("a zip64 archive: artifacts are never that large")
    return int(total)


def read_members(
    blob: bytes,
    allowed: Iterable[str],
    *,
    only: Iterable[str] | None = None,
    limits: Limits = DEFAULT_LIMITS,
) -> dict[str, bytes]:
    """The members of the zip `blob` (those in `only`, if given), each named in `allowed`,
    within `limits`; ArtifactError for anything else (another member, a duplicate, a size or
    ratio over the limits), whether it is inflated or not."""
    if len(blob) > limits.max_bytes:
        raise ArtifactError(f"{len(blob)} bytes: over the limit of {limits.max_bytes}")
    if _declared_members(blob) > limits.max_members:
        raise ArtifactError(f"more than {limits.max_members} members")
    names, wanted = set(allowed), None if only is None else set(only)
    out: dict[str, bytes] = {}
    seen: set[str] = set()
    total = 0
    try:
        with zipfile.ZipFile(io.BytesIO(blob)) as zf:
            infos = zf.infolist()
            if len(infos) > limits.max_members:
                raise ArtifactError(f"more than {limits.max_members} members")
            for info in infos:
                cap = _member_cap(info, names, seen, limits)
                seen.add(info.filename)
                total += info.file_size
                if total > limits.max_total_bytes:
                    raise ArtifactError(f"over {limits.max_total_bytes} bytes inflated in all")
                if wanted is None or info.filename in wanted:
                    out[info.filename] = _inflate(zf, info, cap)
    except (zipfile.BadZipFile, zipfile.LargeZipFile, EOFError, NotImplementedError) as exc:
        raise ArtifactError(f"not a readable zip file ({exc})") from exc
    except (OSError, RuntimeError) as exc:  # zlib errors, encrypted members
        raise ArtifactError(f"cannot read a member ({exc})") from exc
    return out


def _inflate(zf: zipfile.ZipFile, info: zipfile.ZipInfo, cap: int) -> bytes:
    with zf.open(info) as f:
        data = f.read(cap + 1)  # never more than the cap, whatever was declared
    if len(data) != info.file_size:
        raise ArtifactError(f"{info.filename}: its size is not the one declared")
    return data


def _member_cap(info: zipfile.ZipInfo, names: set[str], seen: set[str], limits: Limits) -> int:
    name = info.filename
    if name not in names:
        raise ArtifactError(f"unexpected member {name!r} (expected only {sorted(names)})")
    if name in seen:
        raise ArtifactError(f"member {name!r} appears twice")
    cap = limits.max_json_bytes if name.endswith(".json") else limits.max_tensor_bytes
    if info.file_size > cap:
        raise ArtifactError(f"{name}: {info.file_size} bytes inflated, over the limit of {cap}")
    if info.file_size > _MiB and info.file_size > limits.max_ratio * max(info.compress_size, 1):
        raise ArtifactError(f"{name}: compressed over {limits.max_ratio:g} times (a zip bomb?)")
    return cap


def _reject_constant(name: str) -> Any:
    raise ValueError(f"{name} is not a JSON number")


def parse_json(name: str, data: bytes) -> Any:
    """Strict JSON (no NaN or Infinity): ArtifactError if it is not."""
    try:
        return json.loads(data, parse_constant=_reject_constant)
    except (ValueError, RecursionError) as exc:  # UnicodeDecodeError is a ValueError
        raise ArtifactError(f"{name} is not valid JSON ({exc})") from exc


def read_json(blob: bytes, name: str, allowed: Iterable[str]) -> Any:
    """One JSON member of an artifact, read within the limits (the others are not inflated)."""
    member = read_members(blob, allowed, only={name}).get(name)
    if member is None:
        raise ArtifactError(f"no {name} in it")
    return parse_json(name, member)


# --- tensors and plain data -------------------------------------------------------------------


def pack(documents: Mapping[str, Any], tensors: Mapping[str, Mapping[str, torch.Tensor]]) -> bytes:
    """A zip of `documents` (name -> plain data, written as JSON) and `tensors` (name -> named
    tensors, each written as safetensors). Tensors are stored as they are (they do not
    compress); JSON is deflated."""
    from safetensors.torch import save

    out = io.BytesIO()
    with zipfile.ZipFile(out, "w") as zf:
        for name, doc in documents.items():
            text = json.dumps(doc, indent=1, sort_keys=True, allow_nan=False)
            zf.writestr(name, text, zipfile.ZIP_DEFLATED)
        for name, named in tensors.items():
            # Contiguous copies of their own: safetensors refuses views and shared storage.
            plain = {k: t.detach().cpu().contiguous().clone() for k, t in named.items()}
            zf.writestr(name, save(plain), zipfile.ZIP_STORED)
    return out.getvalue()


def unpack(
    blob: bytes, allowed: Iterable[str], *, limits: Limits = DEFAULT_LIMITS
) -> tuple[dict[str, Any], dict[str, dict[str, torch.Tensor]]]:
    """The documents and tensors of a zip made by `pack`, within `limits`."""
    from safetensors import SafetensorError
    from safetensors.torch import load

    documents: dict[str, Any] = {}
    tensors: dict[str, dict[str, torch.Tensor]] = {}
    for name, data in read_members(blob, allowed, limits=limits).items():
        if name.endswith(".safetensors"):
            try:
                tensors[name] = load(data)
            except (SafetensorError, ValueError, RuntimeError) as exc:
                raise ArtifactError(f"{name} is not a valid safetensors file ({exc})") from exc
        else:
            documents[name] = parse_json(name, data)
    return documents, tensors


_TENSOR = "$tensor"  # {"$tensor": name}: a tensor of the safetensors file
_ITEMS = "$items"  # {"$items": [[key, value], ...]}: a dict with keys other than str (int)


def flatten(tree: Any, prefix: str, tensors: dict[str, torch.Tensor]) -> Any:
    """A JSON tree for a nested state (dicts, lists, tuples, tensors, plain values): each tensor
    goes into `tensors` under its path from `prefix` and is referenced by name."""
    import torch

    if isinstance(tree, torch.Tensor):
        if prefix in tensors:
            raise ValueError(f"two tensors at {prefix!r}")
        tensors[prefix] = tree
        return {_TENSOR: prefix}
    if isinstance(tree, Mapping):
        items = [[k, flatten(v, f"{prefix}/{k}", tensors)] for k, v in tree.items()]
        if all(isinstance(k, str) and not k.startswith("$") for k in tree):
            return dict(items)  # type: ignore[arg-type]
        return {_ITEMS: items}
    if isinstance(tree, (list, tuple)):
        return [flatten(v, f"{prefix}/{i}", tensors) for i, v in enumerate(tree)]
    if tree is None or isinstance(tree, (bool, int, float, str)):
        return tree
    raise TypeError(f"{prefix}: a {type(tree).__name__} is not plain data or a tensor")


def restore(doc: Any, tensors: Mapping[str, torch.Tensor], where: str = "state") -> Any:
    """The nested state a `flatten` tree describes; ArtifactError if it names a tensor that is
    not there or is not such a tree."""
    if isinstance(doc, dict):
        if set(doc) == {_TENSOR}:
            name = doc[_TENSOR]
            if not isinstance(name, str) or name not in tensors:
                raise ArtifactError(f"{where}: no tensor {name!r} in the artifact")
            return tensors[name]
        if set(doc) == {_ITEMS}:
            items = doc[_ITEMS]
            if not isinstance(items, list) or not all(
                isinstance(i, list) and len(i) == 2 and isinstance(i[0], (int, str)) for i in items
            ):
                raise ArtifactError(f"{where}: malformed items")
            return {k: restore(v, tensors, f"{where}/{k}") for k, v in items}
        return {k: restore(v, tensors, f"{where}/{k}") for k, v in doc.items()}
    if isinstance(doc, list):
        return [restore(v, tensors, f"{where}/{i}") for i, v in enumerate(doc)]
    return doc


# --- the policy artifact's layout (worker/policies.py writes and reads it) --------------------

POLICY_FORMAT = "autorl-policy/2"
# Until 2026-12: SB3's model.zip (its `data` cloudpickled) and vecnormalize.pkl, pickles that run
# code when loaded. Refused, with what to do.
PICKLE_FORMATS = ("autorl-policy/1",)
META = "meta.json"  # what the worker trained with: task, config, weights, hyperparameters, ...
STATE = "state.json"  # the model's state as a `flatten` tree
TENSORS = "state.safetensors"  # its tensors
NORMALIZER = "normalizer.json"  # the observation normalizer's statistics, where one is used
POLICY_MEMBERS = (META, STATE, TENSORS, NORMALIZER)
_PICKLE_MEMBERS = ("model.zip", "vecnormalize.pkl")


def read_policy_meta(blob: bytes) -> dict[str, Any]:
    """meta.json of a policy artifact, read within the limits; ArtifactError, saying what to do,
    for any other file (an artifact of the old pickle format included)."""
    try:
        meta = read_json(blob, META, (*POLICY_MEMBERS, *_PICKLE_MEMBERS))
    except ArtifactError as exc:
        raise ArtifactError(f"not an autorl policy artifact: {exc}") from None
    if not isinstance(meta, dict):
        raise ArtifactError("not an autorl policy artifact: its meta.json is not an object")
    check_format(meta.get("format"))
    return meta


def check_format(found: object) -> None:
    if found == POLICY_FORMAT:
        return
    if found in PICKLE_FORMATS:
        raise ArtifactError(
            f"this policy is in the old artifact format {found!r}, which holds pickles (SB3's "
            "model.zip, vecnormalize.pkl) that can run code when loaded: autorl no longer loads "
            "it. Train the trial again with a current worker (add a trial with its parameters), "
            "or, only if you trust everyone who could upload to that server, unzip it and load "
            "model.zip with stable-baselines3 yourself"
        )
    raise ArtifactError(
        f"unknown policy artifact format {found!r} (this autorl reads {POLICY_FORMAT!r}; a newer "
        "one may need a newer autorl)"
    )
