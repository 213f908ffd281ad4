"""The TI radar's configuration port, and what a radar profile means physically.

One concept, the radar's ``.cfg`` file, seen three ways:

* :func:`parse_cfg` reads it in the grammar of TI's mmWave demo CLI (``%`` comments,
  blank lines, the SDK 1.x-3.x and the MCU+ SDK AWR294x / AWR2x44P dialects); an
  unknown command or a malformed line is an :class:`~doa_daemon.errors.InputError`
  naming the file and the line.
* :func:`load_profile` derives from it the profile of the letter's section IV-A
  (Mandaokar and Rinner) and checks its physical sanity; :func:`uart_budget` prices
  one frame on the data UART::

      prof = load_profile("configs/awr2944_paper.cfg")
      prof.range_resolution_m          # 0.2287  dR    = c f_s / (2 S N)
      prof.max_range_m                 # 29.27   R     = c f_s / (2 S)
      prof.velocity_resolution_mps     # 0.2950  dv    = c / (2 f_c T_c N_D N_tx)
      prof.max_radial_velocity_mps     # 16.22   v_rad = dv N_D / 2
      uart_budget(prof, points=64, baud=3_125_000).fits       # True

* :func:`configure_radar` sends it to the radar's CLI UART line by line, waits for
  each line's ``Done`` and stops at the first refusal or silence with a
  :class:`~doa_daemon.errors.DoaError` naming the file, the line and the answer.

``doa-daemon radar-profile FILE`` and ``doa-daemon configure-radar FILE`` are command
lines of their own (:mod:`doa_daemon.commands.radar`).

Sources for the wire facts: TI MMWAVE-SDK 3.x ``mmw_output.h`` / demo documentation
and MMWAVE-MCUPLUS-SDK 04.07 ``cli_mmwave.c`` / ``mmw_cli.c`` (command fields),
``../shared/notes/ti-uart-format.md`` (frame layout), checked against the real
xWR18xx capture in ``../shared/captures`` (see the tests).
"""

from __future__ import annotations

import math
import re
import time
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path

import serial

from doa_daemon.config import Config, RadarConfig
from doa_daemon.errors import DoaError, InputError

__all__ = [
    "SPEED_OF_LIGHT_MPS",
    "CfgCommand",
    "GuiMonitor",
    "RadarCfg",
    "RadarProfile",
    "UartBudget",
    "avoidance_limits",
    "configure_radar",
    "data_baud_note",
    "derive_profile",
    "frame_bytes",
    "limits_text",
    "load_profile",
    "parse_cfg",
    "parse_cfg_text",
    "profile_overrides",
    "profile_text",
    "uart_budget",
]

# ------------------------------------------------------------------ true constants
SPEED_OF_LIGHT_MPS = 299_792_458.0
"""c, the speed of light in vacuum [m/s]."""

BAND_MIN_HZ = 76.0e9
"""Lower edge of the 76-81 GHz band of the AWR/IWR 77 GHz radars [Hz]."""
BAND_MAX_HZ = 81.0e9
"""Upper edge of the 76-81 GHz band [Hz]."""

# Data-port frame of the SDK 3.x and AWR294x demos (notes/ti-uart-format.md; TI SDK 3.x
# mmw_output.h and demo documentation "Output information sent to host").
FRAME_HEADER_BYTES = 40
"""Frame header, magic word included (SDK 3.x and AWR294x MCU+ SDK demos) [B]."""
TLV_HEADER_BYTES = 8
"""u32 type + u32 length in front of every TLV payload [B]."""
POINT_BYTES = 16
"""TLV 1, one detected point: f32 x, y, z, radial velocity [B]."""
SIDE_INFO_BYTES = 4
"""TLV 7, one point's side info: i16 snr, i16 noise [B]."""
PROFILE_BIN_BYTES = 2
"""TLV 2 (range profile) and 3 (noise profile): u16 per range bin [B]."""
AZIMUTH_HEATMAP_BYTES = 4
"""TLV 4: one cmplx16 per range bin and virtual antenna [B]."""
DOPPLER_HEATMAP_BYTES = 2
"""TLV 5: u16 per range bin and Doppler bin [B]."""
STATS_BYTES = 24
"""TLV 6: six u32 timing and load words [B]."""
TEMPERATURE_BYTES = 28
"""TLV 9, sent with TLV 6: i32 valid + rlRfTempData_t of SDK 3.x (unverified on AWR294x) [B]."""
PACKET_ALIGN_BYTES = 32
"""totalPacketLen is padded to a multiple of this [B]."""
UART_BITS_PER_BYTE = 10
"""8N1 framing: start bit, 8 data bits, stop bit."""

MAX_CHIRP_INDEX = 511
"""Highest chirp index of the mmWave link (512 chirp definitions)."""
INT32_MIN, INT32_MAX = -(1 << 31), (1 << 31) - 1
"""The radar parses integer fields with atoi into 32-bit integers."""

# TI MCU+ SDK MmwDemo_getNumEmptySubBands: empty Doppler sub-bands of the DDM chain.
DDM_EMPTY_SUBBANDS = {2: 1, 3: 1, 4: 2}
"""Empty Doppler sub-bands the DDM chain adds to N_tx active ones, by N_tx."""

# The data-port rates of TI's demos, by CLI dialect (the config's radar.data_baud doc):
# the SDK 1.x-3.x demos (xWR14xx/16xx/18xx/68xx) send at 921,600 baud; the MCU+ SDK
# AWR294x demo at 3,125,000 from MCU+ SDK 04.04, 852,272 before.
DATA_BAUDS = {"sdk3": (921_600,), "mcuplus": (3_125_000, 852_272)}
"""Data UART baud rates the demos of each CLI dialect run, the usual one first [bit/s]."""

# The CLI's prompt and answers (TI utils/cli: "Done", "Error ...", "... is not recognized").
CLI_PROMPT = "mmwDemo:/>"
CLI_DONE = "Done"
CLI_ERROR_MARKERS = ("error", "not recognized", "invalid usage")
DEFAULT_PROMPT_GRACE_S = 0.05
"""After ``Done`` or an error, how long to wait for the prompt before moving on [s]."""

_US = 1e-6
_MS = 1e-3
_GHZ = 1e9
_KSPS = 1e3
_MHZ_PER_US = 1e12
_KHZ_PER_US = 1e9

# ------------------------------------------------------------------- cfg grammar
_INT = "an integer"
_NUM = "a number"
_INT_RE = re.compile(r"[+-]?\d+")
_NUM_RE = re.compile(r"[+-]?(?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d+)?")
_COMMAND_RE = re.compile(r"[A-Za-z][A-Za-z0-9_]*")

_Fields = tuple[tuple[str, str], ...]

# The commands the profile maths reads, by their field count, in TI's field names.
_PROFILE_FIELDS: _Fields = (
    ("profileId", _INT), ("startFreq", _NUM), ("idleTime", _NUM), ("adcStartTime", _NUM),
    ("rampEndTime", _NUM), ("txOutPower", _INT), ("txPhaseShifter", _INT),
    ("freqSlopeConst", _NUM), ("txStartTime", _NUM), ("numAdcSamples", _INT),
    ("digOutSampleRate", _INT), ("hpfCornerFreq1", _INT), ("hpfCornerFreq2", _INT),
    ("rxGain", _INT))
_CHIRP_FIELDS: _Fields = (
    ("startIdx", _INT), ("endIdx", _INT), ("profileId", _INT), ("startFreqVar", _NUM),
    ("freqSlopeVar", _NUM), ("idleTimeVar", _NUM), ("adcStartTimeVar", _NUM),
    ("txEnable", _INT))
_FRAME_SDK3: _Fields = (
    ("chirpStartIdx", _INT), ("chirpEndIdx", _INT), ("numLoops", _INT), ("numFrames", _INT),
    ("framePeriodicity", _NUM), ("triggerSelect", _INT), ("frameTriggerDelay", _NUM))
_FRAME_MCUPLUS: _Fields = _FRAME_SDK3[:4] + (("numAdcSamples", _INT),) + _FRAME_SDK3[4:]
_CHANNEL3: _Fields = (("rxChannelEn", _INT), ("txChannelEn", _INT), ("cascading", _INT))
_CFAR9: _Fields = (
    ("subFrameIdx", _INT), ("procDirection", _INT), ("averageMode", _INT), ("winLen", _INT),
    ("guardLen", _INT), ("noiseDiv", _INT), ("cyclicMode", _INT), ("thresholdScale", _NUM),
    ("peakGroupingEn", _INT))
_CFAR11 = _CFAR9 + (("osKvalue", _INT), ("osEdgeKscaleEn", _INT))
_CFAR12 = _CFAR11 + (("isEnabled", _INT),)
_GUI6: _Fields = (
    ("detectedObjects", _INT), ("logMagRange", _INT), ("noiseProfile", _INT),
    ("rangeAzimuthHeatMap", _INT), ("rangeDopplerHeatMap", _INT), ("statsInfo", _INT))

_SPECS: dict[str, dict[int, _Fields]] = {
    "profileCfg": {14: _PROFILE_FIELDS},
    "chirpCfg": {8: _CHIRP_FIELDS},
    # SDK 1.x-3.x: 7 fields; MCU+ SDK (AWR294x, AWR2x44P) inserts numAdcSamples.
    "frameCfg": {7: _FRAME_SDK3, 8: _FRAME_MCUPLUS},
    # AWR2544 / AWR2x44P append the Ethernet clock output enable and drive strength.
    "channelCfg": {3: _CHANNEL3,
                   5: _CHANNEL3 + (("ethOscClkEn", _INT), ("driveStrength", _INT))},
    "adcCfg": {2: (("numADCBits", _INT), ("adcOutputFmt", _INT))},
    # SDK 3.x and the TDM chains: 9; AWR294x DDM adds the CFAR-OS fields (11), the
    # AWR2x44P DDM adds isEnabled (12) and, for Doppler, variableThresholdMode (13).
    "cfarCfg": {9: _CFAR9, 11: _CFAR11, 12: _CFAR12,
                13: _CFAR12 + (("variableThresholdMode", _INT),)},
    # SDK 1.x (xWR14xx) has no sub-frame index.
    "guiMonitor": {6: _GUI6, 7: (("subFrameIdx", _INT),) + _GUI6},
    "dfeDataOutputMode": {1: (("modeType", _INT),)},
}

# Commands sent as they are (their fields are the radar's business), from the command
# tables of TI's SDK 3.x xWR18xx/68xx demo and the MCU+ SDK AWR294x/AWR2x44P demos.
_PASS_THROUGH = frozenset({
    "sensorStart", "sensorStop", "flushCfg", "version", "lowPower", "adcbufCfg",
    "advFrameCfg", "subFrameCfg", "subDataFrameCfg", "advChirpCfg", "LUTDataCfg",
    "contModeCfg", "bpmCfg", "bpmCfgAdvanced", "LdoBypassConfig", "ApllSynthBwConfig",
    "multiObjBeamForming", "calibDcRangeSig", "clutterRemoval", "extendedMaxVelocity",
    "nearFieldCfg", "lvdsStreamCfg", "compRangeBiasAndRxChanPhase",
    "measureRangeBiasAndRxChanPhase", "CQRxSatMonitor", "CQSigImgMonitor", "analogMonitor",
    "aoaFovCfg", "cfarFovCfg", "calibData", "configDataPort", "queryDemoStatus",
    "queryLocalIp", "enetStreamCfg", "compressionCfg", "localMaxCfg", "intfMitigCfg",
    "ddmPhaseShiftAntOrder", "antGeometryCfg", "rangeProcCfg", "antennaCalibParams",
    "procChain", "procChainCfg", "spreadSpectrumConfig", "powerMeasPerClockGating",
    "powerMeasHwaDynamicClockGating", "powerMeasHwaStateAfterFrameProc",
    "powerMeasDspStateAfterFrameProc", "enableProgFiltCfg", "anaTempRead", "digTempRead",
    "adcDataDitherCfg",
})


@dataclass(frozen=True)
class CfgCommand:
    """One command line of a ``.cfg``: what is sent, and where it came from."""

    line: int
    """1-based line number in the file."""
    name: str
    args: tuple[str, ...]
    values: Mapping[str, int | float]
    """TI's field name -> value, for the commands the profile maths reads (else empty)."""

    @property
    def text(self) -> str:
        """The command as sent to the radar: comment stripped, single spaces."""
        return " ".join((self.name, *self.args))


@dataclass(frozen=True)
class RadarCfg:
    """A parsed ``.cfg``: its commands in file order."""

    source: str
    commands: tuple[CfgCommand, ...]

    def named(self, name: str) -> list[CfgCommand]:
        """The commands called ``name``, in file order."""
        return [c for c in self.commands if c.name == name]


def _parse_field(token: str, kind: str, name: str, cmd: str, index: int, source: str,
                 line: int) -> int | float:
    if kind == _INT:
        if _INT_RE.fullmatch(token):
            value = int(token)
            if INT32_MIN <= value <= INT32_MAX:
                return value
            raise InputError(source, f"{cmd} field {index} ({name}): {token} is outside the "
                             "32-bit range", line=line)
    elif _NUM_RE.fullmatch(token):
        number = float(token)
        if math.isfinite(number):
            return number
        raise InputError(source, f"{cmd} field {index} ({name}): {token} is not finite",
                         line=line)
    raise InputError(source, f"{cmd} field {index} ({name}): {token!r} is not {kind}",
                     line=line)


def _parse_line(raw: bytes, line: int, source: str) -> CfgCommand | None:
    """One line: ``None`` for blank or comment-only lines, else the checked command."""
    content = raw.split(b"%", 1)[0]
    for col, byte in enumerate(content, start=1):
        if byte >= 0x7F or (byte < 0x20 and byte not in b"\t\r\v\f"):
            raise InputError(source, f"byte 0x{byte:02x} in column {col} is not printable "
                             "ASCII (the radar's CLI reads ASCII)", line=line)
    tokens = content.decode("ascii").split()
    if not tokens:
        return None
    name, args = tokens[0], tuple(tokens[1:])
    spec = _SPECS.get(name)
    if spec is None:
        if name in _PASS_THROUGH:
            return CfgCommand(line, name, args, {})
        shown = name if _COMMAND_RE.fullmatch(name) else repr(name)
        raise InputError(source, f"{shown} is not a command of the TI mmWave demo CLI",
                         line=line)
    fields = spec.get(len(args))
    if fields is None:
        expected = " or ".join(str(n) for n in sorted(spec))
        raise InputError(source, f"{name} has {len(args)} fields, expected {expected}",
                         line=line)
    values = {fname: _parse_field(tok, kind, fname, name, i, source, line)
              for i, (tok, (fname, kind)) in enumerate(zip(args, fields, strict=True), 1)}
    return CfgCommand(line, name, args, values)


def parse_cfg_text(data: bytes | str, source: str = "<cfg>") -> RadarCfg:
    """Parse the text of a ``.cfg`` (see :func:`parse_cfg`)."""
    raw = data.encode("utf-8") if isinstance(data, str) else bytes(data)
    commands = []
    for number, line in enumerate(raw.split(b"\n"), start=1):
        cmd = _parse_line(line, number, source)
        if cmd is not None:
            commands.append(cmd)
    if not commands:
        raise InputError(source, "no commands: the file is empty or only comments")
    return RadarCfg(source, tuple(commands))


def parse_cfg(path: str | Path) -> RadarCfg:
    """Read a TI mmWave demo ``.cfg``.

    ``%`` starts a comment (anywhere on a line; comments may hold any bytes), blank
    lines are skipped, fields are separated by any whitespace, ``\\r\\n`` line ends are
    accepted. Every command must be one of the demo CLI's; the commands the profile
    maths reads (profileCfg, chirpCfg, frameCfg, channelCfg, adcCfg, cfarCfg,
    guiMonitor, dfeDataOutputMode) must have a field count of one of TI's dialects and
    numeric fields. Raises :class:`InputError` naming the file and line.
    """
    source = str(path)
    try:
        data = Path(path).read_bytes()
    except OSError as exc:
        raise InputError(source, f"cannot read: {exc.strerror or exc}") from None
    return parse_cfg_text(data, source)


# --------------------------------------------------------------- derived profile
@dataclass(frozen=True)
class GuiMonitor:
    """What the demo sends per frame on the data UART (``guiMonitor``)."""

    detected_objects: int
    """0: no points, 1: points (TLV 1) and side info (TLV 7), 2: points only."""
    log_mag_range: bool
    noise_profile: bool
    range_azimuth_heat_map: bool
    range_doppler_heat_map: bool
    stats_info: bool


@dataclass(frozen=True)
class RadarProfile:
    """Everything a ``.cfg`` implies physically (letter section IV-A), SI units.

    ``problems`` lists physical inconsistencies (the radar would refuse the profile
    or not realise it); ``notes`` lists facts worth knowing that are not errors. Both
    name the ``.cfg`` lines concerned.
    """

    source: str
    cli_dialect: str
    """"sdk3" (7-field frameCfg: SDK 1.x-3.x) or "mcuplus" (8 fields: AWR294x, AWR2x44P)."""
    mimo: str
    """"tdm" (one TX per chirp) or "ddm" (all TX per chirp, ddmPhaseShiftAntOrder given)."""
    carrier_frequency_hz: float
    """f_c: profileCfg startFreq, the letter's carrier frequency."""
    slope_hz_per_s: float
    """S: the chirp's frequency slope."""
    sample_rate_hz: float
    """f_s: the ADC sampling rate."""
    num_adc_samples: int
    """N: ADC samples per chirp."""
    real_sampling: bool
    """adcCfg output format 0: real samples (the AWR294x demos) rather than complex."""
    idle_time_s: float
    adc_start_time_s: float
    ramp_end_time_s: float
    chirp_period_s: float
    """T_c = idle time + ramp end time (mean over the chirps of a loop)."""
    adc_window_s: float
    """N / f_s: how long the ADC samples in each chirp."""
    sampled_bandwidth_hz: float
    """B = S N / f_s, the bandwidth seen by the ADC; dR = c / (2 B)."""
    ramp_top_frequency_hz: float
    """Highest frequency of any chirp: start + S * ramp end time (chirp variations in)."""
    n_tx: int
    """N_tx: transmitters used by the frame's chirps (and enabled by channelCfg)."""
    n_rx: int
    """N_rx: receivers enabled by channelCfg."""
    chirps_per_loop: int
    num_loops: int
    chirps_per_frame: int
    doppler_slots: int
    """Doppler sub-bands sharing the chirps: TDM chirps per loop (= N_tx), DDM N_tx + empty."""
    n_d: int
    """N_D: Doppler bins (chirps) per TX channel, chirps_per_frame / doppler_slots."""
    frame_period_s: float
    """T_f: frameCfg framePeriodicity."""
    chirping_time_s: float
    """chirps_per_frame * T_c: the part of T_f the radar transmits."""
    range_resolution_m: float
    """dR = c f_s / (2 S N) (letter eq. 5)."""
    max_range_m: float
    """R = c f_s / (2 S) (letter eq. 5)."""
    if_max_range_m: float
    """The range of the highest beat frequency the ADC resolves: R, or R / 2 if real."""
    range_bins: int
    """Range FFT bins the demo reports: next power of 2 >= N, halved when real."""
    velocity_resolution_mps: float
    """dv = c / (2 f_c T_c N_D N_tx) (letter eq. 3; N_tx -> doppler_slots for DDM)."""
    max_radial_velocity_mps: float
    """v_rad = dv N_D / 2 (letter eq. 4): radial velocities in +-v_rad are unambiguous."""
    doppler_fft_bins: int
    """Doppler FFT size of the demo: next power of 2 >= N_D (TI rfparser)."""
    doppler_bin_mps: float
    """Velocity step of one Doppler FFT bin, c / (2 f_c T_c doppler_fft_bins slots)."""
    cfar_range_db: float | None
    """cfarCfg threshold of the range branch (procDirection 0), None if absent."""
    cfar_doppler_db: float | None
    """cfarCfg threshold of the Doppler branch (procDirection 1), None if absent."""
    gui: GuiMonitor
    problems: tuple[str, ...]
    notes: tuple[str, ...]

    @property
    def n_virtual(self) -> int:
        """N_tx * N_rx virtual antennas."""
        return self.n_tx * self.n_rx


def _next_pow2(n: int) -> int:
    return 1 << max(0, (n - 1).bit_length())


def _last(cfg: RadarCfg, name: str, required: bool) -> CfgCommand | None:
    found = cfg.named(name)
    if not found:
        if required:
            raise InputError(cfg.source, f"no {name} line: the profile needs one")
        return None
    return found[-1]


def _positive(cmd: CfgCommand, field: str, source: str) -> float:
    value = cmd.values[field]
    if not value > 0:
        raise InputError(source, f"{cmd.name} {field} must be positive, is {value}",
                         line=cmd.line)
    return value


def _nonnegative(cmd: CfgCommand, field: str, source: str) -> float:
    value = cmd.values[field]
    if value < 0:
        raise InputError(source, f"{cmd.name} {field} must not be negative, is {value}",
                         line=cmd.line)
    return value


def _gui(cfg: RadarCfg, problems: list[str]) -> GuiMonitor:
    cmd = _last(cfg, "guiMonitor", required=False)
    if cmd is None:
        problems.append("no guiMonitor line: the demo refuses sensorStart without one; "
                        "the UART budget assumes points and side info only")
        return GuiMonitor(1, False, False, False, False, False)
    v = cmd.values
    return GuiMonitor(int(v["detectedObjects"]), bool(v["logMagRange"]),
                      bool(v["noiseProfile"]), bool(v["rangeAzimuthHeatMap"]),
                      bool(v["rangeDopplerHeatMap"]), bool(v["statsInfo"]))


def _cfar(cfg: RadarCfg, notes: list[str], problems: list[str]) -> tuple[float | None, ...]:
    thresholds: dict[int, float] = {}
    for cmd in cfg.named("cfarCfg"):
        direction = int(cmd.values["procDirection"])
        if direction not in (0, 1):
            raise InputError(cfg.source, f"cfarCfg procDirection must be 0 (range) or 1 "
                             f"(Doppler), is {direction}", line=cmd.line)
        threshold = float(cmd.values["thresholdScale"])
        if threshold > 100.0:
            problems.append(f"line {cmd.line}: cfarCfg threshold {threshold:g} is not a dB "
                            "value (SDK 3.x and later take 0-100 dB; SDK 2.x used a linear "
                            "scale)")
        thresholds[direction] = threshold
    if not thresholds:
        notes.append("no cfarCfg line: the CFAR thresholds are the demo's defaults")
    return thresholds.get(0), thresholds.get(1)


@dataclass(frozen=True)
class _FrameChirps:
    """What frameCfg selects: its chirps (the last chirpCfg covering an index wins, as on
    the radar), their one profileCfg, the loops and the frame period."""

    frame: CfgCommand
    channel: CfgCommand
    profile: CfgCommand
    chirps: tuple[CfgCommand, ...]
    first: int                 # chirp indices first..last
    num_loops: int
    frame_period_s: float
    dialect: str               # the CLI dialect the frameCfg's fields tell


@dataclass(frozen=True)
class _Chirp:
    """The profile's chirp: carrier, slope, sampling, timing."""

    f_c: float                 # start frequency [Hz]
    slope: float               # [Hz/s]
    f_s: float                 # ADC sample rate [samples/s]
    n_samples: int
    idle_s: float
    adc_start_s: float
    ramp_s: float


@dataclass(frozen=True)
class _Antennas:
    """Receivers and transmitters, and how the TX share the Doppler spectrum."""

    n_rx: int
    n_tx: int
    mimo: str                  # "tdm" or "ddm"
    slots: int                 # Doppler slots: chirps per loop (TDM), N_tx + empty (DDM)
    n_d: int                   # chirps per slot and frame: the Doppler FFT's input


def _frame_chirps(cfg: RadarCfg) -> _FrameChirps:
    src = cfg.source
    mode = _last(cfg, "dfeDataOutputMode", required=False)
    if mode is not None and mode.values["modeType"] != 1:
        raise InputError(src, f"dfeDataOutputMode {mode.values['modeType']}: only frame mode "
                         "(1) has a frame period to analyse", line=mode.line)
    advanced = _last(cfg, "advFrameCfg", required=False)
    if advanced is not None:
        raise InputError(src, "advFrameCfg: advanced (sub-)frames are not supported by the "
                         "profile maths, use frameCfg", line=advanced.line)
    frame = _last(cfg, "frameCfg", required=True)
    channel = _last(cfg, "channelCfg", required=True)
    assert frame is not None and channel is not None
    fv = frame.values
    first, last = int(fv["chirpStartIdx"]), int(fv["chirpEndIdx"])
    if not 0 <= first <= last <= MAX_CHIRP_INDEX:
        raise InputError(src, f"frameCfg chirps {first}..{last} are not a range within "
                         f"0..{MAX_CHIRP_INDEX}", line=frame.line)
    num_loops = int(_positive(frame, "numLoops", src))
    frame_period_s = _positive(frame, "framePeriodicity", src) * _MS
    chirps: list[CfgCommand] = []
    for idx in range(first, last + 1):
        covering = [c for c in cfg.named("chirpCfg")
                    if c.values["startIdx"] <= idx <= c.values["endIdx"]]
        if not covering:
            raise InputError(src, f"frameCfg uses chirp {idx}, which no chirpCfg defines",
                             line=frame.line)
        chirps.append(covering[-1])
    profile_ids = sorted({int(c.values["profileId"]) for c in chirps})
    if len(profile_ids) > 1:
        raise InputError(src, f"the frame's chirps use profiles {profile_ids}: the profile "
                         "maths needs one profile per frame", line=frame.line)
    profiles = [p for p in cfg.named("profileCfg")
                if p.values["profileId"] == profile_ids[0]]
    if not profiles:
        raise InputError(src, f"chirpCfg uses profile {profile_ids[0]}, which no profileCfg "
                         "defines", line=chirps[0].line)
    return _FrameChirps(frame=frame, channel=channel, profile=profiles[-1], chirps=tuple(chirps), first=first,
                        num_loops=num_loops, frame_period_s=frame_period_s,
                        dialect="mcuplus" if "numAdcSamples" in fv else "sdk3")


def _chirp(prof: CfgCommand, src: str) -> _Chirp:
    return _Chirp(f_c=_positive(prof, "startFreq", src) * _GHZ,
                  slope=_positive(prof, "freqSlopeConst", src) * _MHZ_PER_US,
                  f_s=_positive(prof, "digOutSampleRate", src) * _KSPS,
                  n_samples=int(_positive(prof, "numAdcSamples", src)),
                  idle_s=_nonnegative(prof, "idleTime", src) * _US,
                  adc_start_s=_nonnegative(prof, "adcStartTime", src) * _US,
                  ramp_s=_positive(prof, "rampEndTime", src) * _US)


def _antennas(cfg: RadarCfg, fc: _FrameChirps, problems: list[str],
              notes: list[str]) -> _Antennas:
    """N_rx from channelCfg; N_tx the TX the frame's chirps use; the Doppler slots: TDM
    (one TX a chirp, N_tx = chirps per loop in the letter's dv) or DDM
    (ddmPhaseShiftAntOrder: all TX at once, the spectrum split into N_tx + empty
    sub-bands, :data:`DDM_EMPTY_SUBBANDS`)."""
    src = cfg.source
    channel = fc.channel
    cv = channel.values
    rx_mask, tx_mask = int(cv["rxChannelEn"]), int(cv["txChannelEn"])
    n_rx = rx_mask.bit_count()
    if n_rx == 0:
        raise InputError(src, "channelCfg enables no receiver", line=channel.line)
    indexed = list(zip(range(fc.first, fc.first + len(fc.chirps)), fc.chirps, strict=True))
    used = 0
    for idx, chirp in indexed:
        mask = int(chirp.values["txEnable"])
        if mask & ~tx_mask:
            problems.append(f"line {chirp.line}: chirp {idx} transmits on TX mask "
                            f"{mask:#06b}, channelCfg (line {channel.line}) enables only "
                            f"{tx_mask:#06b}")
        used |= mask & tx_mask
    n_tx = used.bit_count()
    if n_tx == 0:
        raise InputError(src, "the frame's chirps transmit on no TX that channelCfg enables",
                         line=fc.frame.line)
    chirps_per_loop = len(fc.chirps)
    chirps_per_frame = chirps_per_loop * fc.num_loops
    ddm = _last(cfg, "ddmPhaseShiftAntOrder", required=False)
    if ddm is None:
        mimo, slots = "tdm", chirps_per_loop
        multi = [f"{i} ({int(c.values['txEnable']):#06b})" for i, c in indexed
                 if int(c.values["txEnable"]).bit_count() > 1]
        if multi:
            problems.append(f"chirps {', '.join(multi)} transmit on several TX at once "
                            "without ddmPhaseShiftAntOrder: TDM-MIMO needs one TX per chirp")
        if chirps_per_loop != n_tx:
            notes.append(f"{chirps_per_loop} chirps per loop but {n_tx} TX: N_tx in the "
                         "letter's dv counts chirps per loop")
    else:
        mimo = "ddm"
        empty = DDM_EMPTY_SUBBANDS.get(n_tx)
        if empty is None:
            raise InputError(src, f"DDM needs 2, 3 or 4 TX (TI MmwDemo_getNumEmptySubBands), "
                             f"the chirps use {n_tx}", line=ddm.line)
        slots = n_tx + empty
        if chirps_per_frame < slots:
            raise InputError(src, f"DDM: {chirps_per_frame} chirps per frame are fewer than "
                             f"the {slots} Doppler sub-bands", line=fc.frame.line)
        notes.append(f"DDM (line {ddm.line}): {n_tx} TX share the Doppler spectrum with "
                     f"{empty} empty sub-band(s); dv and v_rad use {slots} sub-bands where "
                     "the letter's TDM equation has N_tx")
        if chirps_per_frame % slots:
            problems.append(f"DDM: {chirps_per_frame} chirps per frame do not split into "
                            f"{slots} Doppler sub-bands")
    return _Antennas(n_rx=n_rx, n_tx=n_tx, mimo=mimo, slots=slots,
                     n_d=chirps_per_frame // slots)


def _chirp_period_s(fc: _FrameChirps, ch: _Chirp, notes: list[str], src: str) -> float:
    """T_c = idle time + ramp end time, the chirps' idleTimeVar averaged over the loop."""
    idle_var_s = [float(c.values["idleTimeVar"]) * _US for c in fc.chirps]
    chirp_period_s = ch.idle_s + ch.ramp_s + sum(idle_var_s) / len(idle_var_s)
    if not chirp_period_s > 0:
        raise InputError(src, f"the chirps' idleTimeVar make T_c {chirp_period_s / _US:g} us, "
                         "not positive", line=fc.chirps[0].line)
    if any(v != idle_var_s[0] for v in idle_var_s):
        notes.append("the chirps' idleTimeVar differ: T_c is their mean and the slow-time "
                     "sampling is not uniform")
    return chirp_period_s


def _sweep_hz(fc: _FrameChirps, ch: _Chirp) -> tuple[float, float]:
    """The lowest and highest frequency the frame's chirps sweep [Hz]."""
    top = max((ch.f_c + float(c.values["startFreqVar"]))
              + (ch.slope + float(c.values["freqSlopeVar"]) * _KHZ_PER_US) * ch.ramp_s
              for c in fc.chirps)
    bottom = min(ch.f_c + float(c.values["startFreqVar"]) for c in fc.chirps)
    return bottom, top


def _sanity(fc: _FrameChirps, ch: _Chirp, chirping_s: float, chirps_per_frame: int,
            chirp_period_s: float, sweep_hz: tuple[float, float], problems: list[str],
            notes: list[str]) -> None:
    """The ADC window inside the ramp, the chirps inside the frame, the RF in the band."""
    prof, frame = fc.profile, fc.frame
    adc_window_s = ch.n_samples / ch.f_s
    for chirp in fc.chirps:
        start = ch.adc_start_s + float(chirp.values["adcStartTimeVar"]) * _US
        if start + adc_window_s > ch.ramp_s:
            problems.append(f"line {prof.line}: ADC samples {start / _US:.2f} us + "
                            f"{ch.n_samples}/{ch.f_s / _KSPS:g} ksps = "
                            f"{(start + adc_window_s) / _US:.2f} us, past the ramp end "
                            f"{ch.ramp_s / _US:g} us (chirp line {chirp.line})")
            break
    if chirping_s > fc.frame_period_s:
        problems.append(f"line {frame.line}: {chirps_per_frame} chirps x T_c "
                        f"{chirp_period_s / _US:g} us = {chirping_s / _MS:.3f} ms exceed the "
                        f"frame period {fc.frame_period_s / _MS:g} ms")
    bottom, top = sweep_hz
    if bottom < BAND_MIN_HZ or top > BAND_MAX_HZ:
        problems.append(f"line {prof.line}: the chirps sweep {bottom / _GHZ:.3f}-"
                        f"{top / _GHZ:.3f} GHz, outside {BAND_MIN_HZ / _GHZ:g}-"
                        f"{BAND_MAX_HZ / _GHZ:g} GHz")
    fv = frame.values
    if fc.dialect == "mcuplus" and int(fv["numAdcSamples"]) not in (ch.n_samples,
                                                                      ch.n_samples // 2):
        notes.append(f"line {frame.line}: frameCfg numAdcSamples {int(fv['numAdcSamples'])} "
                     f"is neither N = {ch.n_samples} nor N/2 (TI's tools write N/2 for real "
                     "sampling)")


def derive_profile(cfg: RadarCfg) -> RadarProfile:
    """The physical profile of a parsed ``.cfg``.

    Equations of the letter, section IV-A (Mandaokar and Rinner), with T_c = idle time +
    ramp end time, N_D = chirps per TX channel and f_c the profile's start frequency::

        dR    = c f_s / (2 S N)          R = c f_s / (2 S)
        dv    = c / (2 f_c T_c N_D N_tx)  v_rad = dv N_D / 2

    For a TDM frame N_tx is the number of chirps per loop (one TX each) and N_D the
    number of loops. For a DDM frame (ddmPhaseShiftAntOrder present) all TX chirp at
    once and TI's chain splits the Doppler spectrum into N_tx + empty sub-bands
    (:data:`DDM_EMPTY_SUBBANDS`); those sub-bands take N_tx's place. Raises
    :class:`InputError` when a required line is missing or a value makes the maths
    meaningless; softer inconsistencies go to ``problems`` and ``notes``. The
    quantities come one concept at a time: the frame's chirps (:func:`_frame_chirps`),
    the chirp (:func:`_chirp`), the antennas and Doppler slots (:func:`_antennas`),
    the chirp period (:func:`_chirp_period_s`), the sanity checks (:func:`_sanity`),
    the sampling, then the letter's equations.
    """
    src = cfg.source
    problems: list[str] = []
    notes: list[str] = []
    fc = _frame_chirps(cfg)
    ch = _chirp(fc.profile, src)
    ant = _antennas(cfg, fc, problems, notes)
    chirps_per_loop = len(fc.chirps)
    chirps_per_frame = chirps_per_loop * fc.num_loops
    chirp_period_s = _chirp_period_s(fc, ch, notes, src)
    adc_window_s = ch.n_samples / ch.f_s
    chirping_s = chirps_per_frame * chirp_period_s
    sweep = _sweep_hz(fc, ch)
    _sanity(fc, ch, chirping_s, chirps_per_frame, chirp_period_s, sweep, problems, notes)

    adc = _last(cfg, "adcCfg", required=False)
    if adc is None:
        real = False
        notes.append("no adcCfg line: complex sampling assumed")
    else:
        real = int(adc.values["adcOutputFmt"]) == 0

    # The letter's equations.
    c = SPEED_OF_LIGHT_MPS
    f_c, slope, f_s, n_samples = ch.f_c, ch.slope, ch.f_s, ch.n_samples
    n_d, slots = ant.n_d, ant.slots
    range_res = c * f_s / (2.0 * slope * n_samples)
    max_range = c * f_s / (2.0 * slope)
    if_max_range = max_range / 2.0 if real else max_range
    if adc is not None and real:
        notes.append(f"line {adc.line}: real sampling: the ADC resolves beat "
                     f"frequencies up to f_s/2, ranges up to c f_s/(4 S) = "
                     f"{if_max_range:.1f} m, half of R")
    range_bins = _next_pow2(n_samples) // (2 if real else 1)
    vel_res = c / (2.0 * f_c * chirp_period_s * n_d * slots)
    v_rad = vel_res * n_d / 2.0
    doppler_bins = _next_pow2(n_d)
    doppler_bin = c / (2.0 * f_c * chirp_period_s * doppler_bins * slots)

    gui = _gui(cfg, problems)
    cfar_range, cfar_doppler = _cfar(cfg, notes, problems)
    return RadarProfile(
        source=src, cli_dialect=fc.dialect, mimo=ant.mimo, carrier_frequency_hz=f_c,
        slope_hz_per_s=slope, sample_rate_hz=f_s, num_adc_samples=n_samples,
        real_sampling=real, idle_time_s=ch.idle_s, adc_start_time_s=ch.adc_start_s,
        ramp_end_time_s=ch.ramp_s, chirp_period_s=chirp_period_s, adc_window_s=adc_window_s,
        sampled_bandwidth_hz=slope * adc_window_s, ramp_top_frequency_hz=sweep[1],
        n_tx=ant.n_tx, n_rx=ant.n_rx, chirps_per_loop=chirps_per_loop,
        num_loops=fc.num_loops, chirps_per_frame=chirps_per_frame, doppler_slots=slots,
        n_d=n_d, frame_period_s=fc.frame_period_s, chirping_time_s=chirping_s,
        range_resolution_m=range_res, max_range_m=max_range, if_max_range_m=if_max_range,
        range_bins=range_bins, velocity_resolution_mps=vel_res,
        max_radial_velocity_mps=v_rad, doppler_fft_bins=doppler_bins,
        doppler_bin_mps=doppler_bin, cfar_range_db=cfar_range, cfar_doppler_db=cfar_doppler,
        gui=gui, problems=tuple(problems), notes=tuple(notes))


def load_profile(path: str | Path) -> RadarProfile:
    """Parse ``path`` and derive its :class:`RadarProfile` (the daemon's start-up check)."""
    return derive_profile(parse_cfg(path))


# ------------------------------------------------------------------- UART budget
def _frame_items(profile: RadarProfile, points: int) -> list[tuple[str, int]]:
    gui = profile.gui
    items = [("frame header", FRAME_HEADER_BYTES)]
    # TI sends no TLV 1 / 7 for a frame without detections.
    if gui.detected_objects in (1, 2) and points > 0:
        items.append(("TLV 1 points", TLV_HEADER_BYTES + POINT_BYTES * points))
        if gui.detected_objects == 1:
            items.append(("TLV 7 side info", TLV_HEADER_BYTES + SIDE_INFO_BYTES * points))
    if gui.log_mag_range:
        items.append(("TLV 2 range profile",
                      TLV_HEADER_BYTES + PROFILE_BIN_BYTES * profile.range_bins))
    if gui.noise_profile:
        items.append(("TLV 3 noise profile",
                      TLV_HEADER_BYTES + PROFILE_BIN_BYTES * profile.range_bins))
    if gui.range_azimuth_heat_map:
        items.append(("TLV 4 range-azimuth heat map", TLV_HEADER_BYTES
                      + AZIMUTH_HEATMAP_BYTES * profile.range_bins * profile.n_virtual))
    if gui.range_doppler_heat_map:
        items.append(("TLV 5 range-Doppler heat map", TLV_HEADER_BYTES
                      + DOPPLER_HEATMAP_BYTES * profile.range_bins * profile.doppler_fft_bins))
    if gui.stats_info:
        items.append(("TLV 6 stats", TLV_HEADER_BYTES + STATS_BYTES))
        items.append(("TLV 9 temperature", TLV_HEADER_BYTES + TEMPERATURE_BYTES))
    total = sum(size for _, size in items)
    pad = -total % PACKET_ALIGN_BYTES
    if pad:
        items.append((f"padding to {PACKET_ALIGN_BYTES} B", pad))
    return items


def frame_bytes(profile: RadarProfile, points: int) -> int:
    """Bytes of one data-port frame with ``points`` detections under ``profile.gui``.

    40 B header + (8 + 16 n) points + (8 + 4 n) side info + whatever else guiMonitor
    enables (range / noise profile 2 B per range bin, heat maps, stats 24 B and
    temperature 28 B), padded to a multiple of 32 B (TI SDK 3.x demo documentation,
    "Output information sent to host"; matches the real xWR18xx capture byte for byte).
    """
    if points < 0:
        raise ValueError(f"points must be >= 0, got {points}")
    return sum(size for _, size in _frame_items(profile, points))


@dataclass(frozen=True)
class UartBudget:
    """What one frame costs on the data UART (8N1, 10 bits per byte)."""

    points: int
    baud: int
    bytes_per_frame: int
    transfer_s: float
    """bytes_per_frame * 10 / baud: the part of t_det spent on the wire."""
    frame_period_s: float
    fraction_of_frame: float
    fits: bool
    """The frame leaves the radar within one frame period."""
    max_points: int | None
    """Most points whose frame fits in one frame period (0 if guiMonitor sends no points,
    None if not even a frame without points fits)."""
    items: tuple[tuple[str, int], ...]
    """The frame's parts and their sizes [B]."""


def _fits(profile: RadarProfile, points: int, baud: int) -> bool:
    return frame_bytes(profile, points) * UART_BITS_PER_BYTE <= baud * profile.frame_period_s


def uart_budget(profile: RadarProfile, points: int, baud: int) -> UartBudget:
    """Price a frame of ``points`` detections at ``baud`` against the frame period.

    transfer = bytes * 10 / baud (8N1); the largest point count that fits is found by
    bisection on the (monotonic) frame size.
    """
    if baud <= 0:
        raise ValueError(f"baud must be positive, got {baud}")
    size = frame_bytes(profile, points)
    transfer = size * UART_BITS_PER_BYTE / baud
    if not _fits(profile, 0, baud):
        best: int | None = None
    elif profile.gui.detected_objects not in (1, 2):
        best = 0
    else:
        lo, hi = 0, 1 + int(baud * profile.frame_period_s) // (UART_BITS_PER_BYTE * POINT_BYTES)
        while hi - lo > 1:          # invariant: lo fits, hi does not
            mid = (lo + hi) // 2
            lo, hi = (mid, hi) if _fits(profile, mid, baud) else (lo, mid)
        best = lo
    return UartBudget(points=points, baud=baud, bytes_per_frame=size, transfer_s=transfer,
                      frame_period_s=profile.frame_period_s,
                      fraction_of_frame=transfer / profile.frame_period_s,
                      fits=_fits(profile, points, baud), max_points=best,
                      items=tuple(_frame_items(profile, points)))


# ------------------------------------------------------------- sending the cfg
def _answer_lines(raw: bytes, sent: str) -> list[str]:
    """The radar's answer without the echo of ``sent`` and without prompts."""
    lines = []
    echo_seen = False
    for part in raw.decode("ascii", "replace").replace(CLI_PROMPT, "\n").split("\n"):
        text = part.strip()
        if not text:
            continue
        if not echo_seen and " ".join(text.split()) == sent:
            echo_seen = True
            continue
        lines.append(text)
    return lines


def _prompt_ends(raw: bytes) -> bool:
    """A prompt follows some answer (a prompt before anything else is an old one)."""
    head, prompt, _ = raw.decode("ascii", "replace").rpartition(CLI_PROMPT)
    return bool(prompt) and bool(head.replace(CLI_PROMPT, "").strip())


def _verdict(lines: Iterable[str]) -> str | None:
    """"error", "done" or None (no verdict yet); an error outranks a Done."""
    verdict = None
    for text in lines:
        if any(marker in text.lower() for marker in CLI_ERROR_MARKERS):
            return "error"
        if text == CLI_DONE:
            verdict = "done"
    return verdict


class _CliSession:
    """One open CLI port: send a command, collect its answer up to the prompt."""

    def __init__(self, port: serial.Serial, prompt_grace_s: float) -> None:
        self._port = port
        self._grace_s = prompt_grace_s

    def exchange(self, command: str, timeout_s: float) -> tuple[str | None, list[str]]:
        """Send ``command``; return (verdict, answer lines) once the prompt (or, after a
        verdict, the grace period, or else the timeout) ends the answer."""
        self._port.write((command + "\n").encode("ascii"))
        deadline = time.monotonic() + timeout_s
        raw = bytearray()
        verdict: str | None = None
        verdict_at = 0.0
        while True:
            now = time.monotonic()
            wait = deadline - now
            if verdict is not None:
                wait = min(wait, verdict_at + self._grace_s - now)
            if wait <= 0:
                break
            self._port.timeout = wait
            chunk = self._port.read(1)
            if not chunk:
                continue
            raw += chunk + self._port.read(self._port.in_waiting)
            lines = _answer_lines(bytes(raw), command)
            if _prompt_ends(bytes(raw)):
                return _verdict(lines), lines
            if verdict is None:
                verdict = _verdict(lines)
                verdict_at = time.monotonic()
        lines = _answer_lines(bytes(raw), command)
        return _verdict(lines), lines


def configure_radar(port: str, cfg_path: str | Path,
                    timeout_s: float = RadarConfig.command_timeout_s, *,
                    baud: int = RadarConfig.cli_baud,
                    prompt_grace_s: float = DEFAULT_PROMPT_GRACE_S,
                    progress: Callable[[CfgCommand, list[str]], None] | None = None) -> int:
    """Send the ``.cfg`` at ``cfg_path`` to the radar's CLI UART ``port``.

    The file is parsed first (:func:`parse_cfg`: a malformed file never reaches the
    radar). Each command goes out with ``"\\n"``; the radar echoes it, answers ``Done``
    (or an error text: "Error ...", "... is not recognized ...", "Invalid usage") and
    prints its prompt ``mmwDemo:/>``. The first refusal, an answer without ``Done`` or
    no answer within ``timeout_s`` stops the run with a :class:`DoaError` naming the
    file, the line, the command and the radar's answer. ``progress(command, answer)``
    is called after each acknowledged command. Returns the number of commands sent.
    """
    cfg = parse_cfg(cfg_path)
    try:
        link = serial.Serial(port, baudrate=baud, timeout=timeout_s, write_timeout=timeout_s,
                             exclusive=True)
    except (serial.SerialException, ValueError) as exc:
        raise DoaError(f"cannot open the radar's CLI port {port}: {exc}") from None
    try:
        link.reset_input_buffer()           # a boot banner or an old prompt is not ours
        session = _CliSession(link, prompt_grace_s)
        for cmd in cfg.commands:
            where = f"{cfg.source}:{cmd.line}: {cmd.text!r}"
            try:
                verdict, answer = session.exchange(cmd.text, timeout_s)
            except serial.SerialTimeoutException:
                raise DoaError(f"{where}: could not write to {port} within {timeout_s:g} s")\
                    from None
            except serial.SerialException as exc:
                raise DoaError(f"{where}: the CLI port {port} failed: {exc}") from None
            said = " | ".join(answer)
            if verdict == "error":
                raise DoaError(f"{where}: the radar refused it: {said}")
            if verdict is None:
                if not answer:
                    raise DoaError(f"{where}: no answer within {timeout_s:g} s: is {port} "
                                   f"the radar's CLI port at {baud} baud?")
                raise DoaError(f"{where}: the radar answered {said!r} but not {CLI_DONE!r}")
            if progress is not None:
                progress(cmd, answer)
        return len(cfg.commands)
    finally:
        link.close()


_PLATFORM_NAMES = {"sdk3": "an mmWave SDK 1.x-3.x radar (xWR14xx/16xx/18xx/68xx)",
                   "mcuplus": "an MCU+ SDK radar (AWR294x/AWR2x44P)"}
_DIALECT_NAMES = {"sdk3": "TI mmWave SDK 1.x-3.x demo CLI",
                  "mcuplus": "TI MCU+ SDK demo CLI (AWR294x / AWR2x44P)"}


def _fmt_si(value: float, unit: str, digits: int) -> str:
    return f"{value:.{digits}f} {unit}"


def profile_text(p: RadarProfile, b: UartBudget) -> str:
    what = {1: "points + side info", 2: "points", 0: "no points"}.get(
        p.gui.detected_objects, f"detectedObjects={p.gui.detected_objects}")
    extras = [name for name, on in (("range profile", p.gui.log_mag_range),
                                    ("noise profile", p.gui.noise_profile),
                                    ("azimuth heat map", p.gui.range_azimuth_heat_map),
                                    ("Doppler heat map", p.gui.range_doppler_heat_map),
                                    ("stats", p.gui.stats_info)) if on]
    cfar = ", ".join(f"{name} {value:g} dB" for name, value in
                     (("range", p.cfar_range_db), ("Doppler", p.cfar_doppler_db))
                     if value is not None) or "demo defaults"
    rows = [
        ("carrier frequency", "f_c", _fmt_si(p.carrier_frequency_hz / _GHZ, "GHz", 2)),
        ("chirp slope", "S", _fmt_si(p.slope_hz_per_s / _MHZ_PER_US, "MHz/us", 3)),
        ("ADC", "f_s, N", f"{p.sample_rate_hz / _KSPS:g} ksps, {p.num_adc_samples} samples"
         f" ({'real' if p.real_sampling else 'complex'})"),
        ("chirp period", "T_c", f"{p.chirp_period_s / _US:.2f} us (idle "
         f"{p.idle_time_s / _US:g} + ramp {p.ramp_end_time_s / _US:g})"),
        ("antennas", "N_tx x N_rx", f"{p.n_tx} x {p.n_rx} ({p.mimo.upper()}-MIMO)"),
        ("chirps per frame", "", f"{p.chirps_per_frame} = {p.chirps_per_loop} x "
         f"{p.num_loops} loops, N_D = {p.n_d}"),
        ("frame period", "T_f", f"{p.frame_period_s / _MS:g} ms (chirping "
         f"{p.chirping_time_s / _MS:.2f} ms)"),
        ("range resolution", "dR = c f_s / (2 S N)",
         f"{p.range_resolution_m:.2f} m ({p.range_resolution_m * 100:.1f} cm)"),
        ("maximum range", "R = c f_s / (2 S)", _fmt_si(p.max_range_m, "m", 1)),
        ("velocity resolution", "dv = c / (2 f_c T_c N_D N_tx)",
         _fmt_si(p.velocity_resolution_mps, "m/s", 3)),
        ("max radial velocity", "v_rad = dv N_D / 2",
         f"+-{p.max_radial_velocity_mps:.1f} m/s"),
        ("Doppler FFT bin", "", f"{p.doppler_bin_mps:.3f} m/s ({p.doppler_fft_bins}-point "
         "FFT: the demo's dopplerIdx unit)"),
        ("CFAR threshold", "", cfar),
    ]
    width = max(len(r[0]) for r in rows)
    eq_width = max(len(r[1]) for r in rows)
    dialect = _DIALECT_NAMES.get(p.cli_dialect, p.cli_dialect)
    out = [f"{p.source}: {dialect}"]
    out += [f"  {name:<{width}}  {eq:<{eq_width}}  {value}" for name, eq, value in rows]
    fit = "fits" if b.fits else "DOES NOT FIT"
    most = ("not even a frame without points fits" if b.max_points is None
            else f"at most {b.max_points} points fit")
    out.append(f"data UART ({what}{', ' + ', '.join(extras) if extras else ''}):")
    out.append(f"  {b.points} points: {b.bytes_per_frame} B/frame, "
               f"{b.transfer_s / _MS:.2f} ms at {b.baud} baud (8N1) = "
               f"{100 * b.fraction_of_frame:.0f} % of T_f: {fit}; {most}")
    out += [f"  PROBLEM: {text}" for text in p.problems]
    out += [f"  note: {text}" for text in p.notes]
    return "\n".join(out) + "\n"


def data_baud_note(profile: RadarProfile, baud: int, given: bool) -> tuple[int, str | None]:
    """(the baud to price the frame at, a note) for ``baud`` against the rates the
    radar's demo sends at (:data:`DATA_BAUDS`). ``given``: the user asked for ``baud``
    (it is priced as asked); otherwise (radar.data_baud) a rate the platform does not
    run is replaced by the platform's usual one."""
    rates = DATA_BAUDS.get(profile.cli_dialect)
    if not rates or baud in rates:
        return baud, None
    name = _PLATFORM_NAMES.get(profile.cli_dialect, profile.cli_dialect)
    runs = " or ".join(f"{r:,}" for r in rates)
    if given:
        return baud, (f"--baud {baud:,}: the data port of {name} runs at {runs} baud, "
                      "not this")
    return rates[0], (f"radar.data_baud = {baud:,} is not a rate the data port of {name} "
                      f"runs ({runs}): priced at {rates[0]:,} (set radar.data_baud to the "
                      "radar's)")


@dataclass(frozen=True)
class AvoidanceLimits:
    """What a radar profile lets the avoidance do (:func:`avoidance_limits`)."""

    obstacle_speed_mps: float
    """v: bounds.obstacle_speed_mps, the closing speed the profile is checked for."""
    track_from_m: float
    """d_need(v): the range from which an obstacle at v must be tracked."""
    seen_to_m: float
    """The range the pipeline sees: min(the profile's R, detection.max_range_m)."""
    served_speed_mps: float | None
    """The fastest closing speed both measured and seen in time; None where the
    maximum radial velocity is not known (a capture without its .cfg)."""
    problems: tuple[str, ...]


def avoidance_limits(cfg: Config, frame_period_s: float,
                     max_radial_velocity_mps: float | None = None,
                     max_range_m: float | None = None) -> AvoidanceLimits:
    """Whether a profile (T_f, v_rad, R; None: unknown) serves the avoidance of an
    obstacle closing at v = ``bounds.obstacle_speed_mps``. Three rules:

    - **Doppler**: radial velocities beyond +-v_rad alias (letter eq. 4), so v <= v_rad;
    - **range**: the trigger fires once the obstacle could arrive within k_t t_move,
      t_move = t_d + t_lag + sqrt(2 R_sum / a_lat) (``avoidance.timing_margin``,
      ``actuation_delay_s``, ``actuation_lag_s``, ``lateral_accel_mps2``), and its
      first track comes up to one frame and t_end after it enters the view, so it
      must be seen from d_need = v (T_f + t_end + k_t t_move) (the letter's eq. 2
      with the vehicle's measured response), within min(R, ``detection.max_range_m``);
    - **frame period**: the barrier plans on its next decision acting within
      ``avoidance.decision_latency_s`` (one frame plus t_end); T_f + t_end beyond
      that leaves it without a decision for longer than it plans.
    """
    av, b = cfg.avoidance, cfg.bounds
    v = b.obstacle_speed_mps
    t_move = (av.actuation_delay_s + av.actuation_lag_s
              + math.sqrt(2.0 * av.r_sum_m / av.lateral_accel_mps2))
    per_mps = frame_period_s + b.t_end_s + av.timing_margin * t_move   # d_need / v
    seen = cfg.detection.max_range_m if max_range_m is None else min(
        max_range_m, cfg.detection.max_range_m)
    problems = []
    if max_radial_velocity_mps is not None and max_radial_velocity_mps < v:
        problems.append(
            f"its maximum radial velocity +-{max_radial_velocity_mps:.1f} m/s cannot "
            f"measure an obstacle closing at {v:g} m/s (bounds.obstacle_speed_mps, a "
            "thrown ball): faster radial velocities alias to wrong ones")
    if v * per_mps > seen:
        where = ("its maximum range" if max_range_m is not None
                 and max_range_m <= cfg.detection.max_range_m else "detection.max_range_m")
        problems.append(
            f"an obstacle closing at {v:g} m/s must be tracked from {v * per_mps:.1f} m "
            f"(a frame of {frame_period_s * 1e3:.3g} ms, t_end, and {av.timing_margin:g} x "
            f"{t_move:.2f} s for the vehicle to move R_sum), beyond {where} "
            f"({seen:.1f} m)")
    if frame_period_s + b.t_end_s > av.decision_latency_s * (1.0 + PROFILE_TOLERANCE):
        problems.append(
            f"its frame period {frame_period_s * 1e3:.3g} ms: the barrier plans on the "
            f"next decision acting within avoidance.decision_latency_s = "
            f"{av.decision_latency_s * 1e3:.3g} ms (one frame plus t_end); it comes "
            f"{(frame_period_s + b.t_end_s) * 1e3:.3g} ms later")
    served = None
    if max_radial_velocity_mps is not None:
        served = min(max_radial_velocity_mps, seen / per_mps)
    return AvoidanceLimits(v, v * per_mps, seen, served, tuple(problems))


def profile_overrides(profile: RadarProfile) -> dict[str, dict[str, float]]:
    """The configuration keys that describe a radar's profile, set to ``profile``'s
    values (as TOML tables): its frame period and resolutions, and the point limits
    beyond which a point is damage (the range its ADC resolves and its maximum radial
    velocity, with :data:`PROFILE_TOLERANCE` for rounding)."""
    slack = 1.0 + PROFILE_TOLERANCE
    return {"radar": {"frame_period_s": profile.frame_period_s,
                      "max_point_range_m": profile.if_max_range_m * slack,
                      "max_point_speed_mps": profile.max_radial_velocity_mps * slack},
            "detection": {"range_resolution_m": profile.range_resolution_m,
                          "velocity_resolution_mps": profile.velocity_resolution_mps}}


def limits_text(limits: AvoidanceLimits) -> list[str]:
    served = ("" if limits.served_speed_mps is None else
              f"serves obstacles closing at up to {limits.served_speed_mps:.1f} m/s; ")
    out = [f"avoidance: {served}one at {limits.obstacle_speed_mps:g} m/s must be tracked "
           f"from {limits.track_from_m:.1f} m, the pipeline sees to {limits.seen_to_m:.1f} m"]
    out += [f"  CANNOT SERVE THE AVOIDANCE: {text}" for text in limits.problems]
    return out


# ------------------------------------------------------- profile vs configuration
#: Relative difference above which a config value no longer describes the radar.
PROFILE_TOLERANCE = 0.05


def config_mismatches(profile: RadarProfile, config: Config,
                      tolerance: float = PROFILE_TOLERANCE) -> list[str]:
    """Where the configuration's view of the radar disagrees with ``profile``.

    Detection derives each candidate's covariance from ``detection.range_resolution_m``
    and ``detection.velocity_resolution_mps``, and the daemon expects a frame every
    ``radar.frame_period_s``: a radar configured otherwise makes those covariances
    dishonest and the silence detection wrong. Also reports a point budget
    (``radar.max_points``) that cannot leave the radar within one frame period at
    ``radar.data_baud``. Each entry names the config key, both values and the cfg.
    """
    checks = (("detection.range_resolution_m", config.detection.range_resolution_m,
               profile.range_resolution_m, "m"),
              ("detection.velocity_resolution_mps", config.detection.velocity_resolution_mps,
               profile.velocity_resolution_mps, "m/s"),
              ("radar.frame_period_s", config.radar.frame_period_s, profile.frame_period_s,
               "s"))
    out = []
    for key, configured, actual, unit in checks:
        if actual > 0 and abs(configured - actual) > tolerance * actual:
            out.append(f"{key} = {configured:g} {unit}, but {profile.source} gives "
                       f"{actual:.4g} {unit}")
    budget = uart_budget(profile, config.radar.max_points, config.radar.data_baud)
    if not budget.fits:
        out.append(f"radar.max_points = {config.radar.max_points} points take "
                   f"{budget.transfer_s * 1e3:.2f} ms at radar.data_baud = "
                   f"{config.radar.data_baud}, longer than the frame period "
                   f"({profile.frame_period_s * 1e3:g} ms; at most {budget.max_points} fit)")
    return out
