"""Chunk datasets: (obs, task, target chunk) triples cut from demonstrations, normalised to [-1, 1].

Target chunks past an episode's end are padded with the episode's last action and masked out of the
loss (`mask`). Min/max statistics travel with the model (checkpoint "norm" entry).
"""
from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct


@struct.dataclass
class NormStats:
    obs_min: jax.Array
    obs_max: jax.Array
    act_min: jax.Array
    act_max: jax.Array

    def to_dict(self) -> dict:
        return {k: np.asarray(getattr(self, k)) for k in ("obs_min", "obs_max", "act_min", "act_max")}

    @classmethod
    def from_dict(cls, d: dict) -> "NormStats":
        return cls(**{k: jnp.asarray(d[k]) for k in ("obs_min", "obs_max", "act_min", "act_max")})


def _scale(x, lo, hi):
    span = jnp.where(hi - lo > 1e-6, hi - lo, 1.0)  # constant dims map to 0 instead of dividing by 0
    return 2.0 * (x - lo) / span - 1.0


def _unscale(y, lo, hi):
    span = jnp.where(hi - lo > 1e-6, hi - lo, 1.0)
    return (y + 1.0) * 0.5 * span + lo


def normalize_obs(s: NormStats, obs):
    return _scale(obs, s.obs_min, s.obs_max)


def normalize_act(s: NormStats, act):
    return _scale(act, s.act_min, s.act_max)


def unnormalize_act(s: NormStats, act):
    return _unscale(act, s.act_min, s.act_max)


@struct.dataclass
class ChunkDataset:
    obs: jax.Array     # (N, O) normalised
    task: jax.Array    # (N,) int32 (or (N, text_dim) float)
    chunks: jax.Array  # (N, H, A) normalised target chunks
    mask: jax.Array    # (N, H) bool: the action lies inside the episode

    @property
    def size(self) -> int:
        return int(self.obs.shape[0])


def _check_finite(name: str, x: np.ndarray) -> None:
    bad = ~np.isfinite(x)
    if bad.any():
        idx = tuple(int(i) for i in np.argwhere(bad)[0])
        raise ValueError(f"demonstration {name} contain NaN/inf, first at index {idx}: {x[idx]}")


def from_episodes(obs: np.ndarray, actions: np.ndarray, valid: np.ndarray, horizon: int,
                  task: np.ndarray | None = None, stats: NormStats | None = None) -> tuple[ChunkDataset, NormStats]:
    """Cut every valid step of every episode into a chunk of the next `horizon` actions.

    obs (E, T, O), actions (E, T, A), valid (E, T) bool (a prefix of each row), task (E,) ids.
    """
    obs, actions, valid = np.asarray(obs, np.float32), np.asarray(actions, np.float32), np.asarray(valid, bool)
    if obs.ndim != 3 or actions.ndim != 3 or valid.shape != obs.shape[:2] or actions.shape[:2] != obs.shape[:2]:
        raise ValueError(f"expected obs (E,T,O), actions (E,T,A), valid (E,T); got {obs.shape}, "
                         f"{actions.shape}, {valid.shape}")
    if horizon < 1:
        raise ValueError(f"horizon must be >= 1, got {horizon}")
    _check_finite("observations", np.where(valid[..., None], obs, 0.0))
    _check_finite("actions", np.where(valid[..., None], actions, 0.0))
    e, t, _ = obs.shape
    task = np.zeros((e,), np.int32) if task is None else np.asarray(task)
    length = valid.sum(1)                                              # (E,)
    steps = np.arange(t)
    idx = np.minimum(steps[:, None] + np.arange(horizon)[None], t - 1)  # (T, H)
    last = np.maximum(length - 1, 0)[:, None, None]                    # (E,1,1)
    idx_e = np.minimum(idx[None], last)                                # clamp into the episode
    chunks = actions[np.arange(e)[:, None, None], idx_e]               # (E, T, H, A)
    mask = (steps[:, None] + np.arange(horizon)[None])[None] < length[:, None, None]  # (E, T, H)
    sel = valid
    flat_obs, flat_chunks, flat_mask = obs[sel], chunks[sel], mask[sel]
    flat_task = np.broadcast_to(task.reshape((e, 1) + task.shape[1:]), (e, t) + task.shape[1:])[sel]
    if flat_obs.shape[0] == 0:
        raise ValueError("no valid steps in the demonstrations")
    if stats is None:
        act_valid = actions[valid]
        stats = NormStats(obs_min=jnp.asarray(flat_obs.min(0)), obs_max=jnp.asarray(flat_obs.max(0)),
                          act_min=jnp.asarray(act_valid.min(0)), act_max=jnp.asarray(act_valid.max(0)))
    ds = ChunkDataset(obs=normalize_obs(stats, jnp.asarray(flat_obs)), task=jnp.asarray(flat_task),
                      chunks=normalize_act(stats, jnp.asarray(flat_chunks)), mask=jnp.asarray(flat_mask))
    return ds, stats


def shuffled_batches(ds: ChunkDataset, key: jax.Array, batch_size: int) -> ChunkDataset:
    """A permutation of the dataset reshaped to (num_batches, B, ...) for a lax.scan epoch (drops the tail)."""
    n = ds.obs.shape[0]
    nb = n // batch_size
    if nb == 0:
        raise ValueError(f"dataset of {n} chunks is smaller than batch_size={batch_size}")
    perm = jax.random.permutation(key, n)[: nb * batch_size]
    return jax.tree.map(lambda x: x[perm].reshape((nb, batch_size) + x.shape[1:]), ds)
