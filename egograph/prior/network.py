"""The prior's network, its loss, the shipped weights and their inference.

::

    inputs (T, INPUT_DIM) --standardise--> MLP (ReLU) --> per joint j: mu_j (3), s_j (3)
    R_mean_j = Exp(mu_j)   (the joint rotation R_local[j], parent to child)
    sigma_j = exp(s_j / 2) [rad] per axis of the tangent at R_mean_j

The joint rotation's error ``e_j = Log(R_mean_j^T R_j)`` is modelled as
zero-mean Gaussian with diagonal variance ``exp(s_j)``; training minimises
its negative log-likelihood ``0.5 sum(e^2 exp(-s) + s)``, so the network
learns where it is unsure. ``s`` is squashed into
[log SIGMA_MIN^2, log SIGMA_MAX^2] (a sigmoid, so the bounds keep their
gradient): the factor never gets an unbounded weight.

The shipped weights (:data:`SHIPPED_WEIGHTS`, a torch state dict with its
architecture and input layout) are read once with torch and evaluated in
numpy (:class:`PosePrior`): a frame costs one small matrix product chain,
and the stream needs no torch call per frame.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache
from importlib import resources
from pathlib import Path

import numpy as np

from egograph import lie
from egograph.body import skeleton as sk
from egograph.prior import features

SIGMA_MIN_RAD = math.radians(2.0)
SIGMA_MAX_RAD = math.radians(90.0)
NUM_OUTPUT_JOINTS = sk.NUM_BONES
SHIPPED_WEIGHTS = "prior.pt"
"""The trained weights in the package (``egograph/prior/``)."""


@dataclass(frozen=True)
class Architecture:
    """The MLP's shape: ``hidden`` units per hidden layer, ``dropout`` after
    each while training (inference uses none)."""

    hidden: tuple[int, ...] = (256, 256)
    dropout: float = 0.1
    input_dim: int = features.INPUT_DIM
    output_joints: int = NUM_OUTPUT_JOINTS

    def __post_init__(self):
        if not self.hidden or any(h < 1 for h in self.hidden) or not 0.0 <= self.dropout < 1.0:
            raise ValueError(f"Architecture: hidden {self.hidden} must be positive widths, dropout {self.dropout} in [0, 1)")

    def as_dict(self) -> dict:
        return {"hidden": list(self.hidden), "dropout": self.dropout, "input_dim": self.input_dim,
                "output_joints": self.output_joints}  # fmt: skip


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


def torch_model(arch: Architecture):
    """The torch module of ``arch`` (inputs standardised by its buffers)."""
    import torch
    from torch import nn

    class PriorMLP(nn.Module):
        def __init__(self):
            super().__init__()
            self.register_buffer("input_mean", torch.zeros(arch.input_dim))
            self.register_buffer("input_std", torch.ones(arch.input_dim))
            layers, width = [], arch.input_dim
            for h in arch.hidden:
                layers += [nn.Linear(width, h), nn.ReLU()] + ([nn.Dropout(arch.dropout)] if arch.dropout else [])
                width = h
            layers.append(nn.Linear(width, arch.output_joints * 6))
            self.net = nn.Sequential(*layers)

        def forward(self, x):
            out = self.net((x - self.input_mean) / self.input_std).reshape(x.shape[0], arch.output_joints, 6)
            return out[..., :3], squash_log_variance(out[..., 3:])

    return PriorMLP()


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


@dataclass(frozen=True)
class PosePrior:
    """The network as numpy arrays: ``predict`` is the torch model's forward.

    Attributes:
        arch: its architecture.
        input_mean, input_std: (D,) the inputs' standardisation.
        layers: [(W (out, in), b (out,))] of the MLP, in order.
    """

    arch: Architecture
    input_mean: np.ndarray
    input_std: np.ndarray
    layers: tuple[tuple[np.ndarray, np.ndarray], ...]

    def raw(self, inputs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(N, D) inputs -> mean tangents mu (N, J, 3) and log variances (N, J, 3)."""
        h = (np.asarray(inputs, dtype=np.float32) - self.input_mean) / self.input_std
        for i, (W, b) in enumerate(self.layers):
            h = h @ W.T + b
            if i < len(self.layers) - 1:
                h = np.maximum(h, 0.0)
        out = h.reshape(h.shape[0], self.arch.output_joints, 6).astype(float)
        return out[..., :3], squash_log_variance(out[..., 3:])

    def predict(self, inputs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(N, D) inputs -> joint rotations R_local (N, 23, 3, 3) and their
        sigma [rad] (N, 23, 3) per axis of the tangent at them."""
        mu, log_var = self.raw(inputs)
        return lie.so3_exp(mu), np.exp(0.5 * log_var)

    @classmethod
    def from_state(cls, checkpoint: dict, source: str = "weights") -> "PosePrior":
        """From a checkpoint ``{"architecture", "layout", "state_dict"}`` (:func:`checkpoint_of`)."""
        try:
            a = checkpoint["architecture"]
            arch = Architecture(tuple(a["hidden"]), float(a["dropout"]), int(a["input_dim"]), int(a["output_joints"]))
            state = checkpoint["state_dict"]
            saved_layout = checkpoint["layout"]
        except (KeyError, TypeError, ValueError) as exc:
            raise PriorWeightsError(f"{source}: not a learned-prior checkpoint ({type(exc).__name__}: {exc})") from None
        if saved_layout != layout() or arch.input_dim != features.INPUT_DIM or arch.output_joints != NUM_OUTPUT_JOINTS:
            raise PriorWeightsError(f"{source}: trained for inputs {saved_layout}, this code reads {layout()}")
        arrays = {k: np.asarray(v.detach().cpu().numpy() if hasattr(v, "detach") else v, dtype=np.float32) for k, v in state.items()}
        linear = sorted(int(k.split(".")[1]) for k in arrays if k.startswith("net.") and k.endswith(".weight"))
        if len(linear) != len(arch.hidden) + 1:
            raise PriorWeightsError(f"{source}: {len(linear)} linear layers, architecture {arch} has {len(arch.hidden) + 1}")
        try:
            layers = tuple((arrays[f"net.{i}.weight"], arrays[f"net.{i}.bias"]) for i in linear)
            mean, std = arrays["input_mean"], arrays["input_std"]
        except KeyError as exc:
            raise PriorWeightsError(f"{source}: the weights lack {exc} for architecture {arch}") from None
        widths = [arch.input_dim, *arch.hidden, arch.output_joints * 6]
        for i, (W, b) in enumerate(layers):
            if W.shape != (widths[i + 1], widths[i]) or b.shape != (widths[i + 1],):
                raise PriorWeightsError(f"{source}: layer {i} has shape {W.shape}, architecture {arch} needs {(widths[i + 1], widths[i])}")
        if mean.shape != (arch.input_dim,) or std.shape != (arch.input_dim,) or not np.all(std > 0):
            raise PriorWeightsError(f"{source}: bad input standardisation")
        if not all(np.all(np.isfinite(a)) for a in arrays.values()):
            raise PriorWeightsError(f"{source}: non-finite weights")
        return cls(arch, mean, std, layers)


def checkpoint_of(model, arch: Architecture, meta: dict) -> dict:
    """What ``train-prior`` saves: the state dict, its architecture and input layout, and ``meta``."""
    return {"architecture": arch.as_dict(), "layout": layout(), "state_dict": model.state_dict(), "meta": meta}


def load_prior(path: str | Path | None = None) -> PosePrior:
    """The prior of a weights file (None: the shipped one, read once per process)."""
    if path is None:
        return _shipped()
    return _load(Path(path))


def _load(path: Path) -> PosePrior:
    import torch

    if not path.is_file():
        raise FileNotFoundError(f"prior weights {path} not found")
    try:
        checkpoint = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # torch raises many kinds for a corrupt or foreign file
        raise PriorWeightsError(f"{path}: not a torch checkpoint ({type(exc).__name__}: {exc})") from None
    return PosePrior.from_state(checkpoint, str(path))


@lru_cache(maxsize=1)
def _shipped() -> PosePrior:
    with resources.as_file(resources.files("egograph.prior") / SHIPPED_WEIGHTS) as path:
        return _load(path)
