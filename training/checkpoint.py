"""Checkpoints without pickle: tensors in a ``.npz`` (read with ``allow_pickle=False``), everything
else (step, stream state, optimizer hyper-parameters, config) in a JSON file beside it.

    DIR/checkpoints/step-00001000.npz    model/<name>, optim/<path> tensors
    DIR/checkpoints/step-00001000.json   {"step", "stream", "optimizer" (structure), "scaler", ...}
    DIR/checkpoints/latest.json          {"step": 1000, "name": "step-00001000"}

Files are written under temporary names and renamed, so a crash never leaves a half checkpoint as
the latest one.
"""

from __future__ import annotations

import json
import os

import numpy as np
import torch

__all__ = ["save_checkpoint", "load_checkpoint", "latest_checkpoint", "flatten_state", "unflatten_state"]

_TENSOR = "__tensor__"


def flatten_state(state, prefix: str, tensors: dict[str, np.ndarray]):
    """Replace every tensor of a nested dict/list by {"__tensor__": key, "dtype": …}; fill ``tensors``."""
    if isinstance(state, torch.Tensor):
        key = prefix
        t = state.detach().cpu()
        dtype = str(t.dtype).replace("torch.", "")
        if t.dtype == torch.bfloat16:
            t = t.float()
        tensors[key] = t.numpy()
        return {_TENSOR: key, "dtype": dtype}
    if isinstance(state, dict):
        return {"__dict__": [[_key(k), flatten_state(v, f"{prefix}/{k}", tensors)] for k, v in state.items()]}
    if isinstance(state, (list, tuple)):
        return [flatten_state(v, f"{prefix}/{i}", tensors) for i, v in enumerate(state)]
    if state is None or isinstance(state, (bool, int, float, str)):
        return state
    raise TypeError(f"cannot store {type(state).__name__} at {prefix} in a checkpoint")


def _key(k):
    if isinstance(k, (int, str)):
        return k
    raise TypeError(f"checkpoint dict keys must be int or str, got {k!r}")


def unflatten_state(spec, tensors):
    """Inverse of :func:`flatten_state`."""
    if isinstance(spec, dict) and _TENSOR in spec:
        t = torch.from_numpy(np.array(tensors[spec[_TENSOR]]))
        return t.to(getattr(torch, spec["dtype"]))
    if isinstance(spec, dict) and "__dict__" in spec:
        return {k: unflatten_state(v, tensors) for k, v in spec["__dict__"]}
    if isinstance(spec, list):
        return [unflatten_state(v, tensors) for v in spec]
    return spec


def save_checkpoint(directory: str | os.PathLike, step: int, states: dict, meta: dict) -> str:
    """Write checkpoint ``step`` into ``directory``/checkpoints; returns its name.

    Args:
        states: name -> state dict with tensors (``model``, ``optimizer``, …).
        meta: JSON-able facts (stream state, config…).
    """
    ckdir = os.path.join(os.fspath(directory), "checkpoints")
    os.makedirs(ckdir, exist_ok=True)
    name = f"step-{int(step):08d}"
    tensors: dict[str, np.ndarray] = {}
    spec = {k: flatten_state(v, k, tensors) for k, v in states.items()}
    tmp = os.path.join(ckdir, f".tmp-{name}")
    with open(tmp + ".npz", "wb") as f:
        np.savez(f, **tensors)
    with open(tmp + ".json", "w") as f:
        json.dump({"step": int(step), "states": spec, "meta": meta}, f)
    os.replace(tmp + ".npz", os.path.join(ckdir, name + ".npz"))
    os.replace(tmp + ".json", os.path.join(ckdir, name + ".json"))
    latest_tmp = os.path.join(ckdir, ".tmp-latest.json")
    with open(latest_tmp, "w") as f:
        json.dump({"step": int(step), "name": name}, f)
    os.replace(latest_tmp, os.path.join(ckdir, "latest.json"))
    return name


def latest_checkpoint(directory: str | os.PathLike) -> str | None:
    """Name of the latest checkpoint in ``directory``/checkpoints, or None."""
    path = os.path.join(os.fspath(directory), "checkpoints", "latest.json")
    if not os.path.exists(path):
        return None
    with open(path) as f:
        return str(json.load(f)["name"])


def load_checkpoint(directory: str | os.PathLike, name: str | None = None) -> tuple[int, dict, dict]:
    """(step, states, meta) of checkpoint ``name`` (default: the latest).

    Raises:
        FileNotFoundError: no checkpoint.
    """
    name = name or latest_checkpoint(directory)
    if name is None:
        raise FileNotFoundError(f"no checkpoint in {os.fspath(directory)}/checkpoints")
    base = os.path.join(os.fspath(directory), "checkpoints", name)
    with open(base + ".json") as f:
        doc = json.load(f)
    with np.load(base + ".npz", allow_pickle=False) as z:
        tensors = {k: z[k] for k in z.files}
    states = {k: unflatten_state(v, tensors) for k, v in doc["states"].items()}
    return int(doc["step"]), states, doc["meta"]
