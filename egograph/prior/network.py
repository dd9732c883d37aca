"""The prior's networks, their loss, the shipped weights and their inference.

::

    inputs (T, LAGS * PER_LAG) --standardise--> network i --> per joint j: mu_ij (3), s_ij (3)
    mixture of the networks' Gaussians --> mu_j, s_j
    R_mean_j = Exp(mu_j)   (the joint rotation R_local[j], parent to child)
    sigma_j = exp(s_j / 2) [rad] per axis of the tangent at R_mean_j

The prior is an ensemble (:class:`PosePrior`) of two networks over the same
inputs, whose errors differ: ``kind="mlp"`` flattens the window through
fully connected layers (ReLU); ``kind="gru"`` reads it as a sequence, each
lag's :data:`~egograph.prior.features.PER_LAG` numbers through a linear
layer plus a learned embedding of the lag (ReLU), a one-layer GRU over the
lags from the oldest to the newest, its last state through a linear layer
to the outputs. Dropout while training (after each hidden layer, after the
GRU's state). Together they predict better than either alone
(``docs/decisions.md`` "Learned prior").

Each network models the joint rotation's error ``e_j = Log(R_mean_j^T R_j)``
as zero-mean Gaussian with diagonal variance ``exp(s_j)``; training minimises
its negative log-likelihood ``0.5 sum(e^2 exp(-s) + s)``, so the network
learns where it is unsure. ``s`` is squashed into
[log SIGMA_MIN^2, log SIGMA_MAX^2] (a sigmoid, so the bounds keep their
gradient): the factor never gets an unbounded weight.

The shipped weights (:data:`SHIPPED_WEIGHTS`) are a numpy ``.npz`` file:
each network's arrays (its torch state dict, float32) and one JSON header
(the input layout, the architectures, the training's meta), written by
:func:`write_weights` and read without pickles or torch
(:func:`load_prior`). Inference is numpy: a frame costs a few small matrix
products, and neither a smoothing command nor the stream imports torch
(importing it took 1.3 s of each process).
"""

from __future__ import annotations

import io
import json
import math
import zipfile
import zlib
from dataclasses import dataclass
from functools import lru_cache
from importlib import resources
from pathlib import Path
from typing import Sequence

import numpy as np

from egograph import lie
from egograph.body import skeleton as sk
from egograph.prior import features

SIGMA_MIN_RAD = math.radians(2.0)
SIGMA_MAX_RAD = math.radians(90.0)
NUM_OUTPUT_JOINTS = sk.NUM_BONES
SHIPPED_WEIGHTS = "prior.npz"
"""The trained weights in the package (``egograph/prior/``)."""


KINDS = ("gru", "mlp")


@dataclass(frozen=True)
class Architecture:
    """The network's shape (module docstring): ``kind`` "gru" with one
    width in ``hidden`` (its embedding and state), or "mlp" with one width
    per hidden layer; ``dropout`` while training (inference uses none)."""

    hidden: tuple[int, ...] = (256,)
    dropout: float = 0.1
    input_dim: int = features.INPUT_DIM
    output_joints: int = NUM_OUTPUT_JOINTS
    kind: str = "gru"

    def __post_init__(self):
        if not self.hidden or any(h < 1 for h in self.hidden) or not 0.0 <= self.dropout < 1.0:
            raise ValueError(f"Architecture: hidden {self.hidden} must be positive widths, dropout {self.dropout} in [0, 1)")
        if self.kind not in KINDS or (self.kind == "gru" and len(self.hidden) != 1):
            raise ValueError(f"Architecture: kind {self.kind!r} must be one of {KINDS}, a gru with one width (got {self.hidden})")

    def as_dict(self) -> dict:
        return {"kind": self.kind, "hidden": list(self.hidden), "dropout": self.dropout, "input_dim": self.input_dim,
                "output_joints": self.output_joints}  # fmt: skip


ENSEMBLE = (Architecture(hidden=(256, 256), kind="mlp"), Architecture(hidden=(256,), kind="gru"))
"""The shipped ensemble's networks (``docs/decisions.md``: each alone and together, measured)."""


def layout() -> dict:
    """The input layout the weights were trained for (checked on load)."""
    return {"lags_s": list(features.LAGS_S), "imu_segments": list(features.IMU_SEGMENTS),
            "keypoints": list(sk.KEYPOINTS), "per_lag": features.PER_LAG}  # fmt: skip


def squash_log_variance(raw):
    """Raw outputs -> log variances in [log SIGMA_MIN^2, log SIGMA_MAX^2] (numpy or torch)."""
    lo, hi = 2 * math.log(SIGMA_MIN_RAD), 2 * math.log(SIGMA_MAX_RAD)
    if isinstance(raw, np.ndarray):
        return lo + (hi - lo) / (1.0 + np.exp(-raw))
    import torch

    return lo + (hi - lo) * torch.sigmoid(raw)


def expected_shapes(arch: Architecture) -> dict[str, tuple[int, ...]]:
    """The arrays of :func:`torch_model`'s state dict and their shapes,
    without torch (the check of a weights file on load)."""
    D, out = arch.input_dim, arch.output_joints * 6
    shapes = {"input_mean": (D,), "input_std": (D,)}
    if arch.kind == "gru":
        H, lags = arch.hidden[0], len(features.LAGS_S)
        return {**shapes, "embed.weight": (H, D // lags), "embed.bias": (H,), "lag_embedding": (lags, H),
                "gru.weight_ih_l0": (3 * H, H), "gru.weight_hh_l0": (3 * H, H), "gru.bias_ih_l0": (3 * H,),
                "gru.bias_hh_l0": (3 * H,), "head.weight": (out, H), "head.bias": (out,)}  # fmt: skip
    per_layer = 3 if arch.dropout else 2  # Linear, ReLU[, Dropout]
    width = D
    for n, h in enumerate(arch.hidden):
        shapes[f"net.{n * per_layer}.weight"], shapes[f"net.{n * per_layer}.bias"] = (h, width), (h,)
        width = h
    last = len(arch.hidden) * per_layer
    shapes[f"net.{last}.weight"], shapes[f"net.{last}.bias"] = (out, width), (out,)
    return shapes


def torch_model(arch: Architecture):
    """The torch module of ``arch`` (inputs standardised by its buffers)."""
    import torch
    from torch import nn

    lags, per_lag = len(features.LAGS_S), arch.input_dim // len(features.LAGS_S)

    class PriorNetwork(nn.Module):
        def __init__(self):
            super().__init__()
            self.register_buffer("input_mean", torch.zeros(arch.input_dim))
            self.register_buffer("input_std", torch.ones(arch.input_dim))
            if arch.kind == "gru":
                width = arch.hidden[0]
                self.embed = nn.Linear(per_lag, width)
                self.lag_embedding = nn.Parameter(torch.zeros(lags, width))
                self.gru = nn.GRU(width, width, batch_first=True)
                self.drop = nn.Dropout(arch.dropout)
                self.head = nn.Linear(width, arch.output_joints * 6)
                return
            layers, width = [], arch.input_dim
            for h in arch.hidden:
                layers += [nn.Linear(width, h), nn.ReLU()] + ([nn.Dropout(arch.dropout)] if arch.dropout else [])
                width = h
            layers.append(nn.Linear(width, arch.output_joints * 6))
            self.net = nn.Sequential(*layers)

        def forward(self, x):
            z = (x - self.input_mean) / self.input_std
            if arch.kind == "gru":
                sequence = torch.relu(self.embed(z.reshape(x.shape[0], lags, per_lag).flip(1)) + self.lag_embedding)
                states, _ = self.gru(sequence)
                out = self.head(self.drop(states[:, -1]))
            else:
                out = self.net(z)
            out = out.reshape(x.shape[0], arch.output_joints, 6)
            return out[..., :3], squash_log_variance(out[..., 3:])

    return PriorNetwork()


# --------------------------------------------------------------------------
# SO(3) in torch (the loss)
# --------------------------------------------------------------------------


def _skew(v):
    import torch

    z = torch.zeros_like(v[..., 0])
    return torch.stack([
        torch.stack([z, -v[..., 2], v[..., 1]], -1),
        torch.stack([v[..., 2], z, -v[..., 0]], -1),
        torch.stack([-v[..., 1], v[..., 0], z], -1),
    ], -2)  # fmt: skip


def torch_so3_exp(omega):
    """(..., 3) -> (..., 3, 3) Rodrigues, with the series near 0 (both
    branches finite, so the gradient is too)."""
    import torch

    theta2 = (omega**2).sum(-1, keepdim=True)[..., None]
    small = theta2 < 1e-8
    theta = torch.sqrt(torch.where(small, torch.ones_like(theta2), theta2))
    a = torch.where(small, 1.0 - theta2 / 6.0, torch.sin(theta) / theta)
    b = torch.where(small, 0.5 - theta2 / 24.0, (1.0 - torch.cos(theta)) / theta**2)
    K = _skew(omega)
    return torch.eye(3, dtype=omega.dtype) + a * K + b * (K @ K)


def torch_so3_log(R):
    """(..., 3, 3) -> (..., 3): ``theta = atan2(|v|, (tr R - 1) / 2)`` with
    ``v`` the vee of the skew part (finite gradients everywhere; within a
    few degrees of pi the axis is less exact, which the loss tolerates)."""
    import torch

    cos = (R[..., 0, 0] + R[..., 1, 1] + R[..., 2, 2] - 1.0) / 2.0
    vee = torch.stack([R[..., 2, 1] - R[..., 1, 2], R[..., 0, 2] - R[..., 2, 0], R[..., 1, 0] - R[..., 0, 1]], -1) / 2.0
    sin2 = (vee**2).sum(-1)
    small = sin2 < 1e-12
    sin = torch.sqrt(torch.where(small, torch.ones_like(sin2), sin2))
    scale = torch.where(small, torch.ones_like(sin2), torch.atan2(sin, cos) / sin)
    return vee * scale[..., None]


def tangent_error(mu, R_true):
    """(..., 3) ``Log(Exp(mu)^T R_true)``: the truth in the tangent at the mean."""
    return torch_so3_log(torch_so3_exp(mu).transpose(-1, -2) @ R_true)


def nll(mu, log_var, R_true, weight=None):
    """Mean Gaussian negative log-likelihood per joint and axis (module docstring);
    ``weight`` (N,) weights the frames."""
    import torch

    e = tangent_error(mu, R_true)
    per = 0.5 * (e**2 * torch.exp(-log_var) + log_var)
    per = per.mean(dim=(-1, -2))
    return per.mean() if weight is None else (per * weight).sum() / weight.sum()


# --------------------------------------------------------------------------
# the shipped weights, evaluated in numpy
# --------------------------------------------------------------------------


class PriorWeightsError(ValueError):
    """A weights file that is not the prior of this code (architecture, layout)."""


def _numpy(array) -> np.ndarray:
    """A torch tensor or an array as float32 numpy."""
    return np.asarray(array.detach().cpu().numpy() if hasattr(array, "detach") else array, dtype=np.float32)


def _sigmoid(x: np.ndarray) -> np.ndarray:
    return 0.5 * (1.0 + np.tanh(0.5 * x))


@dataclass(frozen=True)
class Network:
    """One network as numpy arrays: ``raw`` is the torch model's forward.

    Attributes:
        arch: its architecture.
        input_mean, input_std: (D,) the inputs' standardisation.
        weights: the torch state dict's other arrays, by name.
    """

    arch: Architecture
    input_mean: np.ndarray
    input_std: np.ndarray
    weights: dict

    def raw(self, inputs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(N, D) inputs -> mean tangents mu (N, J, 3) and log variances (N, J, 3)."""
        z = (np.asarray(inputs, dtype=np.float32) - self.input_mean) / self.input_std
        h = self._gru(z) if self.arch.kind == "gru" else self._mlp(z)
        out = h.reshape(h.shape[0], self.arch.output_joints, 6).astype(float)
        return out[..., :3], squash_log_variance(out[..., 3:])

    def _mlp(self, h: np.ndarray) -> np.ndarray:
        w = self.weights
        linear = sorted(int(k.split(".")[1]) for k in w if k.startswith("net.") and k.endswith(".weight"))
        for n, i in enumerate(linear):
            h = h @ w[f"net.{i}.weight"].T + w[f"net.{i}.bias"]
            if n < len(linear) - 1:
                h = np.maximum(h, 0.0)
        return h

    def _gru(self, z: np.ndarray) -> np.ndarray:
        """torch's GRU (gates r, u, n in that order in its weights):
        ``r = s(W_ir x + b_ir + W_hr h + b_hr)``, ``u`` alike,
        ``n = tanh(W_in x + b_in + r (W_hn h + b_hn))``, ``h' = (1 - u) n + u h``."""
        w, lags = self.weights, len(features.LAGS_S)
        x = z.reshape(z.shape[0], lags, -1)[:, ::-1]
        e = np.maximum(x @ w["embed.weight"].T + w["embed.bias"] + w["lag_embedding"], 0.0)
        gates_in = e @ w["gru.weight_ih_l0"].T + w["gru.bias_ih_l0"]
        W_h, b_h, H = w["gru.weight_hh_l0"], w["gru.bias_hh_l0"], self.arch.hidden[0]
        h = np.zeros((z.shape[0], H), dtype=np.float32)
        for t in range(lags):
            gi, gh = gates_in[:, t], h @ W_h.T + b_h
            r = _sigmoid(gi[:, :H] + gh[:, :H])
            u = _sigmoid(gi[:, H : 2 * H] + gh[:, H : 2 * H])
            n = np.tanh(gi[:, 2 * H :] + r * gh[:, 2 * H :])
            h = (1.0 - u) * n + u * h
        return h @ w["head.weight"].T + w["head.bias"]

    @classmethod
    def from_state(cls, member: dict, source: str = "weights") -> "Network":
        """From one member ``{"architecture", "state_dict"}`` of a checkpoint
        (:func:`checkpoint_of`), checked array by array against the
        architecture's own torch module."""
        try:
            a = member["architecture"]
            arch = Architecture(tuple(a["hidden"]), float(a["dropout"]), int(a["input_dim"]), int(a["output_joints"]), str(a["kind"]))
            state = member["state_dict"]
        except (KeyError, TypeError, ValueError, AttributeError) as exc:
            raise PriorWeightsError(f"{source}: not a learned-prior checkpoint ({type(exc).__name__}: {exc})") from None
        if arch.input_dim != features.INPUT_DIM or arch.output_joints != NUM_OUTPUT_JOINTS:
            raise PriorWeightsError(f"{source}: a network of {arch.input_dim} inputs and {arch.output_joints} joints, "
                                    f"this code reads {features.INPUT_DIM} and predicts {NUM_OUTPUT_JOINTS}")  # fmt: skip
        arrays = {k: _numpy(v) for k, v in state.items()}
        expected = expected_shapes(arch)
        if set(arrays) != set(expected):
            raise PriorWeightsError(f"{source}: arrays {sorted(set(arrays) ^ set(expected))} do not fit architecture {arch}")
        for name, shape in expected.items():
            if arrays[name].shape != shape:
                raise PriorWeightsError(f"{source}: {name} has shape {arrays[name].shape}, architecture {arch} needs {shape}")
        mean, std = arrays.pop("input_mean"), arrays.pop("input_std")
        if not np.all(std > 0):
            raise PriorWeightsError(f"{source}: bad input standardisation")
        if not all(np.all(np.isfinite(a)) for a in (mean, std, *arrays.values())):
            raise PriorWeightsError(f"{source}: non-finite weights")
        return cls(arch, mean, std, arrays)


@dataclass(frozen=True)
class PosePrior:
    """The prior: an ensemble of networks, their predictions combined as the
    moment-matched mixture of their Gaussians (equal weights), per joint
    and axis ``mu = mean_i mu_i``, ``var = mean_i (var_i + (mu_i - mu)^2)``:
    the members' disagreement widens the sigma where one of them is wrong
    (capped at :data:`SIGMA_MAX_RAD`, a member's own bound).

    Attributes:
        networks: the members.
    """

    networks: tuple[Network, ...]

    @property
    def architectures(self) -> tuple[Architecture, ...]:
        return tuple(n.arch for n in self.networks)

    def raw(self, inputs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(N, D) inputs -> mean tangents mu (N, J, 3) and log variances (N, J, 3)."""
        outs = [n.raw(inputs) for n in self.networks]
        mus = np.stack([mu for mu, _ in outs])
        mu = mus.mean(axis=0)
        var = np.mean([np.exp(lv) for _, lv in outs], axis=0) + ((mus - mu) ** 2).mean(axis=0)
        return mu, np.log(np.minimum(var, SIGMA_MAX_RAD**2))

    def predict(self, inputs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(N, D) inputs -> joint rotations R_local (N, 23, 3, 3) and their
        sigma [rad] (N, 23, 3) per axis of the tangent at them."""
        mu, log_var = self.raw(inputs)
        return lie.so3_exp(mu), np.exp(0.5 * log_var)

    @classmethod
    def from_state(cls, checkpoint: dict, source: str = "weights") -> "PosePrior":
        """From a checkpoint ``{"layout", "members": [{"architecture", "state_dict"}, ...]}`` (:func:`checkpoint_of`)."""
        try:
            saved_layout, members = checkpoint["layout"], list(checkpoint["members"])
        except (KeyError, TypeError) as exc:
            raise PriorWeightsError(f"{source}: not a learned-prior checkpoint ({type(exc).__name__}: {exc})") from None
        if saved_layout != layout():
            raise PriorWeightsError(f"{source}: trained for inputs {saved_layout}, this code reads {layout()}")
        if not members:
            raise PriorWeightsError(f"{source}: no networks")
        return cls(tuple(Network.from_state(m, f"{source} network {i}") for i, m in enumerate(members)))


def checkpoint_of(models: Sequence, architectures: Sequence[Architecture], meta: dict) -> dict:
    """What ``train-prior`` saves: each network's state dict and architecture, the input layout, and ``meta``."""
    members = [{"architecture": a.as_dict(), "state_dict": m.state_dict()} for m, a in zip(models, architectures, strict=True)]
    return {"layout": layout(), "members": members, "meta": meta}


def write_weights(f, checkpoint: dict) -> None:
    """Write ``checkpoint`` (:func:`checkpoint_of`) to the binary file ``f``
    as an ``.npz``: ``header`` (JSON: layout, architectures, meta) and each
    network's arrays as ``m<i>.<name>``. The zip entries carry a fixed
    date, so the same weights give the same bytes."""
    header = {"layout": checkpoint["layout"], "meta": checkpoint.get("meta", {}),
              "architectures": [m["architecture"] for m in checkpoint["members"]]}  # fmt: skip
    arrays = {"header": np.array(json.dumps(header, sort_keys=True))}
    for i, member in enumerate(checkpoint["members"]):
        arrays.update({f"m{i}.{name}": _numpy(v) for name, v in member["state_dict"].items()})
    with zipfile.ZipFile(f, "w", zipfile.ZIP_DEFLATED) as z:
        for name in sorted(arrays):
            buffer = io.BytesIO()
            np.lib.format.write_array(buffer, arrays[name], allow_pickle=False)
            z.writestr(zipfile.ZipInfo(f"{name}.npy", date_time=(1980, 1, 1, 0, 0, 0)), buffer.getvalue(), zipfile.ZIP_DEFLATED)


def read_weights(path: str | Path) -> dict:
    """The checkpoint dict of a file :func:`write_weights` wrote (arrays as numpy)."""
    try:
        with np.load(path, allow_pickle=False) as z:
            header = json.loads(str(z["header"]))
            members = [{"architecture": a, "state_dict": {}} for a in header["architectures"]]
            for key in z.files:
                if key != "header":
                    index, name = key.split(".", 1)
                    members[int(index[1:])]["state_dict"][name] = z[key]
            return {"layout": header["layout"], "members": members, "meta": header.get("meta", {})}
    except (OSError, EOFError, ValueError, KeyError, IndexError, TypeError, AttributeError, zipfile.BadZipFile, zlib.error) as exc:
        raise PriorWeightsError(f"{path}: not a learned-prior weights file ({type(exc).__name__}: {exc})") from None


def load_prior(path: str | Path | None = None) -> PosePrior:
    """The prior of a weights file (None: the shipped one, read once per process)."""
    if path is None:
        return _shipped()
    return _load(Path(path))


def _load(path: Path) -> PosePrior:
    if not path.is_file():
        raise FileNotFoundError(f"prior weights {path} not found")
    return PosePrior.from_state(read_weights(path), str(path))


@lru_cache(maxsize=1)
def _shipped() -> PosePrior:
    with resources.as_file(resources.files("egograph.prior") / SHIPPED_WEIGHTS) as path:
        return _load(path)
