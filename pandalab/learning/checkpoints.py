r"""Checkpoints of the learned networks: written atomically, versioned, checked on load.

A checkpoint holds the format version, the network's class, its hyper-parameters,
its input and output shapes and its weights; :func:`load_checkpoint` refuses a file
that does not match what it claims, with a :class:`~pandalab.errors.CheckpointError`
that says why.
"""


from __future__ import annotations

import io
import os
from pathlib import Path

import torch
from torch import nn

from pandalab._lifetime import write_atomic
from pandalab.errors import CheckpointError
from pandalab.learning.networks import GravityNet, MassNet, N

CHECKPOINT_VERSION = 3
"""Version of the checkpoint layout written by :func:`save_checkpoint`. Version 2 added
``width`` to a :class:`MassNet`'s hyper-parameters, version 3 to a :class:`GravityNet`'s;
older files (which lack it, and hold only the structures that existed then) still load."""
_READABLE_VERSIONS = (1, 2, CHECKPOINT_VERSION)


_NETWORKS: dict[str, type[nn.Module]] = {"GravityNet": GravityNet, "MassNet": MassNet}


def save_checkpoint(path: os.PathLike | str, net: GravityNet | MassNet) -> None:
    """Write ``net`` (format version, class, hyper-parameters, shapes, weights) atomically.

    The file appears complete or not at all: it is written to a temporary file in
    the same folder and renamed over ``path``.
    """
    if type(net).__name__ not in _NETWORKS:
        raise ValueError(f"net must be a GravityNet or MassNet, got {type(net).__name__}")
    path = Path(path)
    payload = {
        "format_version": CHECKPOINT_VERSION,
        "class": type(net).__name__,
        "hparams": net.hparams,
        "input_shape": [N],
        "output_shape": list(net.output_shape),
        "state_dict": net.state_dict(),
    }
    buffer = io.BytesIO()
    torch.save(payload, buffer)
    write_atomic(path, buffer.getvalue())


def load_checkpoint(path: os.PathLike | str,
                    cls: type[GravityNet] | type[MassNet] | None = None) -> GravityNet | MassNet:
    """Read a network written by :func:`save_checkpoint`, checking what it says it is.

    Parameters
    ----------
    path : path-like
    cls : GravityNet or MassNet, optional
        The class the caller expects; any known class when None.

    Raises
    ------
    CheckpointError
        Unreadable (truncated, corrupt, not a checkpoint), another format version,
        an unexpected class, or shapes that do not match.
    FileNotFoundError
        No file at ``path``.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no checkpoint file at {os.fspath(path)!r}")
    try:
        payload = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:  # torch raises many types on a damaged file: unpickling, zip, EOF
        raise CheckpointError(path, "a torch checkpoint",
                              f"an unreadable file ({type(e).__name__}: {e})") from e
    net_cls = _check_header(path, payload, cls)
    try:
        net = net_cls(**payload["hparams"])
    except (TypeError, ValueError) as e:
        raise CheckpointError(path, f"{net_cls.__name__} hyper-parameters",
                              f"{payload['hparams']!r} ({e})") from e
    try:
        net.load_state_dict(payload["state_dict"])
    except (RuntimeError, TypeError, AttributeError) as e:
        raise CheckpointError(path, f"weights of a {net_cls.__name__}{tuple(net.hidden)}",
                              f"mismatched weights ({e})") from e
    return net


def _check_header(path: Path, payload, cls) -> type[nn.Module]:
    keys = ("format_version", "class", "hparams", "input_shape", "output_shape", "state_dict")
    if not isinstance(payload, dict) or any(k not in payload for k in keys):
        found = sorted(payload) if isinstance(payload, dict) else type(payload).__name__
        raise CheckpointError(path, f"a dict with keys {', '.join(keys)}", f"{found}")
    if payload["format_version"] not in _READABLE_VERSIONS:
        versions = ", ".join(map(str, _READABLE_VERSIONS[:-1])) + f" or {_READABLE_VERSIONS[-1]}"
        raise CheckpointError(path, f"format version {versions}",
                              f"version {payload['format_version']!r}")
    name = payload["class"]
    allowed = [cls.__name__] if cls is not None else list(_NETWORKS)
    if name not in allowed:
        raise CheckpointError(path, f"class {' or '.join(allowed)}", f"class {name!r}")
    net_cls = _NETWORKS[name]
    for key, expected in (("input_shape", [N]), ("output_shape", list(net_cls.output_shape))):
        if list(payload[key]) != expected:
            raise CheckpointError(path, f"{key} {expected}", f"{list(payload[key])}")
    return net_cls
