"""``export --mcap``: the flight opens in Foxglove's own reader with every channel."""

from __future__ import annotations

import io

import pytest
from mcap.reader import make_reader

from doa_daemon.cli import main
from doa_daemon.config import Config
from doa_daemon.evaluation.export import TOPICS, export_mcap
from doa_daemon.evaluation.flight import replay_flight
from doa_daemon.replay import replay
from doa_daemon.sim.sample import SAMPLE_PATH

SCHEMAS = {"/radar/points/static": "foxglove.PointCloud",
           "/radar/points/dynamic": "foxglove.PointCloud",
           "/detection/candidates": "foxglove.SceneUpdate",
           "/tracking/tracks": "foxglove.SceneUpdate",
           "/tracking/odometry": "foxglove.Odometry",
           "/vehicle/pose": "foxglove.PoseInFrame", "/tf": "foxglove.FrameTransform",
           "/avoidance/command": "foxglove.Vector3",
           "/avoidance/manoeuvre": "foxglove.SceneUpdate",
           "/avoidance/events": "foxglove.Log"}


@pytest.fixture(scope="module")
def sample_recording(tmp_path_factory):
    d = tmp_path_factory.mktemp("rec")
    replay(Config(), SAMPLE_PATH, record_dir=str(d), out=io.StringIO(), quiet=True)
    (rec,) = d.glob("*.rec")
    return rec


def test_every_channel_is_in_the_mcap_with_its_schema(sample_recording, tmp_path) -> None:
    out = tmp_path / "flight.mcap"
    counts = export_mcap(sample_recording, out)
    flight = replay_flight(sample_recording)
    with open(out, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        topics = {ch.topic: (summary.schemas[ch.schema_id].name,
                             summary.statistics.channel_message_counts[cid])
                  for cid, ch in summary.channels.items()}
        per_topic: dict[str, int] = {}
        sizes: dict[str, int] = {}
        times = []
        for _, channel, message in reader.iter_messages():
            per_topic[channel.topic] = per_topic.get(channel.topic, 0) + 1
            sizes[channel.topic] = sizes.get(channel.topic, 0) + len(message.data)
            times.append(message.log_time)
    assert set(topics) == set(TOPICS) == set(SCHEMAS)
    assert {t: s for t, (s, _) in topics.items()} == SCHEMAS
    assert {t: n for t, (_, n) in topics.items()} == per_topic == counts
    steps = flight.steps
    for topic in ("/vehicle/pose", "/tf", "/avoidance/command", "/tracking/tracks",
                  "/avoidance/manoeuvre"):
        assert per_topic[topic] == steps == 200
    assert per_topic["/radar/points/static"] == per_topic["/radar/points/dynamic"] == 200
    assert per_topic["/tracking/odometry"] == len(flight.track_step) > 0
    assert per_topic["/avoidance/events"] >= int(flight.triggered.sum()) >= 1
    # every point lands in one of the two clouds: 5 float32 fields a point
    assert sizes["/radar/points/static"] + sizes["/radar/points/dynamic"] > \
        20 * int(flight.n_points.sum())
    assert times == sorted(times)


def test_the_export_command(sample_recording, tmp_path, capsys) -> None:
    out = tmp_path / "f.mcap"
    assert main(["export", str(sample_recording), "--mcap", str(out)]) == 0
    assert "/tracking/odometry" in capsys.readouterr().out and out.stat().st_size > 0
    assert main(["export", str(sample_recording), "--mcap", str(out)]) == 2
    assert "exists (use --force" in capsys.readouterr().err
    assert main(["export", str(tmp_path / "absent.rec"), "--mcap", str(out), "--force"]) == 2
    assert "absent.rec: no such file" in capsys.readouterr().err
