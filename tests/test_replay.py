"""--replay: real captures, the bundled sample, recordings reproduced bit for bit."""

from __future__ import annotations

import io

import msgpack
import pytest

from doa_daemon.cli import main
from doa_daemon.config import Config
from doa_daemon.errors import InputError
from doa_daemon.recording import read_recording
from doa_daemon.replay import replay
from doa_daemon.sim.sample import SAMPLE_PATH


def test_real_capture_runs_to_the_end_with_frame_count_and_latency_table(captures) -> None:
    out = io.StringIO()
    result = replay(Config(), captures / "iwr1843-sdk3.5-oob" / "session-a.bin",
                    frame_period_s=0.1, out=out)
    text = out.getvalue()
    assert result.frames == 178
    assert "178 frames, dropped: truncated 4" in text
    for stage in ("clustering", "candidates", "boxes", "tracker", "trigger", "acbf",
                  "projection", "t_det", "t_avoid", "t_end"):
        assert stage in text
    assert "+track" in text  # people walking in the captured room are tracked


def test_record_then_replay_gives_the_same_commands(tmp_path) -> None:
    out = io.StringIO()
    first = replay(Config(), SAMPLE_PATH, record_dir=str(tmp_path), out=out)
    assert first.triggers >= 1 and "TRIGGER" in out.getvalue()
    (rec,) = tmp_path.glob("*.rec")
    out2 = io.StringIO()
    second = replay(Config(), rec, out=out2)
    assert second.kind == "recording" and second.compared == 200
    assert second.mismatches == 0 and "identical, bit for bit" in out2.getvalue()
    assert second.decisions == first.decisions


def test_a_tampered_recording_is_caught(tmp_path) -> None:
    replay(Config(), SAMPLE_PATH, record_dir=str(tmp_path), out=io.StringIO(), quiet=True)
    (rec,) = tmp_path.glob("*.rec")
    records = list(read_recording(rec))
    header = msgpack.Unpacker(open(rec, "rb"), raw=False).unpack()
    tampered = tmp_path / "tampered.rec"
    with open(tampered, "wb") as f:
        f.write(msgpack.packb(header, use_bin_type=True))
        for r in records:
            if r[0] == "ego":
                r[2][1] += 0.5  # the vehicle "was" half a metre further east
            f.write(msgpack.packb(r, use_bin_type=True))
    result = replay(Config(), tampered, out=io.StringIO())
    assert result.mismatches > 0


def test_cut_recording_replays_up_to_the_cut(tmp_path) -> None:
    replay(Config(), SAMPLE_PATH, record_dir=str(tmp_path), out=io.StringIO(), quiet=True)
    (rec,) = tmp_path.glob("*.rec")
    data = rec.read_bytes()
    rec.write_bytes(data[: len(data) // 2])
    out = io.StringIO()
    result = replay(Config(), rec, out=out)
    assert result.recording_truncated_at is not None and "cut short" in out.getvalue()
    assert 0 < result.frames < 200 and result.mismatches == 0


def test_cli_replay_and_errors(tmp_path, capsys) -> None:
    assert main(["--replay", str(SAMPLE_PATH), "--quiet"]) == 0
    assert "end of capture: 200 frames" in capsys.readouterr().out
    assert main(["--replay", str(tmp_path / "absent.bin")]) == 2
    assert "absent.bin: no such file" in capsys.readouterr().err
    with pytest.raises(InputError):
        replay(Config(), tmp_path)


def test_replay_can_drive_a_vehicle_over_mavlink(tmp_path) -> None:
    import socket

    from doa_daemon.px4.link import MavlinkCodec
    from doa_daemon.px4.messages import TYPE_MASK_ACCELERATION, TYPE_MASK_POSITION

    peer = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    peer.bind(("127.0.0.1", 0))
    peer.settimeout(0.5)
    port = peer.getsockname()[1]
    result = replay(Config(), SAMPLE_PATH, out=io.StringIO(), quiet=True,
                    mavlink=f"udpout:127.0.0.1:{port}")
    codec = MavlinkCodec(1, 1)
    msgs = []
    while True:
        try:
            msgs += codec.decode(peer.recv(4096), datagram=True)
        except TimeoutError:
            break
    peer.close()
    setpoints = [m for m in msgs if m.get_type() == "SET_POSITION_TARGET_LOCAL_NED"]
    assert len(setpoints) == result.frames == 200
    accel = [m for m in setpoints if m.type_mask == TYPE_MASK_ACCELERATION]
    assert accel and all(m.type_mask in (TYPE_MASK_ACCELERATION, TYPE_MASK_POSITION)
                         for m in setpoints)
    assert sum(d[1] for d in result.decisions) == len(accel)   # one per active frame
