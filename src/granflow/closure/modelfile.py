"""model.pt as data: the checkpoint format of `granflow train` and its only reader.

A model file is shared like any result, so reading one must never run code. PyTorch's
full unpickler (torch.load with weights_only off) calls whatever a pickle names; this
module reads with ``torch.load(weights_only=True)``, whose unpickler builds only tensors
and plain types (dict, list, tuple, str, int, float, bool, None, OrderedDict) and refuses
any other global *before* calling it. A file that holds more is refused, naming the file
and what it holds; a truncated or corrupt file is refused on one line too.

The format (FORMAT_VERSION 1), one mapping of plain data:

    format             "granflow-model"
    format_version     1
    state_dict         the FNO's tensors;        model_config  its architecture (plain)
    inputs, outputs    channel names;             task          the direction trained
    normalisers        plain mean/std lists;      train_config  the train settings
    baselines          each baseline's fit;       phi_I_fit, dataset (conventions)
    mlp_state_dict     the pointwise MLP's tensors (or None), mlp_residual_channel, mlp_hidden
    siblings           file names (model_<task>.pt, same folder) of the extra tasks trained
                       with it: the only other model files `granflow predict` opens on its own

A file without `format_version` (written before the key existed) is read when it holds
only the types above, numpy scalars (LEGACY_GLOBALS: such files stored fits as
float64) and the required keys; it lists no siblings. A newer version is refused.
"""

from __future__ import annotations

import pickle
import re
import zipfile
from pathlib import Path
from typing import Any

from granflow.errors import InputError

FORMAT = "granflow-model"
FORMAT_VERSION = 1
REQUIRED = ("state_dict", "model_config", "inputs", "outputs", "normalisers")
SIBLING_RE = re.compile(r"model_[a-z][a-z0-9_]{0,63}\.pt")
RETRAIN = "re-train it with `granflow train DATASET -o DIR` (or the workflow's train rule)"


# numpy scalars as model files written before FORMAT_VERSION 1 hold them (a fit's
# float64, a dataset convention's int64): rebuilt from a dtype and raw bytes, no call of
# anything else; such a file is read with these allowed and its values made plain
LEGACY_GLOBALS = ("numpy._core.multiarray.scalar", "numpy.core.multiarray.scalar", "numpy.dtype")


def plain(obj: Any) -> Any:
    """`obj` with numpy scalars and arrays made Python numbers and lists (tensors and
    plain types kept): what weights_only=True reads without any allowance."""
    import numpy as np

    if isinstance(obj, dict):
        return type(obj)((k, plain(v)) for k, v in obj.items()) if type(obj) is not dict \
            else {k: plain(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return type(obj)(plain(v) for v in obj)
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    return obj


def payload(model: dict, *, siblings: list[str] | None = None) -> dict:
    """The checkpoint mapping (plain data) with the format keys and the sibling list."""
    sib = list(siblings or [])
    for s in sib:
        if not SIBLING_RE.fullmatch(s):
            raise ValueError(f"sibling model name {s!r} is not model_<task>.pt")
    return plain({"format": FORMAT, "format_version": FORMAT_VERSION, **model, "siblings": sib})


def _legacy_globals(p: Path) -> list | None:
    """The allowed numpy globals when every global the file names is one of
    LEGACY_GLOBALS (read off the pickle without running it); None otherwise."""
    import importlib

    import torch

    try:
        names = torch.serialization.get_unsafe_globals_in_checkpoint(p)
    except Exception:  # noqa: BLE001 - unreadable: the caller's refusal says why
        return None
    if not names or not set(names) <= set(LEGACY_GLOBALS):
        return None
    out = []
    for name in names:
        mod, _, attr = name.rpartition(".")
        try:
            out.append((getattr(importlib.import_module(mod), attr), name))
        except (ImportError, AttributeError):
            return None
    import numpy as np  # numpy.dtype(...) rebuilds as its class: the numeric ones only
    out += [type(np.dtype(t)) for t in ("?", "i1", "i2", "i4", "i8", "u1", "u2", "u4", "u8",
                                        "f2", "f4", "f8")]
    return out


def load(path: str | Path) -> dict[str, Any]:
    """The checkpoint of `granflow train` at `path`, read as data (weights_only=True);
    InputError naming the file when it is missing, truncated or corrupt, holds anything
    but tensors and plain types, lacks a required key or has an unknown format version."""
    import torch

    p = Path(path)
    if not p.is_file():
        raise InputError(f"model {p}: no such file")
    try:
        try:
            ck = torch.load(p, weights_only=True, map_location="cpu")
        except pickle.UnpicklingError:
            legacy = _legacy_globals(p)  # a model file of before FORMAT_VERSION 1
            if legacy is None:
                raise
            with torch.serialization.safe_globals(legacy):
                ck = plain(torch.load(p, weights_only=True, map_location="cpu"))
    except pickle.UnpicklingError as exc:
        # weights_only refuses an unknown global before it is called: nothing ran
        try:  # the globals it names, read off the pickle without running it
            names = sorted(set(torch.serialization.get_unsafe_globals_in_checkpoint(p))
                           - set(LEGACY_GLOBALS))
        except Exception:  # noqa: BLE001 - then torch's own words
            names = []
        if not names:  # no global to name: bytes that are no pickle of a model
            why = " ".join(str(exc).split())[:160]
            raise InputError(f"model {p}: not a readable model file (truncated or corrupt: "
                             f"{why}); {RETRAIN}") from None
        raise InputError(f"model {p}: refused: it holds Python objects other than tensors "
                         f"and plain data (it names {', '.join(names)[:160]}); nothing of it "
                         f"ran. A model file is data, never code: {RETRAIN}") from None
    except (RuntimeError, OSError, EOFError, zipfile.BadZipFile, ValueError, KeyError,
            IndexError, TypeError) as exc:
        why = " ".join(str(exc).split())[:160] or type(exc).__name__
        raise InputError(f"model {p}: not a readable model file (truncated or corrupt: "
                         f"{why}); {RETRAIN}") from None
    if not isinstance(ck, dict):
        raise InputError(f"model {p}: not a granflow model.pt (a {type(ck).__name__}, not a mapping)")
    version = ck.get("format_version")
    if version is not None and (ck.get("format") != FORMAT or version != FORMAT_VERSION):
        raise InputError(f"model {p}: format {ck.get('format')!r} version {version!r}; this "
                         f"granflow reads {FORMAT!r} version {FORMAT_VERSION}: {RETRAIN}")
    for key in REQUIRED:
        if key not in ck:
            raise InputError(f"model {p}: not a granflow model.pt (no {key!r})")
    sib = ck.get("siblings") or []
    if not isinstance(sib, list) or not all(isinstance(s, str) and SIBLING_RE.fullmatch(s)
                                            for s in sib):
        raise InputError(f"model {p}: 'siblings' must list file names model_<task>.pt, "
                         f"not {sib!r}")
    return ck


def siblings(path: str | Path, ck: dict) -> list[Path]:
    """The sibling model files listed inside the model at `path` (same folder, existing)."""
    folder = Path(path).parent
    return [folder / s for s in ck.get("siblings") or [] if (folder / s).is_file()]
