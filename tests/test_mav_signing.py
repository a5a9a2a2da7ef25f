"""MAVLink 2 signing on the flight-controller link (docs/mavlink-signing.md): the key file, our
signatures against pymavlink's, the forged-timestamp lockout of pymavlink 2.4.x and why ours is
immune, unsigned / wrongly signed / replayed frames dropped and counted on both sides, and the
emulator that, once keyed, no longer obeys unsigned overrides. Mostly in memory and simulated
time; then `usv-hil serve` with a key over a pty, a real usv-onboard on the rig, and ArduPilot
Rover SITL where it is installed."""

from __future__ import annotations

import ast
import csv
import hashlib
import json
import os
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
import yaml
from hypothesis import given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from hil.fc_emulator import EmulatorConfig, FlightControllerEmulator, SensorSnapshot
from hil.scenario import load_scenario, resolve_mapping
from hil.serve import serve
from hil.shipfiles import ship_file_for
from onboard.app.cli import main as onboard_main
from onboard.app.config import load_ship
from onboard.core.schema import ConfigError, deep_merge
from onboard.io.fc_messages import Heartbeat
from onboard.io.fc_session import FcSession
from onboard.io.link_config import LinkConfig, SigningConfig
from onboard.io.mav_signing import (
    MAX_TIMESTAMP,
    NEW_STREAM_WINDOW,
    SIGNING_EPOCH_UNIX_S,
    MavSigner,
    SigningKeyError,
    key_from_passphrase,
    load_key_file,
    parse_key,
    signing_timestamp,
    x25crc,
)
from onboard.io.mavframes import sign_frame
from onboard.io.mavlink_link import FlightControllerLink

ROOT = Path(__file__).resolve().parents[1]
SITL = ROOT.parent / "shared" / "ardupilot-sitl"
KEY = bytes.fromhex("5f1e0c7a9b3d2e4f60718293a4b5c6d7e8f9011223344556677889900aabbccd")
WRONG_KEY = key_from_passphrase("not the boat's key")
T0_UNIX_S = 1_760_000_000.0  # October 2025
SENSORS = SensorSnapshot(lat_deg=59.91, lon_deg=10.76, vn_mps=1.0, yaw_rad=0.3)
CFG = LinkConfig(device="never-opened")
DT_S = 0.01
SIGNING_DROPS = {"drop_unsigned", "drop_bad_signature", "drop_replay", "drop_too_many_streams"}


class Node:
    """Another MAVLink node making whole frames with pymavlink's encoder, unsigned, or signed by
    our signer (``signer``) or by pymavlink's own (``pymavlink_key``)."""

    def __init__(self, sysid: int, compid: int, signer: MavSigner | None = None,
                 pymavlink_key: bytes | None = None, timestamp: int = 0) -> None:  # fmt: skip
        self.frames: list[bytes] = []
        self.signer = signer
        self.mav: Any = mavlink2.MAVLink(self, srcSystem=sysid, srcComponent=compid)
        if pymavlink_key is not None:
            self.mav.signing.secret_key = pymavlink_key
            self.mav.signing.sign_outgoing = True
            self.mav.signing.timestamp = timestamp

    def write(self, buf: bytes) -> None:
        frame = bytes(buf)
        self.frames.append(frame if self.signer is None else sign_frame(self.signer, frame))

    def take(self) -> bytes:
        data = b"".join(self.frames)
        self.frames.clear()
        return data

    def fc_heartbeat(self, armed: bool = False) -> bytes:
        base_mode = 1 | (128 if armed else 0)
        self.mav.heartbeat_send(mavlink2.MAV_TYPE_SURFACE_BOAT,
                                mavlink2.MAV_AUTOPILOT_ARDUPILOTMEGA, base_mode, 0, 4)  # fmt: skip
        return self.take()

    def override(self, ch1_us: int, ch3_us: int) -> bytes:
        self.mav.rc_channels_override_send(1, 1, ch1_us, 65535, ch3_us, *[65535] * 5, *[0] * 10)
        return self.take()


def fc_signer(timestamp: int) -> MavSigner:
    """The flight controller's side (system 1, component 1), its own signing time."""
    return MavSigner(KEY, link_id=2, timestamp=timestamp)


def forged_heartbeat(sysid: int, compid: int, link_id: int, timestamp: int) -> bytes:
    """What an attacker without the key can put on the link: a well-formed frame (its CRC is
    right) claiming to be from (sysid, compid, link_id), with any timestamp and a signature
    that cannot be the key holder's."""
    return Node(sysid, compid, MavSigner(WRONG_KEY, link_id=link_id, timestamp=timestamp)
                ).fc_heartbeat()  # fmt: skip


def session(clock: list[float] | None = None) -> FcSession:
    wall = clock if clock is not None else [T0_UNIX_S]
    return FcSession(CFG, signer=MavSigner(KEY, clock_unix_s=lambda: wall[0]))


def heartbeats(tel: list[Any]) -> list[Heartbeat]:
    return [m for m in tel if isinstance(m, Heartbeat)]


# ---- the key file --------------------------------------------------------------------------


def test_a_key_is_64_hex_characters_and_nothing_else() -> None:
    assert parse_key(KEY.hex().encode() + b"\n") == KEY
    assert parse_key(b"  " + KEY.hex().upper().encode() + b"  \n") == KEY
    for bad, why in (
        (KEY.hex()[:-2].encode(), "62 characters"),
        (KEY.hex()[:-1].encode() + b"g", "non-hex"),
        (b"0" * 64, "all zeros"),
        (KEY, "binary"),  # the raw 32 bytes are not the format
        (b"", "0 characters"),
    ):
        with pytest.raises(SigningKeyError, match=why):
            parse_key(bad)
    # MAVProxy's `signing setup PASSPHRASE` gives the FC the SHA-256 of the passphrase.
    assert key_from_passphrase("harbour") == hashlib.sha256(b"harbour").digest()


def _key_file(tmp_path: Path, mode: int, name: str = "ship1.key") -> Path:
    path = tmp_path / name
    path.write_text(KEY.hex() + "\n")
    path.chmod(mode)
    return path


def test_a_key_file_open_to_group_or_others_is_refused_naming_the_file_and_the_fix(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    assert load_key_file(_key_file(tmp_path, 0o600)) == KEY
    assert load_key_file(_key_file(tmp_path, 0o400)) == KEY
    for mode, word in ((0o644, "read"), (0o640, "read"), (0o604, "read"), (0o620, "write")):
        path = _key_file(tmp_path, mode)
        with pytest.raises(SigningKeyError) as exc:
            load_key_file(path)
        text = str(exc.value)
        assert text == (
            f"{path}: mode {mode:04o} lets its group or others {word} the signing key: "
            f"chmod 600 {path}"
        )
    with pytest.raises(SigningKeyError, match="no such file"):
        load_key_file(tmp_path / "absent.key")
    with pytest.raises(SigningKeyError, match="not a regular file"):
        load_key_file(tmp_path)
    os.mkfifo(tmp_path / "fifo.key", 0o600)
    with pytest.raises(SigningKeyError, match="not a regular file"):
        load_key_file(tmp_path / "fifo.key")  # and does not wait for a writer
    unreadable = _key_file(tmp_path, 0o000, "unreadable.key")
    if os.geteuid() == 0:  # root reads any file: what another user meets, simulated
        real_open = os.open

        def denied(path: str, flags: int, *args: Any) -> int:
            if path == str(unreadable):
                raise PermissionError(13, "Permission denied", path)
            return real_open(path, flags, *args)

        monkeypatch.setattr(os, "open", denied)
    with pytest.raises(SigningKeyError, match=f"cannot read it .*chmod 600 {unreadable}"):
        load_key_file(unreadable)


def _ship_file(tmp_path: Path, key_file: str) -> Path:
    ship = yaml.safe_load((ROOT / "config" / "single-boat.yaml").read_text())
    ship["vessel"] = str(ROOT / "config" / ship["vessel"])
    ship["link"]["signing"] = {"key_file": key_file}
    path = tmp_path / "ship1.yaml"
    path.write_text(yaml.safe_dump(ship))
    return path


def test_the_ship_file_names_its_key_relative_to_itself_and_a_public_key_refuses_it(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    key = _key_file(tmp_path, 0o600)
    ship = load_ship(_ship_file(tmp_path, "ship1.key"))
    assert ship.config.link.signing == SigningConfig(key_file=str(key))
    assert load_ship(_ship_file(tmp_path, str(key))).config.link.signing == ship.config.link.signing
    # A signed link's frames go out signed: the link reads the key the loader checked.
    link = FlightControllerLink(ship.config.link, wall_clock_s=lambda: T0_UNIX_S)
    link.session.send_heartbeat()
    frames = link.session.take_outbox()
    rx: Any = mavlink2.MAVLink(None)
    rx.signing.secret_key = KEY
    assert all(rx.decode(bytearray(f)).get_signed() for f in frames)
    assert int.from_bytes(frames[0][-12:-6], "little") == signing_timestamp(T0_UNIX_S)

    key.chmod(0o644)
    with pytest.raises(ConfigError) as exc:
        load_ship(_ship_file(tmp_path, "ship1.key"))
    assert exc.value.key == "link.signing.key_file"
    assert f"chmod 600 {key}" in str(exc.value)
    # usv-onboard refuses to start (and --check to pass) with one line naming both files.
    code = onboard_main(["--config", str(tmp_path / "ship1.yaml"), "--check", "--no-records-probe"])
    err = capsys.readouterr().err.strip()
    assert code == 2 and "\n" not in err
    assert err == (
        f"usv-onboard: config error: {tmp_path / 'ship1.yaml'}: link.signing.key_file: {key}: "
        f"mode 0644 lets its group or others read the signing key: chmod 600 {key}"
    )


def test_check_says_whether_the_link_is_signed_and_with_which_key(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    key = _key_file(tmp_path, 0o600)
    args = ["--config", str(_ship_file(tmp_path, "ship1.key")), "--check", "--no-records-probe"]
    assert onboard_main(args) == 0
    line = next(x for x in capsys.readouterr().out.splitlines() if x.startswith("fc signing"))
    fingerprint = hashlib.sha256(KEY).hexdigest()[:16]
    assert line == (
        f"fc signing  on, key {key} (fingerprint {fingerprint}): every frame sent signed, "
        "unsigned or badly signed frames dropped"
    )
    # A file checked for another machine: the key is not read, and not needed.
    key.unlink()
    assert onboard_main([*args, "--no-keys-probe"]) == 0
    out = capsys.readouterr().out
    assert f"fc signing  on, key {key} (not read: --no-keys-probe)" in out.splitlines()
    plain = ROOT / "config" / "single-boat.yaml"
    assert onboard_main(["--config", str(plain), "--check", "--no-records-probe"]) == 0
    assert "fc signing  off: frames unsigned" in capsys.readouterr().out


# ---- the signature -------------------------------------------------------------------------


def test_our_signatures_are_pymavlinks_and_the_specs() -> None:
    ours = Node(255, 191, MavSigner(KEY, link_id=3, timestamp=123_456)).fc_heartbeat()
    # The spec: signed flag, 13-byte block (link id, 48-bit timestamp, the first 6 bytes of
    # SHA-256(key + everything before them)), the CRC over the header with the flag set.
    assert ours[2] & 1 and ours[-13] == 3
    assert int.from_bytes(ours[-12:-6], "little") == 123_456
    assert ours[-6:] == hashlib.sha256(KEY + ours[:-6]).digest()[:6]
    crc_extra = mavlink2.MAVLink_heartbeat_message.crc_extra
    assert int.from_bytes(ours[-15:-13], "little") == x25crc(ours[1:-15] + bytes((crc_extra,)))
    # pymavlink, keyed, accepts it (it checks the CRC and the signature); with another key not.
    rx: Any = mavlink2.MAVLink(None)
    rx.signing.secret_key = KEY
    assert rx.decode(bytearray(ours)).get_signed()
    rx_wrong: Any = mavlink2.MAVLink(None)
    rx_wrong.signing.secret_key = WRONG_KEY
    with pytest.raises(mavlink2.MAVError):
        rx_wrong.decode(bytearray(ours))
    # And ours accepts what pymavlink's own signer makes.
    theirs = Node(1, 1, pymavlink_key=KEY, timestamp=200_000).fc_heartbeat()
    assert MavSigner(KEY).check(theirs) == "ok"
    assert MavSigner(WRONG_KEY).check(theirs) == "bad-signature"
    assert signing_timestamp(SIGNING_EPOCH_UNIX_S + 1.5) == 150_000
    assert signing_timestamp(0.0) == 0 and signing_timestamp(float("nan")) == 0


def test_our_timestamps_start_at_the_wall_clock_and_only_go_up() -> None:
    wall = [T0_UNIX_S]
    signer = MavSigner(KEY, clock_unix_s=lambda: wall[0])
    node = Node(255, 191, signer)

    def sent_timestamp() -> int:
        return int.from_bytes(node.fc_heartbeat()[-12:-6], "little")

    first = sent_timestamp()
    assert first == signing_timestamp(T0_UNIX_S)
    same_instant = [sent_timestamp() for _ in range(5)]
    assert same_instant == list(range(first + 1, first + 6))  # strictly increasing
    wall[0] -= 3600.0  # the clock is set back (NTP, a fake hardware clock): never backwards
    assert sent_timestamp() == first + 6
    wall[0] = T0_UNIX_S + 10.0
    assert sent_timestamp() == signing_timestamp(T0_UNIX_S + 10.0)
    # A verified frame from a peer whose time is ahead raises ours (a companion that booted
    # with a wrong clock catches up with the FC's signing time); a forged one does not.
    ahead = signing_timestamp(T0_UNIX_S + 600.0)
    assert signer.check(forged_heartbeat(1, 1, 0, MAX_TIMESTAMP)) == "bad-signature"
    assert sent_timestamp() < ahead
    assert signer.check(Node(1, 1, fc_signer(ahead)).fc_heartbeat()) == "ok"
    assert sent_timestamp() == ahead  # at least the peer's (another stream: no clash)
    assert sent_timestamp() == ahead + 1
    # Without a clock (a computer before its time is set reads 1970): it counts from there.
    cold = Node(255, 191, MavSigner(KEY, clock_unix_s=lambda: 0.0))
    assert [int.from_bytes(cold.fc_heartbeat()[-12:-6], "little") for _ in range(3)] == [0, 1, 2]


# ---- the forged-timestamp lockout ----------------------------------------------------------


def test_one_forged_far_future_frame_locks_pymavlink_out_but_not_us() -> None:
    fc = Node(1, 1, fc_signer(signing_timestamp(T0_UNIX_S)))
    genuine_before = fc.fc_heartbeat()
    forged = forged_heartbeat(1, 1, 2, MAX_TIMESTAMP - 1)  # the FC's own stream, near 2^48
    genuine_after = [fc.fc_heartbeat() for _ in range(5)]

    # (a) pymavlink 2.4.x, keyed: the forged frame is refused, yet its timestamp is stored
    # first, and from then on every genuine frame of the stream is "old". Should a pymavlink
    # fix this, this part fails: the workaround below is then no longer needed.
    rx: Any = mavlink2.MAVLink(None)
    rx.signing.secret_key = KEY
    assert rx.decode(bytearray(genuine_before)).get_signed()
    with pytest.raises(mavlink2.MAVError, match="Invalid signature"):
        rx.decode(bytearray(forged))
    assert rx.signing.stream_timestamps[(2, 1, 1)] == MAX_TIMESTAMP - 1
    locked_out = 0
    for frame in genuine_after:
        with pytest.raises(mavlink2.MAVError, match="Invalid signature"):
            rx.decode(bytearray(frame))
        locked_out += 1
    assert locked_out == len(genuine_after)

    # (b) our link, fed the same bytes: the forged frame is dropped as badly signed and changes
    # nothing; the genuine sender carries on.
    s = session()
    tel = s.receive(genuine_before, 0.0)
    tel += s.receive(forged, 0.1)
    for k, frame in enumerate(genuine_after):
        tel += s.receive(frame, 0.2 + k * 0.1)
    assert len(heartbeats(tel)) == 1 + len(genuine_after)
    assert s.counters["drop_bad_signature"] == 1
    assert s.counters["rx_signed"] == 1 + len(genuine_after)
    assert "drop_replay" not in s.counters
    assert s.fc_alive(0.8)


def test_the_keyed_emulator_is_not_locked_out_by_a_forged_frame_either() -> None:
    emu = FlightControllerEmulator(EmulatorConfig(armed_at_start=True))
    emu.set_signing_key(KEY, signing_timestamp(T0_UNIX_S))
    companion = Node(255, 191, MavSigner(KEY, clock_unix_s=lambda: T0_UNIX_S))
    emu.receive(companion.override(1500, 1700), 0.0)
    forged = Node(255, 191, MavSigner(WRONG_KEY, timestamp=MAX_TIMESTAMP - 1)).override(1500, 1900)
    emu.receive(forged, 0.1)
    emu.receive(companion.override(1500, 1300), 0.2)
    assert emu.outputs(0.2).throttle < 0.0  # the genuine reverse command took effect
    assert emu.counters["signing_dropped_bad_signature"] == 1
    assert emu.counters["rx_RC_CHANNELS_OVERRIDE"] == 2
    assert emu.internal_errors() == {}


# ---- what the onboard side drops -----------------------------------------------------------


def test_unsigned_wrongly_signed_tampered_and_replayed_frames_are_dropped_and_counted() -> None:
    t0 = signing_timestamp(T0_UNIX_S)
    fc = Node(1, 1, fc_signer(t0))
    genuine = fc.fc_heartbeat()
    unsigned = Node(1, 1).fc_heartbeat(armed=True)
    wrongly_signed = Node(1, 1, MavSigner(WRONG_KEY, link_id=2, timestamp=t0 + 5)).fc_heartbeat()
    # A genuine frame with its armed flag flipped and its CRC made right again.
    tampered = bytearray(fc.fc_heartbeat())
    tampered[10 + 6] |= 128
    crc_extra = mavlink2.MAVLink_heartbeat_message.crc_extra
    crc = x25crc(bytes(tampered[1:-15]) + bytes((crc_extra,)))
    tampered[-15:-13] = crc.to_bytes(2, "little")
    stale_stream = Node(1, 1, MavSigner(KEY, link_id=7, timestamp=t0 - NEW_STREAM_WINDOW - 1))
    attack = [unsigned, wrongly_signed, bytes(tampered), genuine, stale_stream.fc_heartbeat()]

    # Without a key the link takes every one of them (the unsigned "armed" heartbeat included).
    plain = FcSession(CFG)
    tel = [m for k, f in enumerate(attack) for m in plain.receive(f, k * 0.1)]
    assert len(heartbeats(tel)) == len(attack)
    assert any(hb.armed for hb in heartbeats(tel))

    s = session()
    tel = s.receive(fc.fc_heartbeat(), 0.0)  # the genuine stream, first
    for k, frame in enumerate(attack):
        tel += s.receive(frame, 0.1 + k * 0.1)
    assert len(heartbeats(tel)) == 1 and not heartbeats(tel)[0].armed
    assert s.counters["drop_unsigned"] == 1
    assert s.counters["drop_bad_signature"] == 2  # another key, and a changed payload
    # `genuine` is older than the frame already accepted from its stream; the stale stream's
    # first frame is more than a minute behind our clock: both replays.
    assert s.counters["drop_replay"] == 2
    assert s.counters["rx_frames"] == 1 + len(attack)
    assert "rx_HEARTBEAT" in s.counters and s.counters["rx_HEARTBEAT"] == 1
    # The replayed bytes again, later: still a replay (timestamps, not arrival times, count).
    s.receive(genuine, 5.0)
    assert s.counters["drop_replay"] == 3


@settings(max_examples=150, deadline=None)
@given(
    st.lists(st.tuples(st.integers(0, 200), st.integers(0, 255)), max_size=6),
    st.binary(max_size=64),
    st.integers(1, 40),
)
def test_damaged_signed_frames_and_garbage_never_pass_nor_raise(
    flips: list[tuple[int, int]], garbage: bytes, chunk: int
) -> None:
    fc = Node(1, 1, fc_signer(signing_timestamp(T0_UNIX_S)))
    frames = [bytearray(fc.fc_heartbeat(armed=True)) for _ in range(3)]
    original = b"".join(frames)
    damaged = bytearray(original)
    for at, xor in flips:
        if at < len(damaged):
            damaged[at] ^= xor
    changed = {i for i, (a, b) in enumerate(zip(original, damaged, strict=True)) if a != b}
    data = bytes(damaged) + garbage
    s = session()
    emu = FlightControllerEmulator(EmulatorConfig())
    emu.set_signing_key(KEY, signing_timestamp(T0_UNIX_S))
    tel = []
    for k in range(0, len(data), chunk):
        tel += s.receive(data[k : k + chunk], k * 0.001)
        emu.receive(data[k : k + chunk], k * 0.001)
    # Only the frames left whole can come through, and nothing raises.
    whole, start = 0, 0
    for f in frames:
        whole += not any(start <= i < start + len(f) for i in changed)
        start += len(f)
    assert len(heartbeats(tel)) <= whole
    assert s.counters.get("rx_signed", 0) <= whole
    assert "internal_error" not in s.counters
    assert emu.internal_errors() == {}


def test_a_setup_signing_frame_never_reaches_the_record() -> None:
    s = session()
    tapped: list[bytes] = []
    s.rx_frame_tap = tapped.append
    gcs = Node(254, 190, pymavlink_key=KEY, timestamp=signing_timestamp(T0_UNIX_S))
    gcs.mav.setup_signing_send(255, 191, list(KEY), 0)
    s.receive(gcs.take(), 0.0)
    s.receive(Node(1, 1, fc_signer(signing_timestamp(T0_UNIX_S))).fc_heartbeat(), 0.1)
    assert len(tapped) == 1 and KEY not in tapped[0]  # the heartbeat only


# ---- the emulator --------------------------------------------------------------------------


class Bench:
    """A companion session and the emulator back to back, and an impostor on the same link
    sending full-throttle overrides as system 255 (the GCS id the FC obeys) between the
    companion's commands."""

    def __init__(self, companion_key: bytes | None, fc_key: bytes | None,
                 **emu: Any) -> None:  # fmt: skip
        self.wall = [T0_UNIX_S]
        signer = (
            MavSigner(companion_key, clock_unix_s=lambda: self.wall[0]) if companion_key else None
        )
        self.session = FcSession(CFG, signer=signer)
        self.emu = FlightControllerEmulator(EmulatorConfig(armed_at_start=True, **emu))
        if fc_key is not None:
            self.emu.set_signing_key(fc_key, signing_timestamp(T0_UNIX_S))
        self.impostor = Node(255, 191)
        self.t = 0.0
        self.telemetry: list[Any] = []

    def run(self, sim_s: float, throttle: float, attack: bool) -> list[float]:
        """The FC's throttle output at each step while the companion commands ``throttle``."""
        out = []
        for k in range(round(sim_s / DT_S)):
            self.t += DT_S
            self.wall[0] += DT_S
            self.session.tick(self.t)
            if k % 5 == 0:
                self.session.send_command(throttle, 0.0)
            data = b"".join(self.session.take_outbox())
            if attack:
                data += self.impostor.override(1500, 1900)
            self.emu.receive(data, self.t)
            self.telemetry += self.session.receive(self.emu.tick(self.t, SENSORS), self.t)
            out.append(self.emu.outputs(self.t).throttle)
        return out


def test_a_keyed_fc_obeys_the_signed_companion_not_an_unsigned_impostor() -> None:
    # The attack without signing: the impostor's overrides win.
    plain = Bench(None, None)
    assert max(plain.run(2.0, 0.3, attack=True)) == 1.0
    # With the key on both sides: the companion keeps control, the impostor is dropped and
    # counted, and the companion still gets its telemetry.
    keyed = Bench(KEY, KEY)
    throttle = keyed.run(2.0, 0.3, attack=True)
    assert min(throttle[10:]) > 0.25 and max(throttle) < 0.35
    counters = keyed.emu.counters
    assert counters["signing_dropped_unsigned"] == counters["signing_dropped_RC_CHANNELS_OVERRIDE"]
    assert counters["signing_dropped_unsigned"] == round(2.0 / DT_S)
    assert keyed.session.fc_alive(keyed.t) and heartbeats(keyed.telemetry)
    assert keyed.session.rate_results and set(keyed.session.rate_results.values()) == {0}
    assert not SIGNING_DROPS & set(keyed.session.counters)
    assert keyed.emu.internal_errors() == {}
    # A companion without the key, or with another, has no control either; with another key
    # it also hears nothing (the FC's frames fail its check).
    assert max(Bench(None, KEY).run(1.0, 0.3, attack=False)) == 0.0
    outsider = Bench(WRONG_KEY, KEY)
    assert max(outsider.run(1.0, 0.3, attack=False)) == 0.0
    assert not heartbeats(outsider.telemetry)
    assert outsider.session.counters["drop_bad_signature"] > 0


def test_setup_signing_from_a_ground_station_turns_signing_on_and_only_the_key_turns_it_off() -> (
    None
):
    emu = FlightControllerEmulator(EmulatorConfig(gcs_links=1))
    ts = signing_timestamp(T0_UNIX_S)
    unsigned = Node(255, 191)
    emu.receive(unsigned.override(1500, 1600), 0.0)
    assert emu.counters["rx_RC_CHANNELS_OVERRIDE"] == 1 and not emu.signing
    gcs = Node(254, 190)
    gcs.mav.setup_signing_send(1, 1, list(KEY), ts)
    emu.receive(gcs.take(), 0.1, link=1)
    assert emu.signing
    emu.receive(unsigned.override(1500, 1600), 0.2)
    assert emu.counters["rx_RC_CHANNELS_OVERRIDE"] == 1
    assert emu.counters["signing_dropped_unsigned"] == 1
    # What it sends is signed on both links, each with its own link id, a minute past the
    # initial timestamp (ArduPilot's load_signing_key).
    rx: Any = mavlink2.MAVLink(None)
    rx.signing.secret_key = KEY
    frames = {0: emu.tick(0.3, SENSORS), 1: emu.take_link_output(1)}
    for link, data in frames.items():
        msgs = rx.parse_buffer(data)
        assert msgs and all(m.get_signed() and m.get_link_id() == link for m in msgs)
    first_ts = int.from_bytes(frames[0][frames[0][1] + 10 + 2 + 1 :][:6], "little")
    assert first_ts >= ts + 60 * 100_000
    # An unsigned SETUP_SIGNING cannot take signing off, nor change the key.
    gcs.mav.setup_signing_send(1, 1, [0] * 32, 0)
    emu.receive(gcs.take(), 2.4, link=1)
    assert emu.signing and emu.counters["signing_dropped_SETUP_SIGNING"] == 1
    # Signed with the key, it does.
    keyed_gcs = Node(254, 190, MavSigner(KEY, link_id=0, timestamp=ts + 10**8))
    keyed_gcs.mav.setup_signing_send(1, 1, [0] * 32, 0)
    emu.receive(keyed_gcs.take(), 2.5, link=1)
    assert not emu.signing
    emu.receive(unsigned.override(1500, 1600), 2.6)
    assert emu.counters["rx_RC_CHANNELS_OVERRIDE"] == 2
    # While armed it refuses, and says so.
    emu.arm(2.7, forced=True)
    gcs.mav.setup_signing_send(1, 1, list(KEY), ts)
    emu.receive(gcs.take(), 2.8, link=1)
    assert not emu.signing and emu.counters["setup_signing_refused_armed"] == 1
    parser: Any = mavlink2.MAVLink(None)
    texts = [m.text for m in parser.parse_buffer(emu.take_link_output(1)) or []
             if m.get_type() == "STATUSTEXT"]  # fmt: skip
    assert "ERROR: Won't setup signing when armed" in texts
    assert emu.internal_errors() == {}


def test_radio_status_and_the_usb_link_are_taken_unsigned_as_rover_does() -> None:
    radio = Node(51, 68)
    radio.mav.radio_status_send(200, 190, 100, 80, 70, 0, 0)
    status = radio.take()
    override = Node(255, 191).override(1500, 1700)
    telem = FlightControllerEmulator(EmulatorConfig(armed_at_start=True))
    telem.set_signing_key(KEY, signing_timestamp(T0_UNIX_S))
    telem.receive(status + override, 0.0)
    assert telem.counters["signing_accepted_unsigned"] == 1  # the radio's, not the override
    assert telem.counters["signing_dropped_RC_CHANNELS_OVERRIDE"] == 1
    assert telem.outputs(0.0).throttle == 0.0
    usb = FlightControllerEmulator(EmulatorConfig(armed_at_start=True, usb_link=0))
    usb.set_signing_key(KEY, signing_timestamp(T0_UNIX_S))
    usb.receive(override, 0.0)
    assert usb.outputs(0.0).throttle > 0.0 and usb.counters["signing_accepted_unsigned"] == 1


def test_a_reboot_keeps_the_key_and_never_reuses_a_timestamp() -> None:
    bench = Bench(KEY, KEY)
    bench.run(1.0, 0.3, attack=False)
    signer = bench.emu._links[0].sink.signer
    assert signer is not None
    last_before = signer.timestamp
    bench.emu.reboot(bench.t)
    assert bench.emu.signing
    after = bench.emu.tick(bench.t, SENSORS)  # every stream is due at boot
    assert int.from_bytes(after[-12:-6], "little") >= last_before + 60 * 100_000
    bench.session.receive(after, bench.t)
    # The companion's stream is new to the rebooted FC and its signed commands still count.
    throttle = bench.run(2.0, 0.5, attack=True)
    assert 0.45 < throttle[-1] < 0.55
    assert not SIGNING_DROPS & set(bench.session.counters)


def test_frames_routed_to_another_link_keep_their_senders_signature() -> None:
    emu = FlightControllerEmulator(EmulatorConfig(gcs_links=1))
    emu.set_signing_key(KEY, signing_timestamp(T0_UNIX_S))
    companion = Node(255, 191, MavSigner(KEY, clock_unix_s=lambda: T0_UNIX_S))
    companion.mav.named_value_float_send(1000, b"xte", 0.5)
    frame = companion.take()
    emu.receive(frame, 0.0)
    assert frame in emu.take_link_output(1)


# ---- without pymavlink, and against the real firmware ---------------------------------------


@pytest.mark.process
def test_a_signed_ship_file_checks_where_pymavlink_is_not_installed(tmp_path: Path) -> None:
    _key_file(tmp_path, 0o600)
    ship = _ship_file(tmp_path, "ship1.key")
    block = (
        "import importlib.abc, sys\n"
        "class B(importlib.abc.MetaPathFinder):\n"
        "    def find_spec(self, name, path=None, target=None):\n"
        "        if name.split('.')[0] in ('pymavlink', 'serial', 'zenoh'):\n"
        "            raise ModuleNotFoundError(name)\n"
        "sys.meta_path.insert(0, B())\n"
        "from onboard.app.cli import main\n"
        f"sys.exit(main(['--config', {str(ship)!r}, '--check', '--no-records-probe']))\n"
    )
    r = subprocess.run([sys.executable, "-c", block], cwd=ROOT, capture_output=True, text=True,
                       timeout=60)  # fmt: skip
    assert r.returncode == 0, r.stderr
    assert "checks      OK" in r.stdout


@pytest.mark.process
def test_usv_hil_serve_with_a_key_obeys_the_keyed_link_not_an_unsigned_writer(
    tmp_path: Path,
) -> None:
    """serve(signing_key=...) keys every boat's FC: a FlightControllerLink with the key drives
    it over the pty while a second, unsigned writer on the same pty sends full throttle."""
    file = ROOT / "config" / "scenarios" / "paper-straight.yaml"
    base, _ = load_scenario(file)
    hil = {"speed_factor": 4.0, "emulator": {"arming_check": False}}
    merged = deep_merge(base, {"duration_s": 8.0, "hil": hil})
    resolved = resolve_mapping(file, "signing", merged, is_variant=False)
    out, links, ready, stop = (
        tmp_path / "out",
        tmp_path / "links",
        threading.Event(),
        threading.Event(),
    )
    errors: list[BaseException] = []

    def run() -> None:
        try:
            serve(resolved, out, links, tmp_path / "clock", stop, ready.set, signing_key=KEY)
        except BaseException as exc:
            errors.append(exc)
            ready.set()

    thread = threading.Thread(target=run, daemon=True)
    thread.start()
    assert ready.wait(10.0) and not errors, errors
    pty = links / "usv1.pty"
    key_file = _key_file(tmp_path, 0o600)
    signing = SigningConfig(key_file=str(key_file))
    link = FlightControllerLink(LinkConfig(device=str(pty), baud=921600, signing=signing))
    impostor_fd = os.open(pty, os.O_WRONLY | os.O_NOCTTY)  # writes only: steals no replies
    impostor = Node(255, 191)
    link.open()
    try:
        next_s = 0.0
        while thread.is_alive():
            now = time.monotonic()
            link.poll(now)
            if now >= next_s:
                link.send_command(0.5, 0.0)
                link.send_heartbeat()
                os.write(impostor_fd, impostor.override(1500, 1900))
                next_s = now + 0.02
            time.sleep(0.005)
    finally:
        link.close()
        os.close(impostor_fd)
        stop.set()
        thread.join(10.0)
    assert not errors, errors
    with (out / "truth_usv1.csv").open() as f:
        rows = [r for r in csv.DictReader(f) if float(r["t_s"]) >= 2.0]
    throttle = {float(r["throttle"]) for r in rows}
    assert throttle and max(throttle) < 0.6 and min(throttle) > 0.4, throttle  # never 1.0
    emulator = json.loads((out / "serve.json").read_text())["boats"]["usv1"]["emulator"]
    assert emulator["signing_dropped_RC_CHANNELS_OVERRIDE"] > 20
    assert emulator["rx_RC_CHANNELS_OVERRIDE"] > 20
    assert link.counters["rx_signed"] > 20
    assert not SIGNING_DROPS & set(link.counters)


@pytest.mark.rig
def test_a_signed_usv_onboard_drives_a_keyed_boat_on_the_rig(tmp_path: Path) -> None:
    """The real process: usv-onboard with `link.signing` against serve(signing_key=...): it
    engages and drives the boat, and nothing on either side is dropped."""
    file = ROOT / "config" / "scenarios" / "hil-straight.yaml"
    base, _ = load_scenario(file)
    merged = deep_merge(base, {"duration_s": 20.0, "hil": {"speed_factor": 4.0}})
    merged.pop("variants", None)
    resolved = resolve_mapping(file, "signing", merged, is_variant=False)
    links, clock, out = tmp_path / "links", tmp_path / "clock", tmp_path / "out"
    ship = ship_file_for(resolved, "usv1", links, clock, tmp_path / "records")
    _key_file(tmp_path, 0o600)
    ship["link"]["signing"] = {"key_file": "ship1.key"}
    (tmp_path / "ship1.yaml").write_text(yaml.safe_dump(ship))
    ready, errors = threading.Event(), []

    def run() -> None:
        try:
            serve(resolved, out, links, clock, None, ready.set, 20.0, signing_key=KEY)
        except BaseException as exc:
            errors.append(exc)
            ready.set()

    thread = threading.Thread(target=run, daemon=True)
    thread.start()
    assert ready.wait(10.0) and not errors, errors
    log = tmp_path / "onboard.log"
    onboard = subprocess.Popen(
        [sys.executable, "-m", "onboard.app.cli", "--config", str(tmp_path / "ship1.yaml")],
        cwd=ROOT, stdout=log.open("w"), stderr=subprocess.STDOUT,
    )  # fmt: skip
    try:
        thread.join(20.0 + 20.0 / 4.0 + 20.0)
        assert not thread.is_alive() and not errors, errors
    finally:
        onboard.terminate()
        onboard.wait(20)
    text = log.read_text()
    assert "active: engaged" in text, text[-2000:]
    counters = ast.literal_eval(text.split("link counters ", 1)[1].split("}", 1)[0] + "}")
    assert counters["rx_signed"] > 500
    assert not SIGNING_DROPS & set(counters), counters
    emulator = json.loads((out / "serve.json").read_text())["boats"]["usv1"]["emulator"]
    assert emulator["rx_RC_CHANNELS_OVERRIDE"] > 500
    assert not {k for k in emulator if k.startswith("signing_dropped")}
    with (out / "truth_usv1.csv").open() as f:
        assert float(list(csv.DictReader(f))[-1]["u_mps"]) > 1.0  # under way


def _wait(what: str, cond: Callable[[], bool], timeout_s: float) -> None:
    deadline = time.monotonic() + timeout_s
    while not cond():
        assert time.monotonic() < deadline, f"not within {timeout_s} s: {what}"
        time.sleep(0.05)


def _listening(port: int) -> bool:
    with socket.socket() as s:
        s.settimeout(0.2)
        return s.connect_ex(("127.0.0.1", port)) == 0


@pytest.mark.process
@pytest.mark.skipif(not (SITL / "ardurover").exists(), reason="no ArduPilot SITL build here")
def test_signing_interoperates_with_ardupilot_rover_sitl(tmp_path: Path) -> None:
    """SETUP_SIGNING from a ground station on serial0, then usv-onboard's link on serial1: the
    FC's signed frames verify, its ACKs answer our signed requests, a forged far-future frame
    does not lock us out, and an unsigned sender on serial2 is ignored (serial0, ArduPilot's
    channel 0, still takes unsigned frames)."""
    from pymavlink import mavutil

    instance = 8
    serial0, serial1, serial2 = (5760 + 10 * instance + k for k in (0, 2, 3))
    sitl = subprocess.Popen(
        [str(SITL / "ardurover"), "--model", "motorboat", "--home", "63.44,10.40,0,0",
         f"-I{instance}", "--serial0", "tcp:0",
         "--defaults", f"{SITL / 'rover.parm'},{SITL / 'motorboat.parm'}"],
        cwd=tmp_path, stdout=(tmp_path / "sitl.log").open("w"), stderr=subprocess.STDOUT,
    )  # fmt: skip
    link: FlightControllerLink | None = None

    def answers(conn: Any) -> bool:
        conn.mav.command_long_send(
            1, 1, mavlink2.MAV_CMD_REQUEST_MESSAGE, 0,
            mavlink2.MAVLINK_MSG_ID_AUTOPILOT_VERSION, 0, 0, 0, 0, 0, 0,
        )  # fmt: skip
        return conn.recv_match(type="COMMAND_ACK", blocking=True, timeout=3) is not None

    try:
        _wait("SITL's serial0", lambda: _listening(serial0), 30.0)
        gcs: Any = mavutil.mavlink_connection(
            f"tcp:127.0.0.1:{serial0}", source_system=254, source_component=190
        )
        gcs.wait_heartbeat(timeout=30)
        assert gcs.mavlink20()  # SETUP_SIGNING (id 256) needs MAVLink 2
        rogue: Any = mavutil.mavlink_connection(
            f"tcp:127.0.0.1:{serial2}", source_system=253, source_component=190
        )
        assert answers(rogue)  # before the key: an unsigned sender on serial2 is obeyed
        gcs.mav.setup_signing_send(1, 1, list(KEY), signing_timestamp(time.time()))
        key_file = _key_file(tmp_path, 0o600)
        cfg = LinkConfig(device=f"tcp:127.0.0.1:{serial1}",
                         signing=SigningConfig(key_file=str(key_file)))  # fmt: skip
        link = FlightControllerLink(cfg)
        link.open()

        def acked() -> bool:
            link.poll(time.monotonic())
            return link.fc_alive(time.monotonic()) and not link.rates_pending

        _wait("signed heartbeat and every rate ACKed", acked, 30.0)
        assert set(link.rate_results.values()) == {0}, link.rate_results
        assert link.counters["rx_signed"] > 10
        assert "drop_bad_signature" not in link.counters
        # The attack on the real FC: our stream's far-future forgery, then our own requests.
        link.transport.send(forged_heartbeat(255, 191, 0, MAX_TIMESTAMP - 1))
        link.request_rates(time.monotonic())
        _wait("rates ACKed after the forgery", acked, 15.0)
        assert set(link.rate_results.values()) == {0}
        # With it, the unsigned sender on serial2 gets no answer; on serial0 it still does.
        assert not answers(rogue)
        assert answers(gcs)
    finally:
        if link is not None:
            link.close()
        sitl.terminate()
        try:
            sitl.wait(timeout=10)
        except subprocess.TimeoutExpired:
            sitl.kill()
