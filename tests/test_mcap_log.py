"""MCAP trace writer: read the file back with the mcap reader and check topics, schemas, counts, values."""

import dataclasses
import json

import numpy as np
import pytest
from mcap.reader import make_reader

from acnet_jax.mcap_log import EpisodeTrace, read_summary, write_mcap

DT = 0.05
D_A, H = 3, 5


def _episode(rng, t_len, e, delays, success):
    """A consistent synthetic trace: chunks launched every e steps, switch = launch + delay."""
    delays = np.asarray(delays, dtype=np.int32)
    k_len = len(delays)
    launch = np.arange(k_len, dtype=np.int32) * e
    acts = rng.normal(size=(t_len, D_A)).astype(np.float32)
    jerk = np.abs(acts[2:] - 2 * acts[1:-1] + acts[:-2]).mean(axis=1)
    handoff = rng.uniform(size=k_len)
    handoff[0] = np.nan  # nothing executed before chunk 0: must come out as JSON null
    return EpisodeTrace(
        executed_actions=acts,
        chunks=rng.normal(size=(k_len, H, D_A)).astype(np.float32),
        launch_steps=launch,
        delays=delays,
        delay_actions=rng.normal(size=(k_len, H, D_A)).astype(np.float32),
        switch_steps=launch + delays,
        jerk=jerk,
        handoff_jump=handoff,
        success=success,
    )


@pytest.fixture
def episodes():
    rng = np.random.default_rng(0)
    # ep0: switches at 0, 4, 8, 10 -> the last one is at T and never happened (3 switch messages).
    # ep1: switches at 0, 5, 7 -> 7 == T, so 2 switch messages.
    return [_episode(rng, 10, 3, [0, 1, 2, 1], True), _episode(rng, 7, 3, [0, 2, 1], False)]


META = {"scheme": "acnet", "d": 2, "e": 3, "H": H, "commit": "abc123", "lr": 3e-4}


def _check_schema(value, schema, where):
    """Tiny JSON-schema check (type/properties/required/items): enough to catch drift."""
    types = schema["type"] if isinstance(schema["type"], list) else [schema["type"]]
    ok = {
        "object": isinstance(value, dict),
        "array": isinstance(value, list),
        "integer": isinstance(value, int) and not isinstance(value, bool),
        "number": isinstance(value, (int, float)) and not isinstance(value, bool),
        "null": value is None,
    }
    assert any(ok[t] for t in types), f"{where}: {value!r} is not {types}"
    if isinstance(value, dict):
        assert set(value) == set(schema["properties"]) == set(schema["required"]), where
        for key, v in value.items():
            _check_schema(v, schema["properties"][key], f"{where}.{key}")
    if isinstance(value, list):
        for j, v in enumerate(value):
            _check_schema(v, schema["items"], f"{where}[{j}]")


def _read(path):
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        in_file_order = [(c.topic, m.log_time) for _, c, m in reader.iter_messages(log_time_order=False)]
        msgs = {}
        for schema, channel, message in reader.iter_messages():
            msgs.setdefault(channel.topic, []).append((schema, channel, message))
        metadata = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
    return summary, in_file_order, msgs, metadata


def test_round_trip(tmp_path, episodes):
    path = write_mcap(tmp_path / "run.mcap", episodes, META, dt=DT)
    assert path == tmp_path / "run.mcap"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run.mcap"]  # no temp file left behind
    summary, in_file_order, msgs, metadata = _read(path)

    suffixes = ["action", "chunk", "delay_action", "switch", "jerk"]
    topics = {f"/ep{i}/{s}" for i in range(2) for s in suffixes}
    assert {c.topic for c in summary.channels.values()} == topics
    assert summary.chunk_indexes and len(summary.metadata_indexes) == 2  # seekable index
    names = {"action": "acnet.ExecutedAction", "chunk": "acnet.Chunk",
             "delay_action": "acnet.DelayAction", "switch": "acnet.ChunkSwitch", "jerk": "acnet.Jerk"}
    for ch in summary.channels.values():
        schema = summary.schemas[ch.schema_id]
        assert ch.message_encoding == "json"
        assert schema.encoding == "jsonschema"
        assert schema.name == names[ch.topic.split("/")[2]]
        json.loads(schema.data)  # schema text is valid JSON

    want = {}
    for i, (ep, n_switch) in enumerate(zip(episodes, [3, 2])):
        t_len, k_len = len(ep.executed_actions), len(ep.chunks)
        want.update({f"/ep{i}/action": t_len, f"/ep{i}/chunk": k_len, f"/ep{i}/delay_action": k_len,
                     f"/ep{i}/switch": n_switch, f"/ep{i}/jerk": t_len - 2})
    assert {t: len(m) for t, m in msgs.items()} == want
    stats = summary.statistics.channel_message_counts
    assert {summary.channels[c].topic: n for c, n in stats.items()} == want

    # Written in log-time order, every message valid against its channel's schema.
    times = [t for _, t in in_file_order]
    assert times == sorted(times)
    for topic, items in msgs.items():
        for schema, _, message in items:
            _check_schema(json.loads(message.data), json.loads(schema.data), topic)

    ep = episodes[0]
    acts = [json.loads(m.data) for _, _, m in msgs["/ep0/action"]]
    for t in (0, 4, 9):
        assert acts[t]["step"] == t
        assert msgs["/ep0/action"][t][2].log_time == round(t * DT * 1e9)
        np.testing.assert_allclose(acts[t]["action"], ep.executed_actions[t], rtol=1e-6)
        np.testing.assert_allclose([acts[t][f"a{j}"] for j in range(D_A)], ep.executed_actions[t],
                                   rtol=1e-6)
    # Switches at 0, 4, 8: step 3 still runs chunk 0, step 4 chunk 1, step 9 chunk 2.
    assert [acts[t]["chunk_index"] for t in (0, 3, 4, 7, 8, 9)] == [0, 0, 1, 1, 2, 2]

    chunk2 = json.loads(msgs["/ep0/chunk"][2][2].data)
    assert msgs["/ep0/chunk"][2][2].log_time == round(6 * DT * 1e9)
    assert (chunk2["step"], chunk2["chunk_index"], chunk2["delay"], chunk2["switch_step"]) == (6, 2, 2, 8)
    np.testing.assert_allclose(chunk2["chunk"], ep.chunks[2], rtol=1e-6)

    delay2 = json.loads(msgs["/ep0/delay_action"][2][2].data)
    assert (delay2["step"], delay2["d"]) == (6, 2)
    np.testing.assert_allclose(delay2["actions"], ep.delay_actions[2, :2], rtol=1e-6)
    assert json.loads(msgs["/ep0/delay_action"][0][2].data)["actions"] == []  # d = 0

    switches = [json.loads(m.data) for _, _, m in msgs["/ep0/switch"]]
    assert [(s["step"], s["chunk_index"]) for s in switches] == [(0, 0), (4, 1), (8, 2)]
    assert switches[0]["handoff_jump"] is None  # NaN -> null
    assert switches[1]["handoff_jump"] == pytest.approx(ep.handoff_jump[1])

    jerk = [json.loads(m.data) for _, _, m in msgs["/ep1/jerk"]]
    np.testing.assert_allclose([j["jerk"] for j in jerk], episodes[1].jerk, rtol=1e-6)
    assert [j["step"] for j in jerk] == list(range(5))

    assert metadata["acnet"] == {k: str(v) for k, v in META.items()}
    assert metadata["acnet.episodes"] == {
        "dt": "0.05", "num_episodes": "2", "ep0.T": "10", "ep0.K": "4", "ep0.success": "true",
        "ep1.T": "7", "ep1.K": "3", "ep1.success": "false"}

    s = read_summary(path)
    assert s["message_counts"] == want
    assert s["schemas"]["/ep1/switch"] == "acnet.ChunkSwitch"
    assert s["metadata"] == metadata["acnet"]
    assert s["episodes"]["ep1.T"] == "7"


def test_bad_shapes_raise_and_leave_existing_file(tmp_path, episodes):
    path = tmp_path / "run.mcap"
    write_mcap(path, episodes[:1], META)
    before = path.read_bytes()

    bad_chunks = dataclasses.replace(episodes[1], chunks=np.zeros((3, H, D_A + 1)))
    with pytest.raises(ValueError, match=r"episode 1: chunks has shape \(3, 5, 4\)"):
        write_mcap(path, [episodes[0], bad_chunks], META)
    bad_jerk = dataclasses.replace(episodes[0], jerk=np.zeros(10))
    with pytest.raises(ValueError, match=r"jerk has shape \(10,\), expected \(8,\)"):
        write_mcap(path, [bad_jerk], META)
    bad_delay = dataclasses.replace(episodes[0], delay_actions=np.zeros((4, H - 1, D_A)))
    with pytest.raises(ValueError, match="delay_actions has shape"):
        write_mcap(path, [bad_delay], META)
    bad_launch = dataclasses.replace(episodes[0], launch_steps=np.array([0, 3, 6]))
    with pytest.raises(ValueError, match=r"launch_steps has shape \(3,\)"):
        write_mcap(path, [bad_launch], META)
    bad_switch = dataclasses.replace(episodes[0], switch_steps=np.array([0, 3, 6, 9]))
    with pytest.raises(ValueError, match="switch_steps"):
        write_mcap(path, [bad_switch], META)
    with pytest.raises(ValueError, match="metadata"):
        write_mcap(path, episodes, {"scheme": ["acnet"]})

    assert path.read_bytes() == before  # failed writes touch neither the old file nor leave temps
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run.mcap"]


def test_failed_replace_removes_temp(tmp_path, episodes):
    target = tmp_path / "taken"
    target.mkdir()  # os.replace onto a non-empty directory fails after the temp file is written
    (target / "x").write_text("keep")
    with pytest.raises(OSError):
        write_mcap(target, episodes, META)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["taken"]
    assert (target / "x").read_text() == "keep"
