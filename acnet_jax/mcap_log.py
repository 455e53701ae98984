"""Asynchronous-rollout traces as MCAP files for Foxglove.

Host-side and numpy only: call it after a jitted rollout has finished and its arrays are on the host.

Layout of a file (one (scheme, d) run, a few episodes):
  * Topics are prefixed per episode, ``/ep{i}/...``, and every episode starts at log time 0
    (step t is logged at ``t * dt`` seconds). Episodes therefore overlay in one Foxglove Plot panel,
    which is what comparing episodes wants; pick ``/ep0/...`` paths to look at one alone.
  * ``/ep{i}/action``        one message per env step t < T:  step, chunk_index (chunk executing at t,
                             -1 before the first switch), action (list) and a0..a{d_a-1} (scalars, so
                             the Plot panel can take ``/ep0/action.a0`` directly).
  * ``/ep{i}/chunk``         one per chunk, at its launch step: step, chunk_index, delay, switch_step,
                             chunk (H x d_a nested list).
  * ``/ep{i}/delay_action``  one per chunk, at its launch step (that is when it conditions the policy):
                             step, chunk_index, d, actions (the first d rows only; the rest is padding).
  * ``/ep{i}/switch``        one per chunk whose switch step is < T (a chunk that became available only
                             after the episode ended never switched): step, chunk_index, handoff_jump.
  * ``/ep{i}/jerk``          one per step t < T-2: step, jerk (J_t uses a_t, a_{t+1}, a_{t+2}).
  * Metadata record ``acnet``: the caller's metadata as strings. Record ``acnet.episodes``: dt,
    num_episodes and per episode T, K, success.
All channels are JSON-schema / JSON, which Foxglove decodes and plots without extra definitions.
Non-finite numbers (JSON has none) are written as null.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import pathlib
from typing import Any, Mapping, Sequence

import numpy as np
from mcap.reader import make_reader
from mcap.well_known import MessageEncoding, SchemaEncoding
from mcap.writer import CompressionType, Writer

from acnet_jax import atomic_file

try:  # zstd is Foxglove's usual chunk compression; fall back to none where the codec is missing.
    import zstandard  # noqa: F401

    _COMPRESSION = CompressionType.ZSTD
except ImportError:  # pragma: no cover - depends on the environment
    _COMPRESSION = CompressionType.NONE

METADATA_NAME = "acnet"
EPISODES_METADATA_NAME = "acnet.episodes"
TOPICS = ("action", "chunk", "delay_action", "switch", "jerk")


@dataclasses.dataclass(frozen=True)
class EpisodeTrace:
    executed_actions: np.ndarray  # (T, d_a) action executed at each env step
    chunks: np.ndarray  # (K, H, d_a) each generated chunk
    launch_steps: np.ndarray  # (K,) int, env step at which chunk k was launched
    delays: np.ndarray  # (K,) int, actual delay of chunk k
    delay_actions: np.ndarray  # (K, H, d_a) delay action given to chunk k (first delays[k] rows used)
    switch_steps: np.ndarray  # (K,) int, step at which execution switched to chunk k (launch + delay)
    jerk: np.ndarray  # (T-2,) per-step jerk J_t
    handoff_jump: np.ndarray  # (K,) jump between chunk k's first executed action and the one before
    success: bool


# --------------------------------------------------------------------------- validation


def _shape_error(i: int, field: str, got: tuple, want: str) -> ValueError:
    return ValueError(f"episode {i}: {field} has shape {got}, expected {want}")


def _int_array(i: int, field: str, x: Any, k: int) -> np.ndarray:
    a = np.asarray(x)
    if a.shape != (k,):
        raise _shape_error(i, field, a.shape, f"({k},) (K from chunks)")
    if a.dtype.kind not in "iu":
        raise ValueError(f"episode {i}: {field} must be integer, got dtype {a.dtype}")
    return a.astype(np.int64)


def _validate(i: int, ep: EpisodeTrace) -> dict:
    """Checks one episode's shapes and step bookkeeping; returns its arrays as numpy."""
    acts = np.asarray(ep.executed_actions, dtype=np.float64)
    if acts.ndim != 2 or acts.shape[0] < 1 or acts.shape[1] < 1:
        raise _shape_error(i, "executed_actions", acts.shape, "(T, d_a) with T, d_a >= 1")
    t_len, d_a = acts.shape
    chunks = np.asarray(ep.chunks, dtype=np.float64)
    if chunks.ndim != 3 or chunks.shape[1] < 1 or chunks.shape[2] != d_a:
        raise _shape_error(i, "chunks", chunks.shape, f"(K, H, {d_a}) (d_a from executed_actions)")
    k_len, horizon, _ = chunks.shape
    delay_actions = np.asarray(ep.delay_actions, dtype=np.float64)
    if delay_actions.shape != chunks.shape:
        raise _shape_error(i, "delay_actions", delay_actions.shape, f"{chunks.shape} (as chunks)")
    jerk = np.asarray(ep.jerk, dtype=np.float64)
    if jerk.shape != (max(t_len - 2, 0),):
        raise _shape_error(i, "jerk", jerk.shape, f"({max(t_len - 2, 0)},) (T-2, T={t_len})")
    handoff = np.asarray(ep.handoff_jump, dtype=np.float64)
    if handoff.shape != (k_len,):
        raise _shape_error(i, "handoff_jump", handoff.shape, f"({k_len},) (K from chunks)")
    launch = _int_array(i, "launch_steps", ep.launch_steps, k_len)
    delays = _int_array(i, "delays", ep.delays, k_len)
    switch = _int_array(i, "switch_steps", ep.switch_steps, k_len)
    if k_len and (launch.min() < 0 or launch.max() >= t_len):
        raise ValueError(f"episode {i}: launch_steps {launch.tolist()} must lie in [0, T={t_len})")
    if np.any(np.diff(launch) <= 0):
        raise ValueError(f"episode {i}: launch_steps {launch.tolist()} must be strictly increasing")
    if k_len and (delays.min() < 0 or delays.max() > horizon):
        raise ValueError(f"episode {i}: delays {delays.tolist()} must lie in [0, H={horizon}]")
    if not np.array_equal(switch, launch + delays):
        raise ValueError(
            f"episode {i}: switch_steps {switch.tolist()} != launch_steps + delays "
            f"{(launch + delays).tolist()}"
        )
    if not isinstance(ep.success, (bool, np.bool_)):
        raise ValueError(f"episode {i}: success must be a bool, got {type(ep.success).__name__}")
    return dict(
        acts=acts, chunks=chunks, delay_actions=delay_actions, jerk=jerk, handoff=handoff,
        launch=launch, delays=delays, switch=switch, success=bool(ep.success),
        T=t_len, K=k_len, H=horizon, d_a=d_a,
    )


def _metadata_strings(metadata: Mapping[str, Any]) -> dict[str, str]:
    out = {}
    for key, value in metadata.items():
        if not isinstance(key, str):
            raise ValueError(f"metadata key {key!r} must be a str")
        if not isinstance(value, (str, int, float, np.integer, np.floating)):
            raise ValueError(f"metadata[{key!r}] = {value!r} must be str, int or float")
        out[key] = str(value)
    return out


# --------------------------------------------------------------------------- JSON


def _num(x: float) -> float | None:
    return x if math.isfinite(x) else None


def _json_list(a: np.ndarray) -> Any:
    """Nested list of floats; non-finite entries become null (JSON has no NaN)."""
    if np.isfinite(a).all():
        return a.tolist()
    return _nulls(a.tolist())


def _nulls(x: Any) -> Any:
    if isinstance(x, list):
        return [_nulls(v) for v in x]
    return _num(x)


_NUM = {"type": ["number", "null"]}
_INT = {"type": "integer"}


def _obj(title: str, props: dict) -> bytes:
    schema = {"title": title, "type": "object", "properties": props, "required": list(props)}
    return json.dumps(schema).encode()


def _schemas(d_a: int) -> dict[str, tuple[str, bytes]]:
    vec = {"type": "array", "items": _NUM}
    mat = {"type": "array", "items": vec}
    scalars = {f"a{j}": _NUM for j in range(d_a)}
    return {
        "action": ("acnet.ExecutedAction", _obj("acnet.ExecutedAction",
                   {"step": _INT, "chunk_index": _INT, "action": vec, **scalars})),
        "chunk": ("acnet.Chunk", _obj("acnet.Chunk",
                  {"step": _INT, "chunk_index": _INT, "delay": _INT, "switch_step": _INT,
                   "chunk": mat})),
        "delay_action": ("acnet.DelayAction", _obj("acnet.DelayAction",
                         {"step": _INT, "chunk_index": _INT, "d": _INT, "actions": mat})),
        "switch": ("acnet.ChunkSwitch", _obj("acnet.ChunkSwitch",
                   {"step": _INT, "chunk_index": _INT, "handoff_jump": _NUM})),
        "jerk": ("acnet.Jerk", _obj("acnet.Jerk", {"step": _INT, "jerk": _NUM})),
    }


def _episode_messages(ep: dict) -> list[tuple[int, str, dict]]:
    """(step, topic suffix, message) for one validated episode."""
    msgs = []
    # Chunk executing at step t: last chunk whose switch step is <= t (-1 before the first one).
    active = np.searchsorted(ep["switch"], np.arange(ep["T"]), side="right") - 1
    for t in range(ep["T"]):
        action = _json_list(ep["acts"][t])
        msg = {"step": t, "chunk_index": int(active[t]), "action": action}
        msg.update({f"a{j}": v for j, v in enumerate(action)})
        msgs.append((t, "action", msg))
    for k in range(ep["K"]):
        t0, d, sw = int(ep["launch"][k]), int(ep["delays"][k]), int(ep["switch"][k])
        msgs.append((t0, "chunk", {"step": t0, "chunk_index": k, "delay": d, "switch_step": sw,
                                   "chunk": _json_list(ep["chunks"][k])}))
        msgs.append((t0, "delay_action", {"step": t0, "chunk_index": k, "d": d,
                                          "actions": _json_list(ep["delay_actions"][k, :d])}))
        if sw < ep["T"]:
            msgs.append((sw, "switch", {"step": sw, "chunk_index": k,
                                        "handoff_jump": _num(float(ep["handoff"][k]))}))
    for t, j in enumerate(ep["jerk"].tolist()):
        msgs.append((t, "jerk", {"step": t, "jerk": _num(j)}))
    return msgs


# --------------------------------------------------------------------------- write / read


def write_mcap(
    path: str | os.PathLike,
    episodes: Sequence[EpisodeTrace],
    metadata: Mapping[str, str | int | float],
    dt: float = 0.05,
) -> pathlib.Path:
    """Writes `episodes` to an MCAP file at `path` atomically; returns the path."""
    if not (isinstance(dt, (int, float)) and math.isfinite(dt) and dt > 0):
        raise ValueError(f"dt must be a positive finite number, got {dt!r}")
    if len(episodes) == 0:
        raise ValueError("episodes is empty; nothing to write")
    eps = [_validate(i, ep) for i, ep in enumerate(episodes)]
    for i, ep in enumerate(eps):  # one file is one run: schemas are shared across episodes
        if (ep["d_a"], ep["H"]) != (eps[0]["d_a"], eps[0]["H"]):
            raise ValueError(
                f"episode {i}: (d_a, H) = {(ep['d_a'], ep['H'])} differs from episode 0's "
                f"{(eps[0]['d_a'], eps[0]['H'])}"
            )
    meta = _metadata_strings(metadata)
    ep_meta = {"dt": repr(float(dt)), "num_episodes": str(len(eps))}
    for i, ep in enumerate(eps):
        ep_meta.update({f"ep{i}.T": str(ep["T"]), f"ep{i}.K": str(ep["K"]),
                        f"ep{i}.success": str(ep["success"]).lower()})

    path = pathlib.Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_file.atomic_open(path, "wb") as f:
        _write(f, eps, meta, ep_meta, dt)
    return path


def _write(f, eps: list[dict], meta: dict, ep_meta: dict, dt: float) -> None:
    writer = Writer(f, compression=_COMPRESSION)
    writer.start()
    schema_ids = {
        suffix: writer.register_schema(name=name, encoding=SchemaEncoding.JSONSchema, data=data)
        for suffix, (name, data) in _schemas(eps[0]["d_a"]).items()
    }
    records = []  # (log_time, order, channel_id, payload); sorted so the file is in log-time order
    for i, ep in enumerate(eps):
        channels = {
            suffix: writer.register_channel(
                topic=f"/ep{i}/{suffix}", message_encoding=MessageEncoding.JSON,
                schema_id=schema_ids[suffix])
            for suffix in TOPICS
        }
        for step, suffix, msg in _episode_messages(ep):
            log_time = int(round(step * dt * 1e9))
            payload = json.dumps(msg, allow_nan=False, separators=(",", ":")).encode()
            records.append((log_time, len(records), channels[suffix], payload))
    records.sort()
    sequence: dict[int, int] = {}
    for log_time, _, channel_id, payload in records:
        seq = sequence.get(channel_id, 0)
        sequence[channel_id] = seq + 1
        writer.add_message(channel_id=channel_id, log_time=log_time, data=payload,
                           publish_time=log_time, sequence=seq)
    writer.add_metadata(METADATA_NAME, meta)
    writer.add_metadata(EPISODES_METADATA_NAME, ep_meta)
    writer.finish()


def read_summary(path: str | os.PathLike) -> dict:
    """{"message_counts": {topic: n}, "schemas": {topic: schema name}, "metadata": {...},
    "episodes": {...}} read from the file's summary section (counted by a scan if it has none)."""
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        if summary is None:
            raise ValueError(f"{path}: MCAP file has no summary section")
        counts = {ch.topic: 0 for ch in summary.channels.values()}
        if summary.statistics is not None:
            for cid, n in summary.statistics.channel_message_counts.items():
                counts[summary.channels[cid].topic] = n
        else:  # pragma: no cover - our writer always writes statistics
            for _, channel, _ in reader.iter_messages(log_time_order=False):
                counts[channel.topic] += 1
        schemas = {
            ch.topic: summary.schemas[ch.schema_id].name if ch.schema_id else ""
            for ch in summary.channels.values()
        }
        records = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
    return {
        "message_counts": counts,
        "schemas": schemas,
        "metadata": records.get(METADATA_NAME, {}),
        "episodes": records.get(EPISODES_METADATA_NAME, {}),
    }


if __name__ == "__main__":  # CLI check: python -m acnet_jax.mcap_log FILE.mcap
    import sys

    for p in sys.argv[1:]:
        print(json.dumps({"path": p, **read_summary(p)}, indent=2, sort_keys=True))
