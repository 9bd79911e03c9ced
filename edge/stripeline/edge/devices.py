"""`stripeline devices`: cameras and USB serial adapters on this machine, and which one looks like the MCU."""

from __future__ import annotations

from pathlib import Path

# USB-to-UART bridges an AT89C51 board is wired through (vendor id, product id) -> chip
SERIAL_BRIDGES = {
    (0x0403, 0x6001): "FTDI FT232R", (0x0403, 0x6015): "FTDI FT231X", (0x0403, 0x6010): "FTDI FT2232",
    (0x1A86, 0x7523): "WCH CH340", (0x1A86, 0x55D4): "WCH CH9102", (0x10C4, 0xEA60): "Silicon Labs CP210x",
    (0x067B, 0x2303): "Prolific PL2303",
}


def cameras(sysfs: Path = Path("/sys/class/video4linux")) -> list[dict]:
    out = []
    if not sysfs.is_dir():
        return out
    for node in sorted(sysfs.iterdir()):
        name_file = node / "name"
        name = name_file.read_text().strip() if name_file.is_file() else "?"
        index_file = node / "index"
        # V4L2 exposes metadata nodes too; index 0 is the capture node of a device
        index = index_file.read_text().strip() if index_file.is_file() else "?"
        out.append({"device": f"/dev/{node.name}", "name": name, "capture_node": index == "0"})
    return out


def serial_ports() -> list[dict]:
    from serial.tools import list_ports

    out = []
    for port in list_ports.comports():
        chip = SERIAL_BRIDGES.get((port.vid, port.pid)) if port.vid is not None else None
        out.append({"device": port.device, "vid": port.vid, "pid": port.pid, "description": port.description,
                    "serial_number": port.serial_number, "bridge": chip, "looks_like_mcu": chip is not None})
    return out


def usb_adapters() -> tuple[list[dict], str | None]:
    """USB devices that are serial bridges, via pyusb; (list, plain problem message or None)."""
    try:
        import usb.core
    except ImportError:
        return [], "pyusb is not installed (pip install pyusb)"
    try:
        found = list(usb.core.find(find_all=True))
    except usb.core.NoBackendError:
        return [], "libusb is missing: install it (Debian: apt-get install libusb-1.0-0) to list USB adapters"
    out, problem = [], None
    for dev in found:
        chip = SERIAL_BRIDGES.get((dev.idVendor, dev.idProduct))
        entry = {"vid": dev.idVendor, "pid": dev.idProduct, "bus": dev.bus, "address": dev.address,
                 "bridge": chip, "looks_like_mcu": chip is not None}
        try:
            entry["product"] = usb.util.get_string(dev, dev.iProduct) if dev.iProduct else None
        except (usb.core.USBError, ValueError) as exc:
            entry["product"] = None
            if getattr(exc, "errno", None) == 13 or "Access denied" in str(exc) or "langid" in str(exc).lower():
                problem = ("no permission to read USB device names: add a udev rule or your user to the "
                           "'plugdev'/'dialout' group (ids are still shown)")
        out.append(entry)
    return out, problem


def register(subparsers) -> None:
    from stripeline.proto.cliconv import add_json

    p = subparsers.add_parser("devices", help="list cameras and USB serial adapters (which looks like the MCU)")
    add_json(p, "{cameras, serial_ports, usb_adapters, note}")
    p.set_defaults(func=run)


def run(args) -> int:
    cams = cameras()
    if getattr(args, "json", False):
        import json

        adapters, problem = usb_adapters()
        print(json.dumps({"cameras": cams, "serial_ports": serial_ports(),
                          "usb_adapters": [a for a in adapters if a["bridge"]], "note": problem}, default=str))
        return 0
    print("cameras:")
    if not cams:
        print("  none found (no /dev/video*; is the camera plugged in and its driver loaded?)")
    for c in cams:
        print(f"  {c['device']:<14} {c['name']}{'' if c['capture_node'] else '  (metadata node)'}")
    print("serial ports:")
    ports = serial_ports()
    if not ports:
        print("  none found")
    for p in ports:
        ids = f"{p['vid']:04x}:{p['pid']:04x}" if p["vid"] is not None else "----:----"
        hint = f"  <- {p['bridge']}, looks like the MCU link" if p["looks_like_mcu"] else ""
        print(f"  {p['device']:<14} {ids} {p['description']}{hint}")
    adapters, problem = usb_adapters()
    print("USB serial adapters:")
    bridges = [a for a in adapters if a["bridge"]]
    if problem:
        print(f"  note: {problem}")
    if not bridges and not problem:
        print(f"  none among {len(adapters)} USB devices")
    for a in bridges:
        print(f"  bus {a['bus']:03d} addr {a['address']:03d}  {a['vid']:04x}:{a['pid']:04x} {a['bridge']} {a.get('product') or ''}")
    return 0
