"""MCAP recordings at the file level: write, read in order, truncation, corruption, recover."""

import json

import pytest
from mcap.reader import make_reader

from pcsa_link.io import (
    McapRecorder,
    RecordingError,
    read_recording,
    recording_metadata,
    recording_summary,
    recover_recording,
)

SCHEMA = {"type": "object", "properties": {"seq": {"type": "integer"}}}


def write(path, n, flush_every=100, chunk_size=4096):
    recorder = McapRecorder(path, chunk_size=chunk_size, metadata={"run": {"seed": "3"}})
    for i in range(n):
        topic = "pcsa/r1/robot/odom" if i % 3 else "pcsa/r1/robot/scan"
        recorder.write(topic, "pcsa.Test", SCHEMA, json.dumps({"seq": i}).encode(), 1000 + i, 5 + i)
        if flush_every and (i + 1) % flush_every == 0:
            recorder.flush()
    recorder.close()
    return path


def test_messages_come_back_in_write_order_with_times_schemas_and_metadata(tmp_path):
    path = write(tmp_path / "a.mcap", 1000)
    messages = list(read_recording(path))
    assert [json.loads(m.data)["seq"] for m in messages] == list(range(1000))
    assert messages[4].log_time == 1004 and messages[4].publish_time == 9
    assert {m.schema_name for m in messages} == {"pcsa.Test"}
    assert recording_metadata(path)["run"] == {"seed": "3"}
    summary = recording_summary(path)
    assert summary["messages"] == 1000
    assert summary["topics"] == {"pcsa/r1/robot/odom": 666, "pcsa/r1/robot/scan": 334}
    odom = [m.sequence for m in messages if m.topic.endswith("odom")]
    assert odom == list(range(666))  # MCAP sequence counts per channel


def test_the_plain_mcap_reader_opens_it(tmp_path):
    path = write(tmp_path / "a.mcap", 50)
    with path.open("rb") as f:
        reader = make_reader(f)
        rows = list(reader.iter_messages())
        assert len(rows) == 50
        schema, channel, _ = rows[0]
        assert schema.encoding == "jsonschema" and channel.message_encoding == "json"
        assert json.loads(schema.data) == SCHEMA


@pytest.mark.parametrize("keep", [0.3, 0.6, 0.95])
def test_a_truncated_file_gives_a_clear_error_and_recover_keeps_every_complete_chunk(
    tmp_path, keep
):
    path = write(tmp_path / "a.mcap", 2000, flush_every=100)
    data = path.read_bytes()
    broken = tmp_path / "broken.mcap"
    broken.write_bytes(data[: int(len(data) * keep)])
    with pytest.raises(RecordingError, match="pcsa-link recover"):
        list(read_recording(broken))
    fixed = tmp_path / "fixed.mcap"
    report = recover_recording(broken, fixed)
    assert not report.complete and report.error is not None
    seqs = [json.loads(m.data)["seq"] for m in read_recording(fixed)]
    assert seqs == list(range(len(seqs)))  # a prefix, nothing out of order
    assert report.kept == len(seqs) > 0
    # at most the chunk being written when the file was cut is lost: flushes every 100
    assert len(seqs) >= int(2000 * keep) - 400
    assert recording_metadata(fixed)["run"] == {"seed": "3"}


def test_a_corrupted_chunk_is_reported_and_recover_keeps_what_comes_before(tmp_path):
    path = write(tmp_path / "a.mcap", 2000, flush_every=100, chunk_size=1 << 20)
    with path.open("rb") as f:
        chunk = make_reader(f).get_summary().chunk_indexes[10]  # the 11th of 20 chunks
    data = bytearray(path.read_bytes())
    middle = chunk.chunk_start_offset + chunk.chunk_length // 2
    data[middle : middle + 64] = b"\xff" * 64
    broken = tmp_path / "corrupt.mcap"
    broken.write_bytes(bytes(data))
    with pytest.raises(RecordingError, match="recover"):
        list(read_recording(broken))
    report = recover_recording(broken, tmp_path / "fixed.mcap")
    assert report.kept == 1000  # the ten chunks before the damaged one
    assert "CRCValidationError" in report.error


def test_recover_of_a_complete_file_keeps_everything(tmp_path):
    path = write(tmp_path / "a.mcap", 300)
    report = recover_recording(path, tmp_path / "copy.mcap")
    assert report.complete and report.kept == 300 and report.error is None


def test_not_mcap_and_same_path_are_refused(tmp_path):
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"hello world" * 10)
    with pytest.raises(RecordingError):
        list(read_recording(junk))
    with pytest.raises(RecordingError, match="no readable"):
        recover_recording(junk, tmp_path / "out.mcap")
    with pytest.raises(ValueError, match="other than the input"):
        recover_recording(junk, junk)
    with pytest.raises(RecordingError, match="cannot open"):
        list(read_recording(tmp_path / "missing.mcap"))
