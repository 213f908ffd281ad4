"""--replay: real captures, the bundled sample, recordings reproduced bit for bit."""

from __future__ import annotations

import asyncio
import io

import msgpack
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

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


# ---------------------------------------------------------------- issue 11
def test_a_100_ms_capture_replays_at_100_ms(captures, tmp_path) -> None:
    """Issue 11 item 4: the IWR1843 capture's timeCpuCycles say 100 ms, not 10 ms."""
    out = io.StringIO()
    result = replay(Config(), captures / "iwr1843-sdk3.5-oob" / "clean-15-frames.bin",
                    record_dir=str(tmp_path), out=out, quiet=True)
    assert result.frames == 15 and result.frame_period_s == pytest.approx(0.1, rel=1e-3)
    assert "frame period 100.0 ms (100.0 ms from timeCpuCycles" in out.getvalue()
    assert "radar.frame_period_s is 10 ms" in out.getvalue()
    (rec,) = tmp_path.glob("*.rec")
    times = [r[1] for r in read_recording(rec) if r[0] == "raw"]
    gaps = [b - a for a, b in zip(times, times[1:])]
    assert len(set(gaps)) == 1 and gaps[0] == pytest.approx(100_000_000, rel=1e-4)
    forced = replay(Config(), captures / "iwr1843-sdk3.5-oob" / "clean-15-frames.bin",
                    frame_period_s=0.05, out=io.StringIO(), quiet=True)
    assert forced.frame_period_s == 0.05 and forced.frame_period_source == "--frame-period"


def test_the_lsdk_capture_replays_with_its_points(captures) -> None:
    out = io.StringIO()
    result = replay(Config(), captures / "other-dialects" / "iwrl6432-lsdk5.3-100-frames.bin",
                    out=out, quiet=True)
    assert result.frames == 100 and result.warnings == []
    assert "radar.frame_period_s (the frames carry no timeCpuCycles)" in out.getvalue()


def test_a_capture_without_points_says_so(tmp_path) -> None:
    from doa_daemon.radar_tlv import encode_frame

    path = tmp_path / "no-points.bin"
    path.write_bytes(b"".join(encode_frame("sdk3", i, extra_tlvs=[(2, bytes(64))])
                              for i in range(30)))
    out = io.StringIO()
    result = replay(Config(), path, out=out, quiet=True)
    assert result.frames == 30 and "warning: no point cloud in 30 frames" in out.getvalue()


def test_split_frames_ends_each_read_inside_the_next_magic_word() -> None:
    from doa_daemon.radar_tlv import MAGIC, encode_frame
    from doa_daemon.replay import split_frames

    frames = [encode_frame("sdk3", i, [[0.0, 2.0, 0.0, 0.0]]) for i in range(3)]
    chunks = split_frames(b"junk" + b"".join(frames))
    assert b"".join(chunks) == b"junk" + b"".join(frames)
    assert [len(c) for c in chunks] == [4 + len(frames[0]) + 7, len(frames[1]),
                                        len(frames[2]) - 7]
    assert chunks[0].endswith(MAGIC[:7])


def test_a_malformed_recording_is_an_input_error_not_a_traceback(tmp_path) -> None:
    header = msgpack.packb(["header", 0, "doa-daemon-recording/1", "x", "[radar\n", 0.0])
    bad = tmp_path / "bad-toml.rec"
    bad.write_bytes(header)
    with pytest.raises(InputError, match=r"bad-toml.rec \(byte offset 0\): header record: "
                                         r"its configuration is not valid TOML"):
        replay(Config(), bad, out=io.StringIO())
    header = msgpack.packb(["header", 0, "doa-daemon-recording/1", "x", "", 0.0])
    bad = tmp_path / "bad-ego.rec"
    bad.write_bytes(header + msgpack.packb(["ego", 5, [0.0], [0.0] * 3, [1.0, 0, 0, 0]]))
    assert main(["--replay", str(bad)]) == 2


# ------------------------------- property: valid msgpack, malformed content, never a trace
MSGPACK_VALUES = st.recursive(
    st.none() | st.booleans() | st.integers(-(2 ** 63), 2 ** 64 - 1)
    | st.floats(allow_nan=True, allow_infinity=True) | st.text(max_size=12)
    | st.binary(max_size=40),
    lambda children: st.lists(children, max_size=5)
    | st.dictionaries(st.text(max_size=4), children, max_size=3),
    max_leaves=8)
KINDS = ("raw", "ego", "coast", "anchor", "decision", "tracks", "latency", "event", "header")
TOML_TEXTS = st.sampled_from((
    "[radar]\nmax_points = 'many'\n", "[radar\n", "radar = 3\n", "[radar]\nmax_points = -1\n",
    "[nowhere]\nx = 1\n", "[radar]\nframe_period_s = 1e400\n", "[detection]\neps_m = [1]\n",
    "[mounting]\nrotation_body_from_radar = [[1, 0], [0, 1]]\n", "", "\x00"))


@pytest.fixture(scope="module")
def tiny_recording() -> list:
    """A small real recording's records (header first): 40 frames of the sample throw."""
    from doa_daemon.config import to_toml
    from doa_daemon.replay import split_frames

    chunks = split_frames(SAMPLE_PATH.read_bytes())[:40]
    records: list = [["header", 0, "doa-daemon-recording/1", "0.1.0", to_toml(Config()), 0.0],
                     ["ego", 1_000_000_000, [0.0, 0.0, -1.5], [0.0, 0.0, 0.0],
                      [1.0, 0.0, 0.0, 0.0]], ["anchor", 1_000_000_001]]
    for k, c in enumerate(chunks):
        t = 1_010_000_000 + k * 10_000_000
        records += [["raw", t, c], ["decision", t, k, [0.0, 0.0, 0.0], False, False, 0.0, 0.0,
                                    False, -1], ["latency", t, [1, 2, 3], -1]]
    records += [["coast", 1_500_000_000], ["tracks", 1_500_000_000, [[1, 1.0, 2.0, 3.0, 0.0,
                                                                       0.0, 0.0]]],
                ["event", 1_500_000_000, "trigger", "obstacle 1"]]
    return records


@st.composite
def mutated(draw, records: list) -> list:
    import copy

    out = copy.deepcopy(records)
    for _ in range(draw(st.integers(1, 3))):
        i = draw(st.integers(0, len(out) - 1))
        rec = out[i]
        op = draw(st.sampled_from(("field", "delete", "append", "kind", "whole", "toml",
                                   "time")))
        if op == "whole":
            out[i] = draw(MSGPACK_VALUES)
        elif not isinstance(rec, list) or not rec:
            continue
        elif op == "field":
            rec[draw(st.integers(0, len(rec) - 1))] = draw(MSGPACK_VALUES)
        elif op == "delete":
            del rec[draw(st.integers(0, len(rec) - 1))]
        elif op == "append":
            rec.append(draw(MSGPACK_VALUES))
        elif op == "kind":
            rec[0] = draw(st.sampled_from(KINDS))
        elif op == "toml":
            if isinstance(out[0], list) and len(out[0]) > 4:
                out[0][4] = draw(TOML_TEXTS)
        elif len(rec) > 1:
            rec[1] = draw(st.sampled_from((0, -5, 2 ** 63, 2 ** 64 - 1, 1.5, 10 ** 12)))
    return out


@settings(max_examples=300, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
@given(data=st.data())
def test_a_malformed_recording_never_ends_in_a_traceback(tiny_recording, tmp_path_factory,
                                                         data) -> None:
    """Issue 10 item 8: TOMLDecodeError, IndexError, TypeError, AttributeError and
    ValueError came out of --replay for 40 of 5,000 such mutations."""
    from doa_daemon.capture import summarise
    from doa_daemon.errors import DoaError
    from doa_daemon.evaluation.flight import replay_flight

    records = data.draw(mutated(tiny_recording))
    path = tmp_path_factory.mktemp("mut") / "m.rec"
    path.write_bytes(b"".join(msgpack.packb(r, use_bin_type=True) for r in records))
    for run in (lambda: replay(Config(), path, out=io.StringIO(), quiet=True),
                lambda: summarise(path), lambda: replay_flight(path)):  # evaluate, export
        try:
            run()
        except DoaError as exc:
            assert str(path) in str(exc)


# ------------------------------------------------------------------- Ctrl-C, output
class _CancelledAt:
    """The two calls of the frame path the replay loop makes; at frame ``n`` it does
    what asyncio.run does on Ctrl-C: it cancels the replay's task."""

    def __init__(self, n: int) -> None:
        self.n = n
        self.fed = 0

    def set_ego(self, *args) -> None:
        pass

    def feed(self, chunk: bytes, t_ns: int) -> None:
        self.fed += 1
        if self.fed == self.n:
            asyncio.current_task().cancel()

    def flush(self, t_ns: int) -> None:
        pass


@pytest.mark.parametrize("speed", [0.0, 1.0])
def test_ctrl_c_stops_an_unpaced_or_late_replay_within_a_few_frames(speed) -> None:
    """Unpaced (speed 0), or paced but behind its schedule (a 1 us frame period), the
    loop never had to sleep: a Ctrl-C waited for the end of the whole input."""
    from doa_daemon import replay as rp

    core = _CancelledAt(100)
    frames = (b"x" for _ in range(20_000))
    with pytest.raises(asyncio.CancelledError):
        asyncio.run(rp._replay_capture(core, frames, Config(), speed, 1e-6))
    assert 100 <= core.fed <= 100 + rp._YIELD_EVERY_FRAMES


class _Flushes(io.StringIO):
    """Text output that notes how many lines it held at each flush."""

    def __init__(self) -> None:
        super().__init__()
        self.flushed_at: list[int] = []

    def flush(self) -> None:
        self.flushed_at.append(self.getvalue().count("\n"))
        super().flush()


def test_a_paced_replay_shows_each_line_as_it_happens() -> None:
    """Into a pipe, Python's output went out in 8 KiB blocks: a paced replay's header and
    its events arrived seconds late (a watcher saw the dodge after it was over)."""
    out = _Flushes()
    replay(Config(), SAMPLE_PATH, speed=20.0, out=out)     # the 2 s sample in 0.1 s
    lines = out.getvalue().splitlines()
    events = [i + 1 for i, line in enumerate(lines) if " s  frame " in line]
    assert out.flushed_at[0] == 1                           # the header, before frame 1
    assert events and set(events) <= set(out.flushed_at)


# ------------------------------------------- the clutter episode against real PX4
#: ../shared/recordings/README.md: the throws' releases [s from the first record] and
#: speeds; for about 20 s before 59 s the radar frames were drawn from a pose up to
#: 0.25-1 s older than the daemon's, so the static room seemed to move
EPISODE_RELEASES_S = (13.3, 21.0, 27.8, 43.2, 50.3, 66.6, 74.0, 78.4, 87.8, 91.4, 95.8,
                      99.5, 108.4, 119.0)


def test_the_clutter_episode_against_real_px4(recordings) -> None:
    """Against real PX4 the static room became dozens of tracks, the vehicle dodged
    walls, and then no ball triggered for 42 s (a threat left in memory, and the noise
    scales learnt from the walls). Now every ball released after the episode triggers
    at 4 m or more, within 0.35 s of its release (the 3 m/s balls trigger 0.22-0.34 s
    after release before the episode too: the trigger waits until a slow ball could
    arrive within the time an evasion needs), and nothing but balls triggers: at most
    one trigger between 53 s and 66.5 s, when no ball flew (four before)."""
    path = recordings / "px4-sitl-clutter-episode.rec"
    if not path.is_file():
        pytest.skip(f"{path} not found")
    out = io.StringIO()
    result = replay(Config(), path, out=out)
    triggers = []
    for line in out.getvalue().splitlines():
        fields = line.split()
        if "TRIGGER" in fields:
            t = float(fields[0])
            d_t = float(fields[fields.index("d_t") + 1])
            triggers.append((t, d_t))
    assert result.frames > 11_000
    in_episode_gap = [t for t, _ in triggers if 53.0 <= t <= 66.5]
    assert len(in_episode_gap) <= 1, f"triggers with no ball in flight: {in_episode_gap}"
    for release in EPISODE_RELEASES_S:
        first = next(((t, d) for t, d in triggers if release <= t + 0.05), None)
        assert first is not None, f"the ball released at {release} s never triggered"
        t, d_t = first
        if release > 60.0:
            assert t - release <= 0.35, f"ball of {release} s triggered {t - release:.2f} s late"
            assert d_t >= 4.0, f"ball of {release} s triggered at d_t {d_t} m"
    # no trigger that is not a ball's (each within 1.5 s of a release)
    for t, _ in triggers:
        assert any(-0.05 <= t - r <= 1.5 for r in EPISODE_RELEASES_S), f"a trigger at {t} s"
