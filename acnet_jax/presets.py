"""Named experiment settings. `testbed` is the embedded default (minutes on 2 CPU cores)."""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

from acnet_jax.config import ACNetConfig, FlowConfig, TrainConfig


@dataclass(frozen=True)
class Preset:
    env: str
    benchmark: str
    env_kwargs: tuple[tuple[str, object], ...] = ()   # passed to envs.registry.make_env
    horizon: int = 8
    e: int = 4                        # relaunch interval of the sweep (d <= e, d + e <= H)
    delays: tuple[int, ...] = (0, 1, 2, 3, 4)
    width: int = 128
    depth: int = 8
    heads: int = 4
    latent_tokens: int = 4
    backbone_hidden: int = 256
    demos: int = 1000                 # demonstration episodes
    eval_envs: int = 256              # episodes per (scheme, d) cell
    schemes: tuple[str, ...] = ("sync", "naive", "rtc", "bid", "training_rtc", "acnet", "acnet_rtc")
    acnet: ACNetConfig = field(default_factory=ACNetConfig)
    flow: FlowConfig = field(default_factory=FlowConfig)
    train: TrainConfig = field(default_factory=TrainConfig)


PRESETS = {
    # Testbed with a 3-cm goal held 8 steps; depth 4 keeps `make demo` within minutes on 2 CPU cores.
    "testbed": Preset(env="testbed", benchmark="testbed", env_kwargs=(("goal_radius", 0.03), ("hold_steps", 8)),
                      width=64, depth=4, heads=4, latent_tokens=4, backbone_hidden=128, demos=600, eval_envs=256,
                      train=TrainConfig(batch_size=256, base_epochs=24, extra_epochs=8, num_delays=4)),
    # CI-sized: seconds, checks that every stage runs and writes its artifacts.
    "tiny": Preset(env="testbed", benchmark="testbed", env_kwargs=(("goal_radius", 0.03), ("hold_steps", 8)),
                   width=32, depth=2, heads=2, latent_tokens=2,
                   backbone_hidden=32, demos=24, eval_envs=8, schemes=("sync", "naive", "rtc", "acnet"),
                   train=TrainConfig(batch_size=64, base_epochs=2, extra_epochs=1, num_delays=2,
                                     warmup_steps=5)),
}


def make_env(p: Preset):
    from envs.registry import make_env as _make
    return _make(p.env, **dict(p.env_kwargs))


def get(name: str, **overrides) -> Preset:
    if name not in PRESETS:
        raise ValueError(f"unknown preset {name!r}; choose from {', '.join(PRESETS)}")
    return dataclasses.replace(PRESETS[name], **overrides)
