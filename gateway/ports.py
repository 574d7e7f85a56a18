"""Serial ports on this machine, marking those that look like a meter or an ANT stick.

A pseudo-terminal does not appear here (pyserial's ``list_ports`` only sees
real devices); pass its path to ``monitor`` directly.
"""

from __future__ import annotations

from dataclasses import dataclass

#: Garmin/Dynastream ANT USB sticks (vendor 0x0fcf): ANT USB-m, ANT USB2, ANTUSB-m
ANT_USB_IDS = {(0x0FCF, 0x1008), (0x0FCF, 0x1009), (0x0FCF, 0x1004)}
#: USB-serial bridges a meter's service cable uses (FTDI, Silicon Labs CP210x, WCH CH340)
SERIAL_BRIDGE_IDS = {(0x0403, 0x6001), (0x0403, 0x6015), (0x10C4, 0xEA60), (0x1A86, 0x7523)}
METER_WORDS = ("pedalcal", "power meter", "pm-1")


@dataclass(frozen=True)
class PortInfo:
    """One serial port.

    ``kind`` is ``"ant"`` (an ANT USB stick: use ``--ant``), ``"meter"`` (the
    unit's name in its USB strings), ``"serial"`` (a USB-serial bridge that may
    be a meter's cable) or ``""``.
    """

    device: str
    description: str
    hwid: str
    vid: int | None
    pid: int | None
    serial_number: str | None
    kind: str

    def as_dict(self) -> dict:
        return {
            "device": self.device, "description": self.description, "hwid": self.hwid,
            "vid": None if self.vid is None else f"{self.vid:04x}",
            "pid": None if self.pid is None else f"{self.pid:04x}",
            "serial_number": self.serial_number, "kind": self.kind,
        }


def classify(vid: int | None, pid: int | None, text: str) -> str:
    """The ``kind`` of a port from its USB ids and strings."""
    if (vid, pid) in ANT_USB_IDS:
        return "ant"
    low = text.lower()
    if any(word in low for word in METER_WORDS):
        return "meter"
    if (vid, pid) in SERIAL_BRIDGE_IDS:
        return "serial"
    return ""


def list_ports() -> list[PortInfo]:
    """Every serial port pyserial sees, sorted by device name."""
    from serial.tools import list_ports as lp

    out = []
    for p in lp.comports():
        text = " ".join(str(s) for s in (p.description, p.manufacturer, p.product) if s)
        out.append(PortInfo(p.device, p.description or "", p.hwid or "", p.vid, p.pid,
                            p.serial_number, classify(p.vid, p.pid, text)))
    return sorted(out, key=lambda p: p.device)
