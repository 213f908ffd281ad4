"""MAVLink 2 signing: our framing's check against pymavlink's signer and verifier,
the key file's permissions, timestamps that never go back (across restarts too)."""

from __future__ import annotations

import os

import pytest
from pymavlink.dialects.v20 import common as mav

from doa_daemon.errors import ConfigError
from doa_daemon.px4 import messages
from doa_daemon.px4.link import MavlinkCodec
from doa_daemon.px4.signing import (
    EPOCH_2015_UNIX_S,
    MIN_DISTINCT_KEY_BYTES,
    SigningClock,
    key_weakness,
    load_signing_key,
    new_key_hex,
    signature_of,
    timestamp_from_unix,
)

KEY = bytes(range(100, 132))


class _Sink:
    def __init__(self) -> None:
        self.buf = b""

    def write(self, b) -> None:
        self.buf = bytes(b)


def _pymavlink(secret=KEY, system=1, component=1, timestamp=None):
    """pymavlink as the peer: its own signer (and verifier)."""
    link = mav.MAVLink(_Sink(), srcSystem=system, srcComponent=component)
    link.signing.secret_key = secret
    link.signing.sign_outgoing = True
    link.signing.link_id = 3
    link.signing.timestamp = timestamp or timestamp_from_unix(__import__("time").time())
    return link


def _sent(link, msg) -> bytes:
    link.send(msg)
    return link.file.buf


def _ours(require=True) -> MavlinkCodec:
    return MavlinkCodec(1, 191, secret=KEY, clock=SigningClock(None), require_signed=require)


def test_frames_signed_by_pymavlink_are_accepted_and_ours_pass_pymavlink_s_check() -> None:
    peer, ours = _pymavlink(), _ours()
    got = ours.decode(_sent(peer, messages.heartbeat()) + _sent(peer, messages.heartbeat()))
    assert [m.get_type() for m in got] == ["HEARTBEAT", "HEARTBEAT"]
    assert all(m.doa_authenticated for m in got)
    frame = ours.encode(messages.position_setpoint(5, 1, 1, (1.0, 2.0, -3.0), 0.0))
    assert len(frame) == 65 + 13 and frame[2] & 0x01          # 78 B signed (px4-offboard.md)
    assert frame[-6:] == signature_of(KEY, frame[:-6])
    checker = mav.MAVLink(_Sink(), srcSystem=1, srcComponent=1)
    checker.signing.secret_key = KEY
    msg = checker.decode(bytearray(frame))                     # raises on a bad signature
    assert (msg.x, msg.y, msg.z) == (1.0, 2.0, -3.0)
    assert checker.signing.goodsig_count == 1


# The verdict tests below decode one datagram (UDP: nothing more will come). On a stream
# a wrong signature's random bytes can hold a 0xFD or 0xFE that may begin a frame the
# next read completes, so the stream waits (test_a_stream_waits_when_a_wrong_signature_
# may hide a frame): as a stream, each failed in about 1 run of 17 (116 of 2,000 forged
# frames were held).
def test_require_drops_unsigned_wrongly_signed_and_replayed_frames() -> None:
    ours = _ours()
    unsigned = MavlinkCodec(1, 1).encode(messages.heartbeat())
    forged = _sent(_pymavlink(secret=bytes(32)), messages.heartbeat())
    genuine = _sent(_pymavlink(), messages.heartbeat())
    got = ours.decode(unsigned + forged + genuine + genuine,     # the last one: a replay
                      datagram=True)
    assert [m.get_type() for m in got] == ["HEARTBEAT"]
    c = ours.counters
    assert (c.unsigned_dropped, c.bad_signature, c.replayed) == (1, 1, 1)
    assert c.bad_bytes == 0


def test_sign_mode_accepts_unsigned_input_but_never_a_wrong_signature() -> None:
    ours = _ours(require=False)
    unsigned = MavlinkCodec(1, 1).encode(messages.heartbeat())
    forged = _sent(_pymavlink(secret=bytes(32)), messages.heartbeat())
    got = ours.decode(unsigned + forged, datagram=True)
    assert len(got) == 1 and not got[0].doa_authenticated
    assert ours.counters.bad_signature == 1


def test_a_stream_waits_when_a_wrong_signature_may_hide_a_frame() -> None:
    """A wrong signature whose bytes could begin a long frame: the stream holds it (the
    block may have been cut short) until the next read decides, then counts it."""
    ours = _ours(require=False)
    unsigned = MavlinkCodec(1, 1).encode(messages.heartbeat())
    forged = bytearray(_sent(_pymavlink(secret=bytes(32)), messages.heartbeat()))
    forged[-3:] = b"\xfd\xc8\x00"           # a v2 start declaring a 200-byte payload
    got = ours.decode(unsigned + bytes(forged))
    assert len(got) == 1 and ours.counters.bad_signature == 0     # undecided, not lost
    later = ours.decode(unsigned * 12)         # enough bytes to judge the candidate
    assert ours.counters.bad_signature == 1 and len(later) == 12
    assert ours.counters.signature_damaged == 0


def test_a_new_stream_more_than_a_minute_old_is_a_replay() -> None:
    ours = _ours()
    now = timestamp_from_unix(__import__("time").time())
    old = _sent(_pymavlink(timestamp=now - 61 * 100_000), messages.heartbeat())
    assert ours.decode(old) == [] and ours.counters.replayed == 1
    recent = _sent(_pymavlink(timestamp=now - 30 * 100_000), messages.heartbeat())
    assert len(ours.decode(recent)) == 1


def test_the_key_file_is_refused_when_group_or_others_can_read_it(tmp_path) -> None:
    path = tmp_path / "key"
    path.write_text(KEY.hex() + "\n")
    os.chmod(path, 0o640)
    with pytest.raises(ConfigError, match="px4.signing_key_file.*0640.*chmod 600"):
        load_signing_key(str(path))
    os.chmod(path, 0o600)
    assert load_signing_key(str(path)) == KEY
    path.write_text("abc")
    with pytest.raises(ConfigError, match="64 hex digits"):
        load_signing_key(str(path))
    with pytest.raises(ConfigError, match="cannot read"):
        load_signing_key(str(tmp_path / "absent"))


@pytest.mark.parametrize("weak, why", [
    (bytes(32), "all zero"),
    (b"\x01" * 32, "only 1 distinct"),
    (bytes.fromhex("deadbeef") * 8, "only 4 distinct"),
    (bytes(range(MIN_DISTINCT_KEY_BYTES - 1)) * 5, "only 7 distinct"),
])
def test_a_weak_key_is_refused_with_how_to_make_one(tmp_path, weak, why) -> None:
    """Issue 19 item 4: an all-zero key (or one of fewer than 8 distinct bytes) was
    accepted at start: anyone could sign for the vehicle."""
    path = tmp_path / "key"
    path.write_text(weak[:32].hex() + "\n")
    os.chmod(path, 0o600)
    with pytest.raises(ConfigError, match=f"px4.signing_key_file.*weak signing key "
                       f"\\({why}.*doa-daemon keygen FILE"):
        load_signing_key(str(path))
    # eight distinct byte values are enough (the threshold, not a different rule)
    path.write_text((bytes(range(MIN_DISTINCT_KEY_BYTES)) * 4).hex())
    assert len(load_signing_key(str(path))) == 32


def test_the_cli_prints_fresh_keys_the_daemon_accepts(tmp_path, capsys) -> None:
    from doa_daemon.cli import main

    keys = []
    for _ in range(2):
        assert main(["signing-key"]) == 0
        keys.append(capsys.readouterr().out.strip())
    assert keys[0] != keys[1] and all(len(k) == 64 for k in keys)
    path = tmp_path / "key"
    path.write_text(keys[0] + "\n")
    os.chmod(path, 0o600)
    assert load_signing_key(str(path)).hex() == keys[0]
    assert key_weakness(bytes.fromhex(new_key_hex())) == ""


def test_timestamps_increase_and_survive_a_restart_with_a_clock_in_the_past(tmp_path) -> None:
    state = tmp_path / "state" / "ts"
    mono = [0]
    clock = SigningClock(state, unix_s=lambda: EPOCH_2015_UNIX_S + 1e6,
                         monotonic_ns=lambda: mono[0])
    first = clock.now()
    assert first == 1e6 * 100_000 and clock.now() == first + 1   # strictly increasing
    mono[0] = 5_000_000_000
    clock.persist()
    sent = clock.now()
    assert sent >= first + 5 * 100_000
    # a restart on a Pi whose clock starts years behind (no RTC)
    again = SigningClock(state, unix_s=lambda: EPOCH_2015_UNIX_S + 10.0,
                         monotonic_ns=lambda: 0)
    assert again.restored is not None and again.now() > sent


def test_an_unwritable_state_dir_is_reported_once_and_signing_goes_on(tmp_path) -> None:
    blocker = tmp_path / "file"
    blocker.write_text("")
    errors: list[str] = []
    clock = SigningClock(blocker / "ts", on_error=errors.append)
    for k in range(3):
        clock.persist(now_mono_ns=k * 2_000_000_000)
    assert len(errors) == 1 and clock.now() > 0


# -- a key from a passphrase, and keygen ------------------------------------------------
import hashlib  # noqa: E402
import stat  # noqa: E402
import types  # noqa: E402

from doa_daemon.config import config_from_mapping  # noqa: E402
from doa_daemon.px4.signing import (  # noqa: E402
    MIN_PASSPHRASE_CHARS,
    configured_secret,
    key_from_passphrase,
    load_passphrase_key,
    write_key_file,
)

PASSPHRASE = "correct horse battery"
#: PBKDF2-HMAC-SHA256 of PASSPHRASE, salt QGroundControl-MAVLink-Signing-v1, 600,000
#: iterations, 32 bytes, computed by OpenSSL 3.0 (`openssl kdf -keylen 32 -kdfopt
#: digest:SHA256 -kdfopt pass:... -kdfopt salt:... -kdfopt iter:600000 PBKDF2`)
QGC_PBKDF2_VECTOR = "e445213b256cd3e2a2d6f5c4d84f397a95dd449bad64ef201d296ef6e678ceb9"


def _secret_file(path, text: str, mode: int = 0o600):
    path.write_text(text, encoding="utf-8")
    os.chmod(path, mode)
    return path


def test_the_passphrase_key_is_what_qgroundcontrol_and_mavproxy_derive() -> None:
    # SHA-256 of the UTF-8 bytes: FIPS 180-2's vector for "abc", hashlib for the rest
    assert key_from_passphrase("abc").hex() == (
        "ba7816bf8f01cfea414140de5dae2223b00361a396177a9cb410ff61f20015ad")
    for phrase in (PASSPHRASE, "päss wörd 1", "spaces  inside "):
        assert key_from_passphrase(phrase) == hashlib.sha256(phrase.encode("utf-8")).digest()
    assert key_from_passphrase(PASSPHRASE, "pbkdf2-qgc").hex() == QGC_PBKDF2_VECTOR
    with pytest.raises(ValueError, match="not one of"):
        key_from_passphrase(PASSPHRASE, "md5")


def test_the_passphrase_file_is_one_line_its_owner_s_and_long_enough(tmp_path) -> None:
    path = _secret_file(tmp_path / "pass", PASSPHRASE + "\n")
    assert load_passphrase_key(str(path)) == hashlib.sha256(PASSPHRASE.encode()).digest()
    _secret_file(path, PASSPHRASE)                                  # no line end: the same
    assert load_passphrase_key(str(path)) == hashlib.sha256(PASSPHRASE.encode()).digest()
    for text, mode, why in ((PASSPHRASE, 0o644, "mode 0644"), ("", 0o600, "one line"),
                            ("a\nb\n", 0o600, "one line"),
                            ("x" * (MIN_PASSPHRASE_CHARS - 1), 0o600, "guessable")):
        _secret_file(path, text, mode)
        with pytest.raises(ConfigError, match=f"px4.signing_passphrase_file.*{why}"):
            load_passphrase_key(str(path))


def test_the_config_takes_one_key_source(tmp_path) -> None:
    with pytest.raises(ConfigError) as info:
        config_from_mapping({"px4": {"signing_key_file": "/k", "signing_passphrase_file": "/p"}})
    assert info.value.key == "px4.signing_passphrase_file"
    assert "px4.signing_key_file" in info.value.reason
    with pytest.raises(ConfigError, match="px4.signing_key_file.*signing_passphrase_file"):
        config_from_mapping({"px4": {"signing": "sign"}})
    with pytest.raises(ConfigError, match="px4.signing_passphrase_kdf"):
        config_from_mapping({"px4": {"signing_passphrase_kdf": "md5"}})


@pytest.mark.parametrize("kdf", ["sha256", "pbkdf2-qgc"])
def test_the_daemon_signs_with_the_passphrase_key_and_pymavlink_verifies(tmp_path, kdf) -> None:
    """The daemon's own codec (Daemon._make_codec) from a passphrase configuration: what
    it sends passes pymavlink's verifier holding the ground station's key, and what the
    ground station signs is authenticated."""
    import structlog

    from doa_daemon.daemon import Daemon

    path = _secret_file(tmp_path / "pass", PASSPHRASE + "\n")
    cfg = config_from_mapping({"px4": {"signing": "require", "signing_passphrase_file":
                                       str(path), "signing_passphrase_kdf": kdf,
                                       "signing_state_dir": str(tmp_path / "state")}})
    gcs_key = (hashlib.sha256(PASSPHRASE.encode()).digest() if kdf == "sha256"
               else bytes.fromhex(QGC_PBKDF2_VECTOR))
    assert configured_secret(cfg.px4) == gcs_key
    codec = Daemon._make_codec(types.SimpleNamespace(log=structlog.get_logger()), cfg)
    frame = codec.encode(messages.position_setpoint(5, 1, 1, (1.0, 2.0, -3.0), 0.0))
    checker = mav.MAVLink(_Sink(), srcSystem=1, srcComponent=1)
    checker.signing.secret_key = gcs_key
    msg = checker.decode(bytearray(frame))                     # raises on a bad signature
    assert (msg.x, msg.y, msg.z) == (1.0, 2.0, -3.0) and checker.signing.goodsig_count == 1
    (got,) = codec.decode(_sent(_pymavlink(gcs_key), messages.heartbeat()), datagram=True)
    assert got.doa_authenticated


def test_keygen_writes_a_0600_key_the_daemon_loads_and_never_overwrites(tmp_path,
                                                                        capsys) -> None:
    from doa_daemon.cli import main

    path = tmp_path / "signing.key"
    old_umask = os.umask(0)                 # the mode is 0600 whatever the umask
    try:
        assert main(["keygen", str(path)]) == 0
    finally:
        os.umask(old_umask)
    assert stat.S_IMODE(path.stat().st_mode) == 0o600
    text = path.read_text()
    assert len(text) == 65 and text.endswith("\n") and int(text, 16) >= 0
    assert load_signing_key(str(path)).hex() == text.strip()
    assert "px4.signing_key_file" in capsys.readouterr().out
    assert main(["keygen", str(path)]) == 2                       # refused, untouched
    assert str(path) in capsys.readouterr().err and path.read_text() == text
    os.chmod(path, 0o644)                                          # --force: a new file
    assert main(["keygen", str(path), "--force"]) == 0
    assert path.read_text() != text and stat.S_IMODE(path.stat().st_mode) == 0o600
    assert sorted(p.name for p in tmp_path.iterdir()) == ["signing.key"]   # no leftovers


def test_keygen_derives_from_a_passphrase_file(tmp_path, capsys) -> None:
    from doa_daemon.cli import main

    phrase = _secret_file(tmp_path / "pass", PASSPHRASE + "\n")
    path = tmp_path / "derived.key"
    assert main(["keygen", str(path), "--passphrase-file", str(phrase)]) == 0
    assert path.read_text() == hashlib.sha256(PASSPHRASE.encode()).hexdigest() + "\n"
    assert main(["keygen", str(path), "--force", "--passphrase-file", str(phrase),
                 "--kdf", "pbkdf2-qgc"]) == 0
    assert path.read_text() == QGC_PBKDF2_VECTOR + "\n"
    os.chmod(phrase, 0o644)
    assert main(["keygen", str(tmp_path / "x.key"), "--passphrase-file", str(phrase)]) == 2
    assert "--passphrase-file" in capsys.readouterr().err
    assert not (tmp_path / "x.key").exists()


def test_the_key_file_is_created_exclusively_with_mode_0600(tmp_path, monkeypatch) -> None:
    """Nothing readable by others at any instant: the only creation is
    open(O_CREAT | O_EXCL, 0o600), for the file itself or (--force) its replacement."""
    calls = []
    real_open = os.open

    def spy(path, flags, mode=0o777, *args, **kwargs):
        calls.append((flags, mode))
        return real_open(path, flags, mode, *args, **kwargs)

    monkeypatch.setattr(os, "open", spy)
    write_key_file(str(tmp_path / "k"), new_key_hex())
    write_key_file(str(tmp_path / "k"), new_key_hex(), force=True)
    assert len(calls) == 2
    for flags, mode in calls:
        assert flags & os.O_CREAT and flags & os.O_EXCL and mode == 0o600
