"""Frozen dataclass configs: one place for every knob, validated on construction."""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field


def _check(cond: bool, msg: str) -> None:
    if not cond:
        raise ValueError(msg)


@dataclass(frozen=True)
class ModelConfig:
    """Backbone + DiT-style flow-matching action expert with Evo-1 terminal pooling."""
    obs_dim: int
    action_dim: int
    horizon: int = 8                 # H: actions per chunk
    num_tasks: int = 1               # task id embedding table size
    text_dim: int | None = None      # if set, tasks come as text-embedding vectors of this size instead of ids
    width: int = 128                 # expert (and backbone token) width
    depth: int = 8                   # L: expert blocks
    heads: int = 4
    mlp_ratio: int = 4
    latent_tokens: int = 4           # backbone output tokens from the state encoder (plus one task token)
    backbone_hidden: int = 256
    self_attention: bool = False     # action tokens also attend to each other in every block

    def __post_init__(self):
        for name in ("obs_dim", "action_dim", "horizon", "num_tasks", "width", "depth", "heads",
                     "mlp_ratio", "latent_tokens", "backbone_hidden"):
            _check(getattr(self, name) >= 1, f"ModelConfig.{name} must be >= 1, got {getattr(self, name)}")
        _check(self.width % self.heads == 0,
               f"ModelConfig.width={self.width} is not divisible by heads={self.heads}")


@dataclass(frozen=True)
class ACNetConfig:
    """The delay-action adapter (paper eqs. 8-10)."""
    pad: str = "learnable"           # learnable | zero | noise: how slots d..H-1 of the delay action are filled
    depth: int = 2                   # encoder transformer blocks
    heads: int = 4
    inject: tuple[int, ...] = (-1,)  # blocks whose *input* hidden state gets the residual; -1 = last block

    def __post_init__(self):
        _check(self.pad in ("learnable", "zero", "noise"),
               f"ACNetConfig.pad must be learnable|zero|noise, got {self.pad!r}")
        _check(self.depth >= 1, f"ACNetConfig.depth must be >= 1, got {self.depth}")
        _check(self.heads >= 1, f"ACNetConfig.heads must be >= 1, got {self.heads}")
        _check(len(self.inject) >= 1, f"ACNetConfig.inject must name at least one block, got {self.inject}")

    def inject_blocks(self, depth: int) -> tuple[int, ...]:
        """Resolve negative indices against the expert depth; reject out-of-range or repeated blocks."""
        out = []
        for l in self.inject:
            _check(-depth <= l < depth, f"ACNetConfig.inject block {l} out of range for depth {depth}")
            out.append(l % depth)
        _check(len(set(out)) == len(out), f"ACNetConfig.inject repeats a block: {self.inject}")
        return tuple(sorted(out))


@dataclass(frozen=True)
class FlowConfig:
    """Flow matching as in Evo-1; the convention itself lives in acnet_jax/flow.py."""
    tau_dist: str = "beta"           # beta (Beta(2,2)) | uniform
    noise: str = "uniform"           # uniform (U[-1,1]) | normal (N(0,1))
    num_steps: int = 5               # Euler steps at inference

    def __post_init__(self):
        _check(self.tau_dist in ("beta", "uniform"), f"FlowConfig.tau_dist must be beta|uniform, got {self.tau_dist!r}")
        _check(self.noise in ("uniform", "normal"), f"FlowConfig.noise must be uniform|normal, got {self.noise!r}")
        _check(self.num_steps >= 1, f"FlowConfig.num_steps must be >= 1, got {self.num_steps}")


@dataclass(frozen=True)
class DelayDist:
    """p(d) on 0..d_max: uniform, or proportional to exp(-d) (Training-time RTC)."""
    kind: str = "uniform"
    d_max: int = 4

    def __post_init__(self):
        _check(self.kind in ("uniform", "exp"), f"DelayDist.kind must be uniform|exp, got {self.kind!r}")
        _check(self.d_max >= 0, f"DelayDist.d_max must be >= 0, got {self.d_max}")


@dataclass(frozen=True)
class TrainConfig:
    batch_size: int = 256
    base_epochs: int = 24            # stage 1 base policy
    extra_epochs: int = 8            # each variant: base+8 (naive/RTC/BID), Training-time RTC, ACNet
    num_delays: int = 4              # K: delays sampled per cached latent in ACNet stage 2
    acnet_delays: DelayDist = field(default_factory=lambda: DelayDist("uniform", 4))
    rtc_delays: DelayDist = field(default_factory=lambda: DelayDist("exp", 4))
    boundary_weight: float = 0.0     # lambda for L_bd (paper eq. 7)
    lr: float = 3e-4
    weight_decay: float = 1e-2
    warmup_steps: int = 100
    seed: int = 0

    def __post_init__(self):
        _check(self.batch_size >= 1, f"TrainConfig.batch_size must be >= 1, got {self.batch_size}")
        _check(self.num_delays >= 1, f"TrainConfig.num_delays must be >= 1, got {self.num_delays}")
        _check(self.boundary_weight >= 0, f"TrainConfig.boundary_weight must be >= 0, got {self.boundary_weight}")


def to_dict(cfg) -> dict:
    """JSON-friendly dict of a (nested) config dataclass, for checkpoints and result files."""
    return dataclasses.asdict(cfg)
