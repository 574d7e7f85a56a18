"""The station loop end to end: `pedalcal static PORT --loop --write --yes` in a real
process on a real pseudo-terminal, the fake meter swapped for another unit (a meter
with another serial behind the same path), the database down all along, Ctrl-C."""

from __future__ import annotations

import hashlib
import json
import os
import selectors
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from pedalcal.gateway.db import SqliteUnitDB, default_spool_path
from pedalcal.gateway.static import STATIC_KEYS, UnitWatcher, recording_name
from pedalcal.protocol import Info
from pedalcal.replay.meter import FakeMeter
from pedalcal.replay.physics import StaticScenario, UnitParams
from pedalcal.replay.pty import PtyServer

PEDALCAL = str(Path(sys.executable).parent / "pedalcal")
SPEED = 10.0
UNITS = [
    (UnitParams(alpha_deg=71.3, beta_deg=0.4, accel_bias_g=(0.02, -0.01, 0.0),
                serial=0x00A10001), 5.0),
    (UnitParams(alpha_deg=-102.0, beta_deg=-0.8, accel_bias_g=(-0.01, 0.03, 0.0),
                serial=0x00A10002), 5.0),
    # hung with the wrong mass: it fails and is not written
    (UnitParams(alpha_deg=12.0, beta_deg=1.1, serial=0x00A10003), 5.6),
]


class Station:
    """The station process's stdout and stderr, read line by line as they come (the
    operator reads the screen); every wait has a deadline, none is a bare sleep."""

    def __init__(self, proc):
        self.proc = proc
        self.sel = selectors.DefaultSelector()
        self.bufs = {}
        self.lines = {"out": [], "err": []}
        for name, pipe in (("out", proc.stdout), ("err", proc.stderr)):
            self.sel.register(pipe, selectors.EVENT_READ, name)
            self.bufs[name] = b""

    def wait(self, name: str, predicate, timeout_s: float = 60.0) -> None:
        deadline = time.monotonic() + timeout_s
        while not predicate(self.lines[name]):
            left = deadline - time.monotonic()
            if left <= 0:
                raise AssertionError(f"timed out; stdout {self.lines['out']}, "
                                     f"stderr {self.lines['err'][-20:]}")
            for key, _ in self.sel.select(left):
                chunk = os.read(key.fileobj.fileno(), 65536)
                if not chunk:
                    self.sel.unregister(key.fileobj)
                    if not self.sel.get_map():
                        raise AssertionError(f"the station ended: {self.lines}")
                    continue
                self.bufs[key.data] += chunk
                *done, self.bufs[key.data] = self.bufs[key.data].split(b"\n")
                self.lines[key.data] += [d.decode() for d in done]

    def count(self, name: str, words: str) -> int:
        return sum(words in line for line in self.lines[name])


def _serve(link_dir: Path, tmp_path: Path, unit: UnitParams, mass_kg: float) -> PtyServer:
    # the unit arrives unloaded; the test plays the operator from what the station says
    meter = FakeMeter(unit, StaticScenario(mass_kg, (("unloaded", 1e6),), turn_period_s=5.0),
                      flash_path=tmp_path / f"flash-{unit.serial:08X}.json", seed=unit.serial % 97)
    server = PtyServer(meter, speed=SPEED, link_dir=link_dir)
    server.start()
    return server


def test_station_loop_unit_after_unit_with_the_server_down(tmp_path, cli):
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        down = f"postgresql://pedalcal@127.0.0.1:{s.getsockname()[1]}/units"
    link_dir = tmp_path / "fixture"
    record_dir = tmp_path / "recordings"
    server = _serve(link_dir, tmp_path, *UNITS[0])
    proc = subprocess.Popen(
        [PEDALCAL, "static", server.path, "--mass", "5", "--loop", "--write", "--yes",
         "--json", "--db", down, "--record-dir", str(record_dir), "--station", "line-3",
         "--operator", "eve", "--mass-id", "M5-0042", "--still", "3", "--timeout", "30"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, cwd=tmp_path,
        env={**os.environ, "PYTHONFAULTHANDLER": "1"})  # SIGABRT dumps every thread's stack
    station = Station(proc)
    servers = [server]
    results = []
    try:
        for k, (unit, mass) in enumerate(UNITS):
            if k:  # the next unit: the fixture's port goes away, another meter comes back
                servers[-1].stop()
                servers.append(_serve(link_dir, tmp_path, unit, mass))
            # the operator does what the station asks
            station.wait("err", lambda e, k=k: sum("Gauges zeroed." in x for x in e) > k)
            servers[-1].set_phase("turning")
            station.wait("err", lambda e, k=k: sum("Bias turn recorded." in x for x in e) > k)
            servers[-1].set_phase("hanging_still")
            station.wait("out", lambda o, k=k: len(o) > k)
            results.append(json.loads(station.lines["out"][k]))
            assert results[-1]["serial"] == unit.serial
        proc.send_signal(signal.SIGINT)
        try:
            rest, err = proc.communicate(timeout=20)
        except subprocess.TimeoutExpired:
            proc.send_signal(signal.SIGABRT)
            _, stack = proc.communicate(timeout=20)
            raise AssertionError("the station did not end on Ctrl-C:\n"
                                 + stack.decode(errors="replace")[-6000:]) from None
        err = "\n".join(station.lines["err"]).encode() + station.bufs["err"] + err
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        for s in servers:
            s.stop()
    err = err.decode()
    assert proc.returncode == 130, err
    assert rest == b""  # one JSON line per unit and nothing else on stdout
    assert "interrupted: 3 units: 2 passed, 1 failed" in err
    for js in results:
        assert set(STATIC_KEYS) <= set(js)
    assert [r["passed"] for r in results] == [True, True, False]
    assert [r["written"] for r in results] == [True, True, False]
    assert not results[2]["checks"]["mass"]["passed"]
    for js, (unit, _) in zip(results[:2], UNITS[:2], strict=True):
        assert abs(js["beta_deg"] - unit.beta_deg) < 5 * js["beta_sigma_deg"] + 0.02
    # written into each unit's flash (the failed one kept what it had)
    for js, s in zip(results, servers, strict=True):
        beta = s.meter.calibration.beta_100udeg
        if js["written"]:
            assert beta == round(js["beta_deg"] * 1e4)
        else:
            assert beta == round(UNITS[2][0].beta_deg * 1e4)
    # the server was down: every unit warned, named the host and the spool, and was spooled
    host = down.split("@")[1].split("/")[0]
    spool = default_spool_path()
    assert err.count(f"cannot reach the unit database at {host}") == 3
    assert str(spool) in err
    assert [r["stored"] for r in results] == ["spool"] * 3

    # later: push the spool; every record is traceable
    db = tmp_path / "line.sqlite3"
    code, sync_out, _ = cli(["units", "sync", "--db", db, "--json"])
    assert code == 0 and json.loads(sync_out)["pushed"] == 3
    recs = {r.uuid: r for r in SqliteUnitDB(db).records(with_trace=True)}
    assert set(recs) == {r["uuid"] for r in results}
    for js in results:
        rec = recs[js["uuid"]]
        assert (rec.station, rec.operator, rec.mass_id, rec.mass_kg) == (
            "line-3", "eve", "M5-0042", 5.0)
        assert rec.model == "PM-1" and rec.firmware == "1.4.0" and rec.pedalcal_version
        assert rec.written == js["written"] and rec.checks == js["checks"]
        path = Path(rec.recording_file)
        assert path.parent == record_dir and path.name == recording_name(rec.serial, rec.uuid)
        assert hashlib.sha256(path.read_bytes()).hexdigest() == rec.recording_sha256
        assert rec.trace["span_s"] and len(rec.trace["t_s"]) > 50
        _check_mcap(path, rec)


def _check_mcap(path: Path, rec) -> None:
    """The unit's recording is complete: its INFO, its samples, its result with the UUID."""
    from mcap.reader import make_reader

    from pedalcal.gateway.inputs import read_recording

    with open(path, "rb") as f:
        reader = make_reader(f)
        assert reader.get_summary() is not None
        results = [json.loads(m.data) for _, ch, m in reader.iter_messages()
                   if ch.topic == "/procedure"]
    assert [r["data"]["uuid"] for r in results] == [rec.uuid]
    recording = read_recording(path)
    assert recording.info is not None and recording.info.serial == rec.serial
    assert len(recording.table) > 500


# --- noticing the swap ----------------------------------------------------------------


def _info(serial: int) -> Info:
    return Info(serial, 2, 1, 4, 0, 100, "PM-1")


class _Event:
    def __init__(self, kind):
        self.kind = kind


def test_unit_watcher_counts_a_new_serial_or_a_replug():
    import threading

    w = UnitWatcher()
    stop = threading.Event()
    w.prime(None)
    assert w.generation == 0
    w.on_message(_info(1), 0.0)
    assert w.wait_new(0, stop) == 1
    w.on_message(_info(1), 0.0)  # the procedure's own GET_INFO: the same unit
    assert w.generation == 1
    w.on_message(_info(2), 0.0)  # a unit swapped on a port that stayed
    assert w.generation == 2
    w.on_event(_Event("disconnected"))
    w.on_message(_info(2), 0.0)  # the port went away and back: next unit, same serial
    assert w.generation == 3
    stop.set()
    assert w.wait_new(3, stop) is None  # nothing new, and asked to stop


def test_loop_needs_a_port(cli, tmp_path):
    rec = tmp_path / "r.bin"
    rec.write_bytes(b"")
    code, _, err = cli(["static", rec, "--mass", "5", "--loop"])
    assert code == 2 and "--loop needs a live port" in err


@pytest.fixture(autouse=True)
def _no_stray(monkeypatch):
    monkeypatch.delenv("PEDALCAL_DB", raising=False)
