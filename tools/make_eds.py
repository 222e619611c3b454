#!/usr/bin/env python3
"""Writes the EDS files of the emulated CANopen drives (`virtual-drive --drive cia402`
and `--drive zlac8015d`) into deploy/can/eds/: the objects their object dictionary
has (can-bridge/src/canopen/device.rs), in CiA 306's format, loadable by
python-canopen (`canopen.BaseNode402(node_id, "deploy/can/eds/virtual-cia402.eds")`).

    python3 tools/make_eds.py
"""
import os

U8, U16, U32, I8, I16, I32 = 0x5, 0x6, 0x7, 0x2, 0x3, 0x4


def var(name, dtype, access, default, pdo=False):
    return {"ParameterName": name, "ObjectType": "0x7", "DataType": f"0x{dtype:04X}", "AccessType": access,
            "DefaultValue": default, "PDOMapping": "1" if pdo else "0"}


def pdo_comm(name, tpdo, base):
    subs = [var("Highest sub-index supported", U8, "ro", "5" if tpdo else "2"),
            var("COB-ID used by PDO", U32, "rw", f"$NODEID+0x{base:X}"),
            var("Transmission type", U8, "rw", "0xFF")]
    if tpdo:
        subs.append(var("Inhibit time", U16, "rw", "0"))
        subs.append(None)  # sub-index 4 is reserved
        subs.append(var("Event timer", U16, "rw", "0"))
    return name, subs


def pdo_map(name, entries):
    subs = [var("Number of mapped objects", U8, "rw", str(len(entries)))]
    for i in range(8):
        subs.append(var(f"Mapped object {i + 1}", U32, "rw", entries[i] if i < len(entries) else "0"))
    return name, subs


def objects(channels):
    two = channels == 2
    o = {
        0x1000: var("Device type", U32, "ro", "0x00020192"),
        0x1001: var("Error register", U8, "ro", "0", pdo=True),
        0x1017: var("Producer heartbeat time", U16, "rw", "100"),
        0x1018: ("Identity object", [var("Highest sub-index supported", U8, "ro", "4"),
                                     var("Vendor-ID", U32, "ro", "0"), var("Product code", U32, "ro", "0"),
                                     var("Revision number", U32, "ro", "0"), var("Serial number", U32, "ro", "0")]),
        0x1400: pdo_comm("RPDO 1 communication parameter", False, 0x200),
        0x1401: pdo_comm("RPDO 2 communication parameter", False, 0x300),
        0x1800: pdo_comm("TPDO 1 communication parameter", True, 0x180),
        0x1801: pdo_comm("TPDO 2 communication parameter", True, 0x280),
        0x1802: pdo_comm("TPDO 3 communication parameter", True, 0x380),
        0x6040: var("Controlword", U16, "rw", "0", pdo=True),
        0x6041: var("Statusword", U16, "ro", "0", pdo=True),
        0x605A: var("Quick stop option code", I16, "rw", "2"),
        0x6060: var("Modes of operation", I8, "rw", "0", pdo=True),
        0x6061: var("Modes of operation display", I8, "ro", "0", pdo=True),
        0x6502: var("Supported drive modes", U32, "ro", "0x00000104"),
        0x2FFF: var("Emulation fault trigger", U8, "rw", "0"),
    }
    if two:
        def motors(name, access, extra=None):
            subs = [var("Highest sub-index supported", U8, "ro", "3" if extra else "2"),
                    var(f"{name} left", I32, access, "0", pdo=True),
                    var(f"{name} right", I32, access, "0", pdo=True)]
            if extra:
                subs.append(var(extra, U32, access, "0", pdo=True))
            return name, subs
        o[0x6064] = motors("Position actual value", "ro")
        o[0x606C] = motors("Velocity actual value", "ro")
        o[0x60FF] = motors("Target velocity", "rw", "Target velocity both")
        o[0x200F] = var("Synchronous update", U16, "rw", "0")
        rpdo = ["0x60400010", "0x60FF0320"]
        tpdos = [["0x606C0120", "0x606C0220"], ["0x60640120", "0x60640220"], ["0x60410010"]]
    else:
        o[0x6064] = var("Position actual value", I32, "ro", "0", pdo=True)
        o[0x606C] = var("Velocity actual value", I32, "ro", "0", pdo=True)
        o[0x60FF] = var("Target velocity", I32, "rw", "0", pdo=True)
        rpdo = ["0x60400010", "0x60FF0020"]
        tpdos = [["0x60410010", "0x606C0020"], ["0x60640020"], []]
    o[0x1600] = pdo_map("RPDO 1 mapping parameter", rpdo)
    o[0x1601] = pdo_map("RPDO 2 mapping parameter", [])
    for i, t in enumerate(tpdos):
        o[0x1A00 + i] = pdo_map(f"TPDO {i + 1} mapping parameter", t)
    return o


def eds(file_name, product, channels):
    o = objects(channels)
    lines = ["[FileInfo]", f"FileName={file_name}", "FileVersion=1", "FileRevision=0", "EDSVersion=4.0",
             f"Description=The rig's emulated {product} (virtual-drive)", "CreationTime=12:00PM",
             "CreationDate=12-17-2026", "CreatedBy=wheel-robot HIL rig", "", "[DeviceInfo]",
             "VendorName=wheel-robot HIL rig", "VendorNumber=0", f"ProductName={product}", "ProductNumber=0",
             "RevisionNumber=0", "OrderCode=", "BaudRate_10=0", "BaudRate_20=0", "BaudRate_50=0",
             "BaudRate_125=1", "BaudRate_250=1", "BaudRate_500=1", "BaudRate_800=0", "BaudRate_1000=1",
             "SimpleBootUpMaster=0", "SimpleBootUpSlave=1", "Granularity=8", "DynamicChannelsSupported=0",
             "GroupMessaging=0", "NrOfRXPDO=2", "NrOfTXPDO=3", "LSS_Supported=0", "", "[DummyUsage]",
             "Dummy0001=0", "Dummy0002=0", "Dummy0003=0", "Dummy0004=0", "Dummy0005=0", "Dummy0006=0",
             "Dummy0007=0", "", "[Comments]", "Lines=1",
             "Line1=0x2FFF is the emulation's fault trigger: 1 faults every axis (EMCY 0xFF00), 0 clears the cause.",
             ""]
    mandatory = [i for i in (0x1000, 0x1001, 0x1018)]
    optional = [i for i in sorted(o) if 0x1000 <= i < 0x2000 and i not in mandatory] + \
        [i for i in sorted(o) if i >= 0x6000]
    manufacturer = [i for i in sorted(o) if 0x2000 <= i < 0x6000]
    for section, idx in (("MandatoryObjects", mandatory), ("OptionalObjects", optional),
                         ("ManufacturerObjects", manufacturer)):
        lines.append(f"[{section}]")
        lines.append(f"SupportedObjects={len(idx)}")
        lines += [f"{n + 1}=0x{i:04X}" for n, i in enumerate(idx)]
        lines.append("")
    for i in mandatory + optional + manufacturer:
        obj = o[i]
        if isinstance(obj, dict):
            lines.append(f"[{i:04X}]")
            lines += [f"{k}={v}" for k, v in obj.items()]
            lines.append("")
            continue
        name, subs = obj
        record = i in (0x1018,) or 0x1400 <= i < 0x1C00
        present = [(s, v) for s, v in enumerate(subs) if v is not None]
        lines += [f"[{i:04X}]", f"ParameterName={name}", f"ObjectType={'0x9' if record else '0x8'}",
                  f"SubNumber={len(present)}", ""]
        for s, v in present:
            lines.append(f"[{i:04X}sub{s:X}]")
            lines += [f"{k}={val}" for k, val in v.items()]
            lines.append("")
    return "\n".join(lines)


if __name__ == "__main__":
    here = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "deploy", "can", "eds")
    for name, product, ch in (("virtual-cia402.eds", "virtual-drive --drive cia402", 1),
                              ("virtual-zlac8015d.eds", "virtual-drive --drive zlac8015d", 2)):
        with open(os.path.join(here, name), "w", newline="\r\n") as f:
            f.write(eds(name, product, ch))
        print("wrote", name)
