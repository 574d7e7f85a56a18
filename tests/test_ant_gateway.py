"""The ANT gateway end to end: pyserial on a real pty against the fake ANT stick."""

import contextlib
import json
import logging

import pytest

from pedalcal.gateway import cli_ant
from pedalcal.gateway.ant import (
    KEY_ENV,
    AntGateway,
    device_link_bytes_from_ant_capture,
    load_network_key,
    parse_key,
)
from pedalcal.gateway.dispatch import Listener
from pedalcal.gateway.errors import CommandTimeout, DeviceError, LinkError, UsageError
from pedalcal.gateway.inputs import read_recording
from pedalcal.protocol import Info, Sample
from pedalcal.protocol import antplus as ap
from pedalcal.replay.fake_ant import (
    FakeAntStick,
    Faults,
    SensorConfig,
    SimpleLink,
    segments_track,
)

KEY_HEX = "5eedc0de8badf00d"  # made up; not the ANT+ key
KEY = bytes.fromhex(KEY_HEX)
STEADY = segments_track([("steady", 600, 90, 250)])


class Recorder(Listener):
    def __init__(self):
        self.events, self.messages, self.raw = [], [], bytearray()

    def on_event(self, event):
        self.events.append(event)

    def on_message(self, message, t_host_s):
        self.messages.append(message)

    def on_raw(self, data, t_host_s):
        self.raw += data

    def kinds(self):
        return [e.kind for e in self.events]


@pytest.fixture(autouse=True)
def _no_user_config(tmp_path, monkeypatch):
    monkeypatch.setenv("XDG_CONFIG_HOME", str(tmp_path / "config"))
    monkeypatch.delenv(KEY_ENV, raising=False)


@contextlib.contextmanager
def running(track=STEADY, link=None, speed=6.0, gw_kwargs=None, **stick_kwargs):
    stick = FakeAntStick(track, link, network_key=KEY, speed=speed, **stick_kwargs)
    path = stick.start()
    rec = Recorder()
    gw = AntGateway(path, listeners=[rec], network_key=KEY, **(gw_kwargs or {}))
    try:
        gw.start()
        yield stick, gw, rec
    finally:
        gw.stop()
        stick.stop()


def test_bring_up_pairs_and_reads_power():
    with running() as (stick, gw, rec):
        assert gw.wait_for(lambda: len(gw.readings) >= 12, 10)
        assert stick.key_ok is True
        # the bring-up, in order, each command answered before the next
        assert stick.commands[:10] == [
            "ant_reset_system", "ant_request_message", "ant_network_key",
            "ant_assign_channel", "ant_channel_id", "ant_channel_period",
            "ant_search_timeout", "ant_rf_frequency", "ant_lib_config", "ant_open_channel"]
        assert gw.extended_data and gw.paired_device == 12345
        assert "ant_paired" in rec.kinds()
        for r in gw.readings:
            assert r.power_w == pytest.approx(250, abs=3)
            assert r.cadence_rpm == pytest.approx(90, abs=1)
        sources = {r.source for r in gw.readings}
        assert sources == {"power_only", "crank_torque"}
        pages = {type(m) for m in rec.messages}
        assert {ap.PowerOnlyPage, ap.CrankTorquePage, ap.TorqueEffectivenessPage,
                ap.PowerReading, Sample, Info} <= pages
        assert gw.wait_for(lambda: "ant_battery" in gw.latest and "ant_product" in gw.latest, 10)


def test_pairing_without_extended_data_asks_for_the_channel_id():
    with running(extended=False) as (stick, gw, rec):
        assert gw.wait_for(lambda: gw.paired_device is not None, 10)
        assert not gw.extended_data
        assert gw.paired_device == 12345
        assert "ant_request_message" in stick.commands[3:]


def test_wrong_key_never_pairs():
    stick = FakeAntStick(STEADY, network_key=bytes(8), speed=8)
    path = stick.start()
    try:
        with pytest.raises(LinkError, match="no ANT\\+ power sensor"):
            cli_ant.device_ant("zero", path, 115200, False, network_key=KEY, pair_timeout_s=1.0)
    finally:
        stick.stop()


def test_missed_messages_dropout_and_reopen():
    track = segments_track([("steady", 600, 95, 280)])
    faults = Faults(miss_rate=0.15, dropouts=[(2.0, 7.0)])
    with running(track, speed=8, faults=faults, gw_kwargs={"search_timeout_s": 2.5}) as (
            stick, gw, rec):
        assert gw.wait_for(lambda: gw.counts["reopened"] >= 1, 15), rec.kinds()
        n_before = len(gw.readings)
        assert gw.wait_for(lambda: len(gw.readings) > n_before + 8, 10)
        kinds = rec.kinds()
        for kind in ("ant_searching", "ant_search_timeout", "ant_channel_closed",
                     "ant_reopened"):
            assert kind in kinds
        assert kinds.index("ant_searching") < kinds.index("ant_channel_closed") < kinds.index(
            "ant_reopened")
        assert stick.opens == 2
        assert gw.counts["rx_fail"] >= stick.stats["missed"] > 0
        assert gw.errors()["rx_fail"] == gw.counts["rx_fail"]
        # the first pages after re-pairing only seed: no spike from counters across the gap
        for r in gw.readings:
            assert r.power_w == pytest.approx(280, abs=4)


def test_coasting_reports_zero():
    track = segments_track([("steady", 3, 90, 200), ("coast", 600)])
    with running(track, speed=8) as (stick, gw, rec):
        assert gw.wait_for(lambda: any(r.coasting for r in gw.readings), 10)
        first = next(i for i, r in enumerate(gw.readings) if r.coasting)
        assert all(r.power_w == pytest.approx(200, abs=3) for r in gw.readings[:first])
        coast = gw.readings[first]
        assert coast.power_w == 0 and coast.cadence_rpm == 0


def test_tunnel_feeds_the_device_link_decoder_through_losses():
    faults = Faults(burst_loss_rate=0.2)
    with running(speed=6, faults=faults, seed=3) as (stick, gw, rec):
        assert gw.wait_for(lambda: gw.decoder.stats.frames["sample"] >= 1500, 15)
        assert gw.wait_for(lambda: stick.stats["burst_losses"] >= 3, 10)
        samples = [m for m in rec.messages if isinstance(m, Sample)]
        assert gw.tunnel.losses >= 3
        assert sum(gw.decoder.stats.errors.values()) >= 1  # the cut frames are counted
        assert gw.lost_samples > 0
        # every frame that came through is whole and in order: the decoder resynchronised
        seqs = [s.seq for s in samples]
        assert all(b > a for a, b in zip(seqs, seqs[1:], strict=False))
        assert len(seqs) / (seqs[-1] - seqs[0] + 1) > 0.6
        assert rec.raw.count(b"\x00") > 1000  # on_raw gets the tunnelled device-link bytes
        # commands travel as burst data too
        assert gw.commands.get_info().model == "PM-1"
        assert gw.commands.get_calibration().alpha_deg == pytest.approx(65.19)


def test_acknowledged_sends_are_retried_on_tx_failed():
    with running(faults=Faults(tx_fail_first=2)) as (stick, gw, rec):
        assert gw.wait_for(lambda: gw.paired_device is not None, 10)
        back = gw.get_parameter(ap.PARAM_ALPHA)
        assert back.value_deg == pytest.approx(65.19)
        assert gw.counts["tx_failed"] == 2 and stick.stats["tx_failed"] == 2


def test_tx_failing_for_good_gives_up():
    with running(faults=Faults(tx_fail_first=100)) as (stick, gw, rec):
        assert gw.wait_for(lambda: gw.paired_device is not None, 10)
        with pytest.raises(CommandTimeout):
            gw.send_acknowledged(ap.manual_zero_request(), retries=2)
        assert stick.stats["tx_failed"] == 3


def test_raw_power_against_broadcast_shows_a_mis_set_alpha():
    for stored, check in ((65.19, lambda d: abs(d) < 4), (60.0, lambda d: d < -10)):
        link = SimpleLink(STEADY, alpha_deg=65.19, stored_alpha_deg=stored)
        stick = FakeAntStick(STEADY, link, network_key=KEY, speed=4)
        path = stick.start()
        tp = cli_ant.TunnelPower(window_s=60)
        gw = AntGateway(path, listeners=[tp], network_key=KEY)
        try:
            gw.start()
            assert gw.wait_for(lambda: tp.link_power_w() is not None
                               and len(gw.readings) > 8 and len(tp._samples) > 1000, 10)
            diff = tp.link_power_w() - tp.unit_power_w()
            assert check(diff), (stored, diff)
            assert tp.alpha_deg == pytest.approx(stored)
            assert "raw" in cli_ant.live_line(gw, tp)
        finally:
            gw.stop()
            stick.stop()


# --- the network key ------------------------------------------------------------------


def test_key_sources(tmp_path):
    assert load_network_key({KEY_ENV: KEY_HEX.upper()}) == KEY
    assert load_network_key({KEY_ENV: "5e:ed:c0:de:8b:ad:f0:0d"}) == KEY
    cfg = tmp_path / "config.toml"
    cfg.write_text(f'ant_network_key = "{KEY_HEX}"\n')
    assert load_network_key({}, cfg) == KEY
    with pytest.raises(UsageError) as err:
        load_network_key({}, tmp_path / "none.toml")
    assert KEY_ENV in str(err.value) and "\n" not in str(err.value)
    assert err.value.exit_code == 2
    with pytest.raises(UsageError) as err:
        parse_key("5eedc0de8badf00", KEY_ENV)
    assert "5eedc0de" not in str(err.value)


def test_no_key_refuses_ant_mode_with_exit_2(capsys, tmp_path):
    from pedalcal.gateway import cli

    with pytest.raises(SystemExit) as exit_:
        cli.main(["monitor", "/dev/null-does-not-matter", "--ant", "--duration", "1"])
    assert exit_.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and KEY_ENV in err[0]
    with pytest.raises(UsageError, match=KEY_ENV):
        cli_ant.device_ant("info", "/dev/null", 115200, False)


def test_monitor_json_and_the_key_is_never_written(capsys, caplog, tmp_path, monkeypatch):
    from pedalcal.gateway import cli

    monkeypatch.setenv(KEY_ENV, KEY_HEX)
    capture = tmp_path / "ant.bin"
    extra = []
    mcap_path = tmp_path / "ant.mcap"
    try:
        import pedalcal.gateway.sinks.recording  # noqa: F401 - written with issue 4

        extra = ["--mcap", str(mcap_path)]
    except ImportError:
        pass
    stick = FakeAntStick(STEADY, network_key=KEY, speed=4)
    path = stick.start()
    caplog.set_level(logging.DEBUG)
    try:
        with pytest.raises(SystemExit) as exit_:
            cli.main(["monitor", path, "--ant", "--duration", "2.5", "--json",
                      "--capture", str(capture)] + extra)
    finally:
        stick.stop()
    assert exit_.value.code in (0, None)
    out = capsys.readouterr()
    summary = json.loads(out.out)
    for key in ("frames", "errors", "lost_samples", "duration_s", "alpha_deg", "sigma_deg",
                "mean_power_w"):
        assert key in summary
    assert summary["mean_power_w"] == pytest.approx(250, abs=3)
    assert summary["frames"]["ant_power_only"] > 0 and summary["frames"]["sample"] > 100
    assert summary["ant"]["device_number"] == 12345
    # the key appears nowhere: outputs, logs, the capture, the recording
    files = [capture.read_bytes()] + ([mcap_path.read_bytes()] if extra else [])
    texts = [out.out, out.err, caplog.text]
    for form in (KEY_HEX, KEY_HEX.upper(), " ".join(KEY_HEX[i:i + 2] for i in range(0, 16, 2))):
        assert all(form not in t for t in texts)
        assert all(form.encode() not in f for f in files)
    assert all(KEY not in f for f in files)
    assert all(KEY_HEX not in repr(r.__dict__) for r in caplog.records)
    # the capture reads back as a device-link recording with --ant
    rec = read_recording(capture, ant=True)
    assert len(rec.table) > 100 and rec.info is not None and rec.info.model == "PM-1"
    assert len(device_link_bytes_from_ant_capture(capture.read_bytes())) > 1000


# --- device commands --------------------------------------------------------------------


def test_device_commands_over_ant(capsys):
    track = segments_track([("coast", 600)])  # a zero wants the crank still
    stick = FakeAntStick(track, network_key=KEY, speed=4)
    path = stick.start()
    try:
        def run(action, **values):
            assert cli_ant.device_ant(action, path, 115200, True, network_key=KEY,
                                      **values) == 0
            return json.loads(capsys.readouterr().out)

        zero = run("zero")
        assert zero["success"] and zero["calibration_value"] == 6279
        cal = run("calibration")
        assert cal == {"device_number": 12345, "alpha_deg": pytest.approx(65.19),
                       "beta_deg": pytest.approx(0.24), "crank_length_mm": 172.5}
        cal = run("set-calibration", alpha=66.1234, beta=-0.5, crank_length=175.0)
        assert cal["alpha_deg"] == pytest.approx(66.1234)
        assert cal["beta_deg"] == pytest.approx(-0.5) and cal["crank_length_mm"] == 175.0
        assert stick.sensor.alpha_100udeg == 661234
        info = run("info")
        assert info["serial"] == 0x00ABCDEF and info["manufacturer_id"] == 255
        assert info["battery_v"] == pytest.approx(3.9, abs=0.01)
        assert info["battery_status"] == "good" and info["sw_version"] == "1.400"
        with pytest.raises(DeviceError, match="refused"):
            cli_ant.device_ant("set-calibration", path, 115200, False, network_key=KEY,
                               alpha=200.0)
        with pytest.raises(UsageError):
            cli_ant.device_ant("set-calibration", path, 115200, False, network_key=KEY,
                               imu_offset=10.0)
    finally:
        stick.stop()


def test_zero_refused_by_the_sensor():
    stick = FakeAntStick(segments_track([("coast", 600)]), network_key=KEY, speed=4,
                         sensor=SensorConfig(refuse_zero=True))
    path = stick.start()
    try:
        with pytest.raises(DeviceError, match="0xAF"):
            cli_ant.device_ant("zero", path, 115200, False, network_key=KEY)
    finally:
        stick.stop()
