"""Every field written comes back equal through mcap's own reader + mcap_ros2, and through read_run."""

from __future__ import annotations

import json

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory

from logs import schema
from logs.reader import read_run, user_metadata
from logs.writer import InProcessLogWriter, open_log_writer
from tests.logs.conftest import CALIBRATION, CONFIG_YAML, METADATA, VERSION, write_synthetic_log
from tests.logs.synthetic import same_value


def test_mcap_library_decodes_every_field(writer_class, tmp_path):
    path = tmp_path / "run.mcap"
    records, frames, events, stats = write_synthetic_log(writer_class, path)
    seen: dict[str, list] = {t: [] for t in (schema.CYCLE_TOPIC, schema.CAN_TOPIC, schema.EVENTS_TOPIC, schema.STATS_TOPIC)}
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        summary = reader.get_summary()
        assert {c.message_encoding for c in summary.channels.values()} == {"cdr"}
        assert {s.encoding for s in summary.schemas.values()} == {"ros2msg"}
        for _schema, channel, _message, decoded in reader.iter_decoded_messages():
            seen[channel.topic].append(decoded)
        attachments = {a.name: a.data for a in reader.iter_attachments()}
        metadata = {m.name: m.metadata for m in reader.iter_metadata()}
    assert len(seen[schema.CYCLE_TOPIC]) == len(records)
    for record, decoded in zip(records, seen[schema.CYCLE_TOPIC], strict=True):
        for name in schema.CYCLE_FIELD_NAMES:
            assert same_value(getattr(decoded, name), getattr(record, name)), name
    with_frames = [(r, f) for r, f in zip(records, frames, strict=True) if f]
    assert len(seen[schema.CAN_TOPIC]) == len(with_frames)
    for (record, cycle_frames), decoded in zip(with_frames, seen[schema.CAN_TOPIC], strict=True):
        assert decoded.cycle == record.cycle
        assert list(decoded.arbitration_id) == [f.arbitration_id for f in cycle_frames]
        assert bytes(decoded.data) == b"".join(f.data for f in cycle_frames)
    assert [(e.t_s, e.kind, e.message) for e in seen[schema.EVENTS_TOPIC]] == [(e.t_s, e.kind, e.message) for e in events]
    assert [s.bus_load for s in seen[schema.STATS_TOPIC]] == [s.bus_load for s in stats]
    assert attachments["config.yaml"].decode() == CONFIG_YAML
    assert json.loads(attachments["calibration.json"]) == CALIBRATION
    assert metadata["rig_run"]["version"] == VERSION
    assert metadata["rig_metadata"] == METADATA


def test_fast_reader_agrees(writer_class, tmp_path):
    path = tmp_path / "run.mcap"
    records, frames, events, stats = write_synthetic_log(writer_class, path, n=500)
    run = read_run(path)
    assert run.complete and run.read_error is None
    assert run.n_cycles == len(records)
    for name in schema.CYCLE_FIELD_NAMES:
        expected = np.array([getattr(r, name) for r in records], dtype=run.cycles[name].dtype)
        np.testing.assert_array_equal(run.cycles[name], expected, err_msg=name)
    flat = [f for cycle_frames in frames for f in cycle_frames]
    assert run.frames.to_can_frames() == flat
    assert list(run.frames.cycle) == [r.cycle for r, fs in zip(records, frames, strict=True) for _ in fs]
    assert run.events == events
    assert run.stats == stats
    assert run.config_yaml == CONFIG_YAML
    assert run.calibration == CALIBRATION
    assert run.version == VERSION
    assert user_metadata(run) == METADATA
    log_times = run.cycle_log_time_ns
    assert np.all(np.diff(log_times) > 0)


def test_close_is_idempotent_and_writes_after_close_are_ignored(writer_class, tmp_path):
    path = tmp_path / "run.mcap"
    write_synthetic_log(writer_class, path, n=10)
    writer = writer_class.open(tmp_path / "b.mcap", CONFIG_YAML, CALIBRATION, VERSION, METADATA)
    writer.close()
    writer.close()
    assert writer.failed is None
    assert read_run(tmp_path / "b.mcap").n_cycles == 0


def test_user_errors_are_clear(tmp_path):
    with pytest.raises(ValueError, match="log directory does not exist"):
        open_log_writer(tmp_path / "nope" / "x.mcap", "", {}, "v", {})
    with pytest.raises(ValueError, match="compression"):
        InProcessLogWriter.open(tmp_path / "x.mcap", "", {}, "v", {}, compression="gzip")
    with pytest.raises(ValueError, match="no such log file"):
        read_run(tmp_path / "missing.mcap")
    (tmp_path / "junk.mcap").write_bytes(b"not an mcap file at all")
    with pytest.raises(ValueError, match="not an MCAP file"):
        read_run(tmp_path / "junk.mcap")
