"""rig_wire against the Rust side: the golden payloads of proto/tests/golden (built
by hand from the wire rules in proto/tests/wire.rs) and the layout tables of
proto/WIRE.md (generated from the Rust types).

    python3 -m unittest discover -s python
"""

import json
import math
import pathlib
import random
import re
import unittest

import rig_wire

REPO = pathlib.Path(__file__).resolve().parent.parent
GOLDEN = REPO / "proto" / "tests" / "golden"
WIRE_MD = REPO / "proto" / "WIRE.md"


def same(a, b):
    """Equal values, floats bit for bit (so -0.0 differs from 0.0)."""
    if isinstance(a, float) or isinstance(b, float):
        return isinstance(a, float) and isinstance(b, (float, int)) and (
            math.copysign(1, a) == math.copysign(1, b) and a == b or (math.isnan(a) and math.isnan(b))
        )
    if isinstance(a, dict):
        return isinstance(b, dict) and a.keys() == b.keys() and all(same(a[k], b[k]) for k in a)
    if isinstance(a, list):
        return isinstance(b, list) and len(a) == len(b) and all(same(x, y) for x, y in zip(a, b))
    return type(a) is type(b) and a == b


def goldens():
    files = sorted(GOLDEN.glob("*.json"))
    assert files, f"no golden payloads in {GOLDEN}"
    return [json.loads(f.read_text()) for f in files]


def generated_section():
    text = WIRE_MD.read_text()
    start = text.index("<!-- BEGIN GENERATED LAYOUT")
    return text[start:text.index("<!-- END GENERATED LAYOUT -->")]


def tables(section):
    """{heading: [row cells]} of the markdown tables under each ### heading."""
    out, heading = {}, None
    for line in section.splitlines():
        if line.startswith("### "):
            heading = line[4:].strip().strip("`")
            out[heading] = []
        elif line.startswith("|") and heading and not line.startswith("|---"):
            cells = [c.strip().strip("`") for c in line.strip("|").split("|")]
            out[heading].append(cells)
    return {h: rows[1:] for h, rows in out.items()}  # without the header row


class Golden(unittest.TestCase):
    def test_every_message_has_a_golden_payload(self):
        self.assertEqual(sorted(g["message"] for g in goldens()), sorted(rig_wire.MESSAGES))

    def test_golden_payloads_decode_to_their_values(self):
        for g in goldens():
            with self.subTest(g["message"]):
                got = rig_wire.decode(g["message"], bytes.fromhex(g["hex"]))
                self.assertTrue(same(got, g["value"]), f"{got} != {g['value']}")

    def test_values_encode_to_the_golden_bytes(self):
        for g in goldens():
            with self.subTest(g["message"]):
                self.assertEqual(rig_wire.encode(g["message"], g["value"]).hex(), g["hex"])


class LayoutOfWireMd(unittest.TestCase):
    def setUp(self):
        self.tables = tables(generated_section())

    def test_every_message_table_is_this_modules_layout(self):
        for m in rig_wire.MESSAGES:
            with self.subTest(m):
                rows = self.tables[m]
                self.assertEqual(rows[0][1:3], ["(version)", "u8"])
                self.assertEqual(rows[0][3], f"1 byte: {rig_wire.PROTOCOL_MAJOR}")
                self.assertEqual([(r[1], r[2]) for r in rows[1:]], rig_wire.flat_fields(m))

    def test_enum_indices(self):
        enums = {}
        for name, index, variant in self.tables["Enums"]:
            enums.setdefault(name, []).append((int(index), variant))
        self.assertEqual({n: [v for _, v in sorted(vs)] for n, vs in enums.items()}, rig_wire.ENUMS)

    def test_keys_and_encodings(self):
        rows = self.tables["Keys"]
        self.assertEqual(len(rows), len(rig_wire.TOPICS))
        self.assertEqual(sorted(r[0].split("/", 3)[3] for r in rows), sorted(rig_wire.TOPICS))
        for key, message, enc in rows:
            self.assertEqual(rig_wire.message_of_key(key.replace("<robot>", "wheelbot")), message)
            self.assertEqual(enc, rig_wire.encoding(message))
            self.assertEqual(rig_wire.message_of_encoding(enc), message)


class Malformed(unittest.TestCase):
    def test_every_truncation_and_a_trailing_byte_are_errors(self):
        for g in goldens():
            data = bytes.fromhex(g["hex"])
            for cut in range(len(data)):
                with self.assertRaises(rig_wire.WireError, msg=f"{g['message']} cut at {cut}"):
                    rig_wire.decode(g["message"], data[:cut])
            with self.assertRaisesRegex(rig_wire.WireError, "1 trailing bytes"):
                rig_wire.decode(g["message"], data + b"\0")

    def test_version_bool_enum_and_varint_errors(self):
        estop = bytes.fromhex(next(g["hex"] for g in goldens() if g["message"] == "EStop"))
        with self.assertRaisesRegex(rig_wire.WireError, "speaks protocol v1"):
            rig_wire.decode("EStop", b"\x01" + estop[1:])
        with self.assertRaisesRegex(rig_wire.WireError, "bool byte 2"):
            rig_wire.decode("EStop", estop[:-1] + b"\x02")
        control = bytes.fromhex(next(g["hex"] for g in goldens() if g["message"] == "SimControl"))
        with self.assertRaisesRegex(rig_wire.WireError, "RunCommand has no variant 2"):
            rig_wire.decode("SimControl", control[:-1] + b"\x02")
        # seq as an 11-byte varint
        with self.assertRaisesRegex(rig_wire.WireError, "longer than 10 bytes"):
            rig_wire.decode("EStop", bytes([rig_wire.PROTOCOL_MAJOR]) + b"\xff" * 10 + b"\x01")
        # instance (u32) = 2^32
        with self.assertRaisesRegex(rig_wire.WireError, "overflows u32"):
            rig_wire.decode("EStop", bytes([rig_wire.PROTOCOL_MAJOR]) + b"\x00\x00\x00\x00" + b"\x80\x80\x80\x80\x10" + b"\x01")

    def test_random_and_mutated_bytes_raise_only_wire_errors(self):
        rng = random.Random(7)
        payloads = [(g["message"], bytes.fromhex(g["hex"])) for g in goldens()]
        decoded = 0
        for _ in range(3000):
            junk = bytes([rig_wire.PROTOCOL_MAJOR]) + bytes(rng.randrange(256) for _ in range(rng.randrange(80)))
            message, golden = rng.choice(payloads)
            mutated = bytearray(golden)
            for _ in range(rng.randrange(1, 4)):
                mutated[rng.randrange(1, len(mutated))] = rng.randrange(256)
            for m, data in [(message, bytes(mutated))] + [(m, junk) for m in rig_wire.MESSAGES]:
                try:
                    rig_wire.encode(m, rig_wire.decode(m, data))
                    decoded += 1
                except rig_wire.WireError:
                    pass
        self.assertGreater(decoded, 100, "few payloads decoded: the fuzz tested only the error path")

    def test_encode_refuses_values_of_the_wrong_shape(self):
        g = next(g for g in goldens() if g["message"] == "WheelCommand")
        bad = json.loads(json.dumps(g["value"]))
        del bad["wheels"]["left_rad_s"]
        with self.assertRaisesRegex(rig_wire.WireError, "missing fields"):
            rig_wire.encode("WheelCommand", bad)
        bad = json.loads(json.dumps(g["value"]))
        bad["header"]["seq"] = -1
        with self.assertRaisesRegex(rig_wire.WireError, "not a u64"):
            rig_wire.encode("WheelCommand", bad)


class Samples(unittest.TestCase):
    def test_decode_sample_picks_the_message_by_encoding_then_by_key(self):
        g = next(g for g in goldens() if g["message"] == "RobotState")
        data = bytes.fromhex(g["hex"])
        self.assertEqual(rig_wire.decode_sample(rig_wire.encoding("RobotState"), data)[0], "RobotState")
        self.assertEqual(rig_wire.decode_sample("zenoh/bytes", data, "rig/v3/r1/state")[0], "RobotState")
        with self.assertRaises(rig_wire.WireError):
            rig_wire.decode_sample("zenoh/bytes", data, "rig/v1/r1/state")


if __name__ == "__main__":
    unittest.main()
