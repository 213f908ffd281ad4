"""MAVLink 2 message signing: the secret key, timestamps, and checking signatures.

The scheme is MAVLink's own (the MAVLink 2 message signing specification). A
signed frame has the incompat flag 0x01 and ends with a 13-byte signature block

    link_id (1 B) | timestamp (6 B, little endian) | signature (6 B)

where ``timestamp`` counts 10 us units since 2015-01-01 00:00:00 UTC and
``signature`` is the first 48 bits of SHA-256(secret_key + header + payload +
CRC + link_id + timestamp). A receiver accepts a signed frame when the signature
matches and its timestamp is newer than the last one accepted from the same
(system, component, link id) stream; a stream it has not seen before must not
be more than one minute behind its own timestamp.

Our timestamps never go backwards: they advance with the monotonic clock from
``max(wall clock, last persisted value + margin)``, and the value is written
(atomically, a small file in ``px4.signing_state_dir``) once a second, so a
restart, or a Pi whose clock starts in the past (no RTC), still continues
above every timestamp sent before. Signing outgoing frames is pymavlink's
(``MAVLink.signing``); the check of incoming ones is here, because the framing
is ours (:mod:`doa_daemon.px4.link`).

The key comes from a file of 64 hex digits (``px4.signing_key_file``, written by
``doa-daemon keygen``) or is derived from a passphrase held in a file
(``px4.signing_passphrase_file``), the way the ground stations derive theirs, so
that the passphrase typed into them signs here too (:func:`key_from_passphrase`).
"""

from __future__ import annotations

import hashlib
import hmac
import os
import secrets
import stat
import time
from collections.abc import Callable
from pathlib import Path

from doa_daemon.errors import ConfigError, InputError

__all__ = ["EPOCH_2015_UNIX_S", "PASSPHRASE_KDFS", "SIGNATURE_BLOCK_LEN", "SignatureChecker",
           "SigningClock", "configured_secret", "key_from_passphrase", "key_weakness",
           "load_passphrase_key", "load_signing_key", "new_key_hex", "signature_of",
           "timestamp_from_unix", "write_key_file"]

EPOCH_2015_UNIX_S = 1_420_070_400          # 2015-01-01T00:00:00Z
TIMESTAMP_UNITS_PER_S = 100_000             # 10 us units
SIGNATURE_BLOCK_LEN = 13
SIGNATURE_LEN = 6
NEW_STREAM_MAX_LAG = 60 * TIMESTAMP_UNITS_PER_S   # one minute
_TIMESTAMP_MAX = (1 << 48) - 1


def timestamp_from_unix(unix_s: float) -> int:
    """Signing timestamp (10 us units since 2015-01-01 UTC) of a Unix time."""
    return max(0, int((unix_s - EPOCH_2015_UNIX_S) * TIMESTAMP_UNITS_PER_S))


def _read_secret_file(path: str, key: str, what: str) -> str:
    """The text of a file holding a secret, refused (naming ``key`` and the file)
    when it cannot be read or when its group or others may read or write it: a
    secret others can read is none."""
    try:
        info = os.stat(path)
        text = Path(path).read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(path, key, f"cannot read the {what}: "
                          f"{getattr(exc, 'strerror', None) or exc}") from None
    mode = stat.S_IMODE(info.st_mode)
    if mode & 0o077:
        raise ConfigError(path, key, f"mode {mode:04o} lets group or others at the {what}: "
                          "chmod 600 it")
    return text


def load_signing_key(path: str, key: str = "px4.signing_key_file") -> bytes:
    """The 32-byte secret from ``path`` (64 hex digits, whitespace ignored).

    Refused (ConfigError naming the key and the file) when the file can be read
    or written by its group or by others: a key others can read is no secret; and
    when the key is weak (:func:`key_weakness`): a key anyone can guess is none
    either. Both messages say how to make a good one.
    """
    text = _read_secret_file(path, key, "signing key")
    digits = "".join(text.split())
    try:
        secret = bytes.fromhex(digits) if digits.isascii() else b""
    except ValueError:
        secret = b""
    if len(secret) != 32:
        raise ConfigError(path, key, "the signing key must be 64 hex digits (32 bytes); "
                          f"make one with: {MAKE_KEY_HINT}")
    weakness = key_weakness(secret)
    if weakness:
        raise ConfigError(path, key, f"a weak signing key ({weakness}): anyone can guess "
                          f"it; make a random one with: {MAKE_KEY_HINT}")
    return secret


#: how a passphrase becomes the key: "sha256", SHA-256 of its UTF-8 bytes, as
#: QGroundControl 4.x-5.x (src/MAVLink/MAVLinkSigning.cc, _setSigningKey:
#: QCryptographicHash::hash(key, Sha256) of the mavlink2SigningKey setting's UTF-8
#: bytes) and MAVProxy's ``signing setup`` (mavproxy_signing.py, passphrase_to_key);
#: "pbkdf2-qgc", QGroundControl's newer key store (src/MAVLink/Signing/
#: MAVLinkSigningKeys.cc, addKey): PBKDF2-HMAC-SHA256 of the UTF-8 bytes, salt
#: "QGroundControl-MAVLink-Signing-v1", 600,000 iterations, 32 bytes
PASSPHRASE_KDFS = ("sha256", "pbkdf2-qgc")
QGC_PBKDF2_SALT = b"QGroundControl-MAVLink-Signing-v1"
QGC_PBKDF2_ITERATIONS = 600_000
#: shorter passphrases are refused (QGroundControl's kMinPassphraseLength)
MIN_PASSPHRASE_CHARS = 8


def key_from_passphrase(passphrase: str, kdf: str = "sha256") -> bytes:
    """The 32-byte signing key a ground station derives from ``passphrase``
    (:data:`PASSPHRASE_KDFS` says which derivation is whose)."""
    data = passphrase.encode("utf-8")
    if kdf == "sha256":
        return hashlib.sha256(data).digest()
    if kdf == "pbkdf2-qgc":
        return hashlib.pbkdf2_hmac("sha256", data, QGC_PBKDF2_SALT,
                                   QGC_PBKDF2_ITERATIONS, dklen=32)
    raise ValueError(f"passphrase derivation {kdf!r} is not one of {PASSPHRASE_KDFS}")


def load_passphrase_key(path: str, kdf: str = "sha256",
                        key: str = "px4.signing_passphrase_file") -> bytes:
    """The key derived from the passphrase in ``path``: its one line, without the line
    end (spaces are part of it, as typed into a ground station). Refused, naming the
    key and the file, as a key file is (mode), and when the file holds no line, more
    than one, or fewer than :data:`MIN_PASSPHRASE_CHARS` characters."""
    text = _read_secret_file(path, key, "signing passphrase")
    lines = text.splitlines()
    if len(lines) != 1 or not lines[0]:
        raise ConfigError(path, key, f"the passphrase file must hold one line, has "
                          f"{len([ln for ln in lines if ln])} non-empty of {len(lines)}")
    if len(lines[0]) < MIN_PASSPHRASE_CHARS:
        raise ConfigError(path, key, f"a passphrase of {len(lines[0])} characters is "
                          f"guessable; use at least {MIN_PASSPHRASE_CHARS} (or a random key: "
                          f"{MAKE_KEY_HINT})")
    return key_from_passphrase(lines[0], kdf)


def configured_secret(px4) -> bytes:
    """The signing key a :class:`~doa_daemon.config.Px4Config` names: from its key file
    or derived from its passphrase file (the configuration has checked that it names
    exactly one)."""
    if px4.signing_passphrase_file:
        return load_passphrase_key(px4.signing_passphrase_file, px4.signing_passphrase_kdf)
    return load_signing_key(px4.signing_key_file)


def write_key_file(path: str, key_hex: str, force: bool = False) -> None:
    """Write ``key_hex`` and a newline to ``path``, mode 0600, nothing readable by
    others at any instant: the file is created by open(O_CREAT | O_EXCL, 0o600) and
    never exists with another mode. An existing ``path`` is refused, or with
    ``force`` replaced by rename from a new file made the same way (its old mode
    and owner are not kept). Failures are :class:`~doa_daemon.errors.InputError`.
    """
    target = Path(path)
    if target.is_dir():
        raise InputError(path, "is a directory")
    made = target if not force else target.with_name(
        f".{target.name}.{secrets.token_hex(4)}.tmp")
    flags = os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_NOFOLLOW | os.O_CLOEXEC
    try:
        fd = os.open(made, flags, 0o600)
    except FileExistsError:
        raise InputError(path, "exists; --force replaces it") from None
    except OSError as exc:
        raise InputError(path, f"cannot create: {exc.strerror or exc}") from None
    try:
        with os.fdopen(fd, "w", encoding="ascii") as f:
            os.fchmod(f.fileno(), 0o600)     # exactly 0600, whatever the umask
            f.write(key_hex + "\n")
            f.flush()
            os.fsync(f.fileno())
        if made != target:
            os.replace(made, target)
    except OSError as exc:
        made.unlink(missing_ok=True)
        raise InputError(path, f"cannot write: {exc.strerror or exc}") from None


#: keys with fewer distinct byte values are refused (a random 32-byte key has ~28)
MIN_DISTINCT_KEY_BYTES = 8
MAKE_KEY_HINT = "doa-daemon keygen FILE"


def key_weakness(secret: bytes) -> str:
    """Why ``secret`` is no secret ("" when it is not weak): all zero, or fewer than
    :data:`MIN_DISTINCT_KEY_BYTES` distinct byte values (a repeated pattern, a
    placeholder). A random key fails the second test with probability below 1e-36."""
    if not any(secret):
        return "all zero"
    distinct = len(set(secret))
    if distinct < MIN_DISTINCT_KEY_BYTES:
        return (f"only {distinct} distinct byte values, fewer than "
                f"{MIN_DISTINCT_KEY_BYTES}")
    return ""


def new_key_hex() -> str:
    """A fresh random signing key as 64 hex digits (the operating system's CSPRNG)."""
    while True:
        secret = secrets.token_bytes(32)
        if not key_weakness(secret):
            return secret.hex()


def signature_of(secret: bytes, signed_part: bytes | bytearray | memoryview) -> bytes:
    """The 6-byte signature of a frame's bytes up to and including its timestamp."""
    h = hashlib.sha256(secret)
    h.update(signed_part)
    return h.digest()[:SIGNATURE_LEN]


class SigningClock:
    """Our outgoing timestamps: monotonic, persisted, never below a past run's.

    ``now()`` gives the timestamp for the next frame (strictly increasing);
    ``persist(now_mono_ns)`` writes it to ``state_path`` when a second has passed
    since the last write (failures go to ``on_error`` once; signing goes on).
    """

    PERSIST_INTERVAL_NS = 1_000_000_000
    # a restart continues this far above the persisted value: more than one
    # persist interval of timestamps can have been sent after the last write
    RESTART_MARGIN = 2 * TIMESTAMP_UNITS_PER_S

    def __init__(self, state_path: str | Path | None, *,
                 unix_s: Callable[[], float] = time.time,
                 monotonic_ns: Callable[[], int] = time.monotonic_ns,
                 on_error: Callable[[str], None] | None = None) -> None:
        self.state_path = Path(state_path) if state_path else None
        self._monotonic_ns = monotonic_ns
        self.on_error = on_error
        self.persist_failed = False
        self.restored = self._read_state()
        base = timestamp_from_unix(unix_s())
        if self.restored is not None:
            base = max(base, self.restored + self.RESTART_MARGIN)
        self._base = base
        self._mono0_ns = monotonic_ns()
        self.last = base - 1
        self._last_persist_ns: int | None = None

    def _read_state(self) -> int | None:
        if self.state_path is None:
            return None
        try:
            value = int(self.state_path.read_text().strip())
        except FileNotFoundError:
            return None
        except (OSError, ValueError) as exc:
            self._report(f"cannot read {self.state_path}: {exc}")
            return None
        return value if 0 <= value <= _TIMESTAMP_MAX else None

    def _clock_value(self, now_mono_ns: int) -> int:
        return self._base + (now_mono_ns - self._mono0_ns) // 10_000

    def now(self) -> int:
        ts = max(self._clock_value(self._monotonic_ns()), self.last + 1)
        self.last = ts
        return ts

    def observe(self, timestamp: int) -> None:
        """Never send below a timestamp accepted from the vehicle (the spec's rule)."""
        if timestamp > self.last:
            self.last = timestamp

    def persist(self, now_mono_ns: int | None = None, force: bool = False) -> None:
        if self.state_path is None:
            return
        now_mono_ns = self._monotonic_ns() if now_mono_ns is None else now_mono_ns
        if (not force and self._last_persist_ns is not None
                and now_mono_ns - self._last_persist_ns < self.PERSIST_INTERVAL_NS):
            return
        self._last_persist_ns = now_mono_ns
        tmp = self.state_path.with_name(self.state_path.name + ".tmp")
        try:
            self.state_path.parent.mkdir(parents=True, exist_ok=True)
            value = max(self.last, self._clock_value(now_mono_ns), 0)
            tmp.write_text(f"{value}\n")
            os.replace(tmp, self.state_path)
        except OSError as exc:
            self._report(f"cannot write {self.state_path}: {exc.strerror or exc}")
            return
        self.persist_failed = False

    def _report(self, reason: str) -> None:
        if not self.persist_failed and self.on_error is not None:
            self.on_error(reason)
        self.persist_failed = True


class SignatureChecker:
    """Checks the signature block of incoming frames; keeps per-stream timestamps."""

    def __init__(self, secret: bytes, clock: SigningClock | None = None) -> None:
        self.secret = secret
        self.clock = clock
        self.streams: dict[tuple[int, int, int], int] = {}
        self.local_timestamp = 0

    def check(self, frame: bytes | bytearray | memoryview, system: int,
              component: int) -> str:
        """"ok", "bad_signature" or "replayed" (timestamp not newer, or a new stream
        more than a minute behind). ``frame`` is the whole signed frame."""
        n = len(frame)
        expected = signature_of(self.secret, frame[:n - SIGNATURE_LEN])
        if not hmac.compare_digest(bytes(frame[n - SIGNATURE_LEN:]), expected):  # constant time
            return "bad_signature"
        link_id = frame[n - SIGNATURE_BLOCK_LEN]
        ts = int.from_bytes(frame[n - 12:n - SIGNATURE_LEN], "little")
        key = (system, component, link_id)
        last = self.streams.get(key)
        local = max(self.local_timestamp, self.clock.last if self.clock else 0)
        if last is not None:
            if ts <= last:
                return "replayed"
        elif ts + NEW_STREAM_MAX_LAG < local:
            return "replayed"
        self.streams[key] = ts
        self.local_timestamp = max(self.local_timestamp, ts)
        if self.clock is not None:
            self.clock.observe(ts)
        return "ok"
