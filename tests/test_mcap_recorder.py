"""``--record FILE.mcap``: the export's channels written live, by a writer process that
never holds up the flight path, and a file that opens however the run ended."""

from __future__ import annotations

import io
import signal
import sys
import time
from pathlib import Path

import pytest
from mcap.exceptions import McapError
from mcap.reader import NonSeekingReader, make_reader

from doa_daemon.cli import main
from doa_daemon.config import Config
from doa_daemon.core import Core
from doa_daemon.evaluation.export import export_mcap
from doa_daemon.mcap_recorder import FLUSH_PERIOD_S, McapRecorder
from doa_daemon.replay import iter_frame_chunks, replay
from doa_daemon.sim.sample import SAMPLE_PATH
from test_export import SCHEMAS

WAIT_S = 30.0      # a bound against hanging, not a speed requirement


def _messages(path: Path) -> tuple[dict[str, str], dict[str, list[tuple[int, bytes]]]]:
    """(topic -> schema, topic -> [(log_time, data)]) of a finished MCAP file."""
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        schemas = {ch.topic: summary.schemas[ch.schema_id].name
                   for ch in summary.channels.values()}
        per_topic: dict[str, list[tuple[int, bytes]]] = {t: [] for t in schemas}
        for _, channel, message in reader.iter_messages(log_time_order=False):
            per_topic[channel.topic].append((message.log_time, bytes(message.data)))
    return schemas, per_topic


def _streamed(path: Path) -> tuple[int, bool]:
    """(messages a streaming reader gets out of ``path``, whether it reached the end)."""
    n = 0
    with open(path, "rb") as f:
        try:
            for _ in NonSeekingReader(f).iter_messages(log_time_order=False):
                n += 1
        except (McapError, EOFError, ValueError):
            return n, False
    return n, True


def test_a_replay_recorded_as_mcap_is_the_export_of_its_own_recording(tmp_path) -> None:
    """FILE.mcap holds the export's channels, message for message: the export of the
    msgpack recording written beside it (FILE.rec) is the same file's content."""
    out = io.StringIO()
    result = replay(Config(), SAMPLE_PATH, record_dir=str(tmp_path / "f.mcap"), out=out,
                    quiet=True)
    assert (tmp_path / "f.rec").is_file() and "MCAP written:" in out.getvalue()
    export_mcap(tmp_path / "f.rec", tmp_path / "exported.mcap")
    live_schemas, live = _messages(tmp_path / "f.mcap")
    exported_schemas, exported = _messages(tmp_path / "exported.mcap")
    assert live_schemas == exported_schemas == SCHEMAS
    assert live == exported
    assert result.frames == 200 and result.coasts == 0
    for topic in ("/radar/points/static", "/radar/points/dynamic", "/detection/candidates",
                  "/vehicle/pose", "/tf", "/tracking/tracks", "/avoidance/command",
                  "/avoidance/manoeuvre"):
        assert len(live[topic]) == result.frames, topic
    assert len(live["/tracking/odometry"]) > 0
    assert len(live["/avoidance/events"]) >= result.triggers >= 1


def test_a_write_error_stops_only_the_mcap_recording(tmp_path) -> None:
    """A full disk (/dev/full behind FILE.mcap) ends the MCAP recording with its
    reason; the run goes on, its msgpack recording too, every decision as before."""
    full = tmp_path / "full.mcap"
    full.symlink_to("/dev/full")
    out = io.StringIO()
    result = replay(Config(), SAMPLE_PATH, record_dir=str(full), out=out, quiet=True)
    text = out.getvalue()
    assert "MCAP recording failed: No space left on device (errno 28)" in text, text
    clean = replay(Config(), SAMPLE_PATH, out=io.StringIO(), quiet=True)
    assert result.frames == clean.frames == 200
    assert result.decisions == clean.decisions
    again = replay(Config(), tmp_path / "full.rec", out=io.StringIO(), quiet=True)
    assert again.compared == 200 and again.mismatches == 0


def _core_with_mcap(path: Path) -> tuple[Core, McapRecorder]:
    cfg = Config()
    mcap = McapRecorder.for_config(path, cfg, time.time())
    core = Core(cfg, live_clock=False, mcap=mcap)
    core.set_ego(1, cfg.daemon.replay_hover_ned_m, (0.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0))
    return core, mcap


def test_a_killed_writer_leaves_a_file_read_up_to_its_last_chunk(tmp_path) -> None:
    """No summary, no footer: the chunks completed before the kill (at least every
    FLUSH_PERIOD_S) still read with a streaming reader."""
    path = tmp_path / "killed.mcap"
    core, mcap = _core_with_mcap(path)
    chunks = list(iter_frame_chunks(SAMPLE_PATH))
    for k, chunk in enumerate(chunks[:100]):
        core.feed(chunk, 1_000_000_000 + 10_000_000 * k)
    time.sleep(FLUSH_PERIOD_S * 1.2)
    core.feed(chunks[100], 2_010_000_000)       # the writer's next read completes a chunk
    deadline = time.monotonic() + WAIT_S
    while _streamed(path)[0] < 8 * 101 and time.monotonic() < deadline:
        time.sleep(0.05)
    mcap.proc.send_signal(signal.SIGKILL)
    mcap.proc.wait(WAIT_S)
    with open(path, "rb") as f, pytest.raises(McapError):
        make_reader(f).get_summary()                 # not finished
    n, whole = _streamed(path)
    assert not whole and n >= 8 * 101     # pose, tf, 2 clouds, boxes, tracks, command, arrow
    core.feed(chunks[101], 2_020_000_000)            # the flight path never notices
    mcap.close()
    assert mcap.failed == "the MCAP writer was killed (SIGKILL)"
    assert mcap.steps_dropped >= 1 and core.frames == 102


def test_a_writer_gone_is_a_failure_said_once_and_the_core_runs_on(tmp_path) -> None:
    errors: list[str] = []
    cfg = Config()
    mcap = McapRecorder.for_config(tmp_path / "x.mcap", cfg, time.time(),
                                   on_error=errors.append)
    core = Core(cfg, live_clock=False, mcap=mcap)
    core.set_ego(1, cfg.daemon.replay_hover_ned_m, (0.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0))
    mcap.proc.kill()
    mcap.proc.wait(WAIT_S)
    for k, chunk in enumerate(iter_frame_chunks(SAMPLE_PATH)):
        core.feed(chunk, 1_000_000_000 + 10_000_000 * k)
    mcap.close()
    assert core.frames == 200
    assert errors == ["the MCAP writer was killed (SIGKILL)"]
    assert mcap.steps + mcap.steps_dropped == 200 and mcap.steps_dropped > 0


def test_the_writer_leaves_the_flight_path_s_priority(tmp_path) -> None:
    """The writer runs SCHED_OTHER at WRITER_NICE, whatever its parent runs under."""
    import os

    from doa_daemon.mcap_recorder import WRITER_NICE

    mcap = McapRecorder(tmp_path / "x.mcap", time.time(), 0.01, 0.5)
    deadline = time.monotonic() + WAIT_S
    while (os.getpriority(os.PRIO_PROCESS, mcap.proc.pid) != WRITER_NICE
           and time.monotonic() < deadline):
        time.sleep(0.02)
    assert os.getpriority(os.PRIO_PROCESS, mcap.proc.pid) == WRITER_NICE
    assert os.sched_getscheduler(mcap.proc.pid) == os.SCHED_OTHER
    mcap.close()
    assert mcap.failed is None and mcap.messages == 0


def test_without_the_extra_record_mcap_fails_before_anything_runs(tmp_path, capsys,
                                                                  monkeypatch) -> None:
    monkeypatch.setitem(sys.modules, "foxglove", None)     # import foxglove fails
    code = main(["--replay", str(SAMPLE_PATH), "--record", str(tmp_path / "f.mcap")])
    err = capsys.readouterr().err
    assert code == 2
    assert "--record FILE.mcap needs foxglove-sdk: pip install 'doa-daemon[foxglove]'" in err
    assert not list(tmp_path.iterdir())


def test_record_mcap_never_writes_over_a_flight(tmp_path, capsys) -> None:
    (tmp_path / "f.rec").write_bytes(b"")
    code = main(["--replay", str(SAMPLE_PATH), "--record", str(tmp_path / "f.mcap")])
    assert code == 2
    assert "f.rec: --record: exists" in capsys.readouterr().err


def test_record_dir_in_the_configuration_is_a_directory(tmp_path) -> None:
    from doa_daemon.config import config_from_mapping
    from doa_daemon.errors import ConfigError

    with pytest.raises(ConfigError, match="record_dir.*a directory, not an MCAP file"):
        config_from_mapping({"daemon": {"record_dir": str(tmp_path / "f.mcap")}}, "t")


# -- the service ------------------------------------------------------------------------
from test_daemon import _throws  # noqa: E402
from test_faults import ACCEL, _full_filesystem, _warm_cache, rig  # noqa: E402, F401


def test_the_service_records_mcap_live(rig, tmp_path) -> None:
    """`doa-daemon --record FILE.mcap` on a throw: FILE.mcap opens with the mcap reader,
    holds the export's channels, one point cloud pair per frame, one pose per step, and
    is the export of FILE.rec beside it."""
    path = tmp_path / "flight.mcap"
    r = rig(args=("--record", str(path)))
    r.radar.play(_throws(1)).result()
    r.wait_frames(200)
    stopped = r.check(0.5)
    (closed,) = r.daemon.events("mcap_recording_closed")
    assert not r.daemon.events("recording_failed")
    schemas, live = _messages(path)
    assert schemas == SCHEMAS
    steps = stopped["frames"] + r.daemon.events("latency")[-1].get("coasts", 0)
    counts = {t: len(v) for t, v in live.items()}
    said = f"{closed}, {stopped}, {counts}"
    assert closed["steps"] + closed["steps_dropped"] >= stopped["frames"], said
    assert counts["/vehicle/pose"] == closed["steps"], said
    if closed["steps_dropped"] == 0:
        assert counts["/radar/points/static"] == stopped["frames"], said
        assert counts["/vehicle/pose"] >= steps, said
        export_mcap(tmp_path / "flight.rec", tmp_path / "exported.mcap")
        exported = _messages(tmp_path / "exported.mcap")[1]
        assert {t: len(v) for t, v in exported.items()} == counts, said
        assert exported == live, said
    assert closed["messages"] == sum(counts.values()), said


def test_a_full_disk_stops_the_mcap_recording_never_the_stream(rig, tmp_path) -> None:
    with _full_filesystem(tmp_path / "rec") as mounted:
        prefix = () if mounted else ("prlimit", f"--fsize={192 * 1024}")
        r = rig(args=("--record", str(tmp_path / "rec" / "flight.mcap")), prefix=prefix)
        t0 = time.time_ns()
        r.radar.play(_throws(3)).result()
        r.daemon.wait_for("recording_failed", WAIT_S, count=2)
        (failed,) = [e for e in r.daemon.events("recording_failed")
                     if e.get("format") == "mcap"]
        assert ("No space left" if mounted else "File too large") in failed["reason"]
        r.wait_for_setpoint(ACCEL, since_ns=t0)   # evasion despite the full disk
        r.wait_frames(600)
        stopped = r.check(0.5)
    assert stopped["frames"] == 600


def test_a_killed_service_leaves_a_finished_mcap(rig, tmp_path) -> None:
    """SIGKILL: the daemon cannot close anything; its writer sees the pipe end and
    finishes the file (summary, footer)."""
    path = tmp_path / "flight.mcap"
    r = rig(args=("--record", str(path)))
    r.radar.play(_throws(1)).result()
    r.wait_frames(200)
    r.daemon.proc.send_signal(signal.SIGKILL)
    r.daemon.proc.wait(WAIT_S)
    r.closed = True
    deadline = time.monotonic() + WAIT_S
    while time.monotonic() < deadline:
        try:
            schemas, live = _messages(path)
            break
        except McapError:
            time.sleep(0.1)
    else:
        raise AssertionError(f"{path} was not finished within {WAIT_S} s")
    assert schemas == SCHEMAS and len(live["/radar/points/static"]) >= 190
