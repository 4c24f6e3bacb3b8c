#!/usr/bin/env python3
"""Writes the seed inputs in fuzz/seeds/<target>/: one or a few valid inputs per format, so
that a short CI run starts from files that pass the magic, version and layout checks and
spends its time mutating real structure rather than discovering it.

The formats are those documented in protocol/src/{sensors,candump}.rs and
host/src/snake/{db,npz}.rs. Rerun after a format change: python3 fuzz/seeds/generate.py
"""
import math
import os
import struct
import zipfile
import zlib

HERE = os.path.dirname(os.path.abspath(__file__))


def put(target, name, data):
    d = os.path.join(HERE, target)
    os.makedirs(d, exist_ok=True)
    with open(os.path.join(d, name), "wb") as f:
        f.write(data.encode() if isinstance(data, str) else data)


# sensors: one 8-byte payload of each message.
h = round(16384 * math.sqrt(0.5))
put("sensors", "sync", struct.pack("<II", 123456, 7))
put("sensors", "imu_attitude", struct.pack("<4h", h, 0, h, 0))
put("sensors", "imu_rates", struct.pack("<3hH", 100, -2000, 30000, 9))
put("sensors", "mocap", struct.pack("<2i", -474756, 179350))

# candump: the three line shapes of `candump -L`, and a remote frame (rejected).
put("candump", "classic", "(1436509052.249713) vcan0 044#2A366C2BBA\n")
put("candump", "extended", "(1436509052.249713) vcan0 1F334455#11223344\n")
put("candump", "fd", "(0.000001) can0 700##1010203\n")
put("candump", "log",
    "(1.000000) can0 123#R\n(2.000000) can0 7FF#\n(3.000000) can1 123##0" + "AB" * 64 + "\n")

# snake_db: GSNKDB, W = 6 windows, OBS = 7, RECORD = 70 floats per tick; version 2 ends in
# the CRC-32 of the bytes before it, version 1 (still read) has no trailer.
W, OBS, RECORD = 6, 7, 70


def db(trials, version=1):
    out = db_body(trials, version)
    return out + struct.pack("<I", zlib.crc32(out)) if version == 2 else out


def db_body(trials, version):
    out = b"GSNKDB\0\0" + struct.pack("<5I", version, len(trials), W, OBS, RECORD)
    out += struct.pack("<f", math.pi / 160)
    for i, ticks in enumerate(trials):
        out += struct.pack("<IIQ", i, ticks, 1000 + i)
        out += struct.pack("<3f", 0.0, 0.1, 0.0)
        out += struct.pack("<36f", *([1.0] * 12 + [2.0] * 12 + [3.0] * 12))
        out += struct.pack(f"<{RECORD * ticks}f", *[k * 0.25 for k in range(RECORD * ticks)])
    return out


put("snake_db", "empty", db([]))
put("snake_db", "two_trials", db([1, 2]))
put("snake_db", "two_trials_v2", db([1, 2], version=2))


# npz: .npy format 1.0 members in a stored zip, as host/src/snake/npz.rs writes them.
def npy(descr, shape, data):
    sh = f"({shape[0]},)" if len(shape) == 1 else "(" + ", ".join(map(str, shape)) + ")"
    hdr = f"{{'descr': '{descr}', 'fortran_order': False, 'shape': {sh}, }}"
    while (10 + len(hdr) + 1) % 64:
        hdr += " "
    hdr += "\n"
    return b"\x93NUMPY\x01\x00" + struct.pack("<H", len(hdr)) + hdr.encode() + data


members = {
    "obs.npy": npy("<f4", [2, 3], struct.pack("<6f", 1, 2, 3, 4, 5, 6.5)),
    "trial.npy": npy("<i4", [3], struct.pack("<3i", 0, 1, -7)),
    "seed.npy": npy("<u8", [1], struct.pack("<Q", 2**64 - 1)),
}
path = os.path.join(HERE, "npz", "arrays")
os.makedirs(os.path.dirname(path), exist_ok=True)
with zipfile.ZipFile(path, "w", zipfile.ZIP_STORED) as z:
    for name, data in members.items():
        z.writestr(zipfile.ZipInfo(name, (1980, 1, 1, 0, 0, 0)), data)
# A bare member too: the target also feeds its input to the .npy parser.
put("npz", "member", members["obs.npy"])

# Regression inputs: each crashed its decoder when it was written (issue #21 item 16), so
# every run replays it before fuzzing.
# candump: seconds * 1e9 overflowed u64 (panic with overflow checks, a wrong time without).
put("candump", "regress-ts-overflow", "(99999999999.000000) can0 123#00\n")
# snake_db: a 32-byte header claiming 2^32 - 1 trials reserved ~800 GB up front; a trial
# claiming 2^32 - 1 ticks allocated ~1.2 TB for its records before reading any.
put("snake_db", "regress-trial-count",
    b"GSNKDB\0\0" + struct.pack("<5If", 1, 0xFFFFFFFF, W, OBS, RECORD, 0.0))
put("snake_db", "regress-tick-count",
    b"GSNKDB\0\0" + struct.pack("<5If", 1, 1, W, OBS, RECORD, 0.0)
    + struct.pack("<IIQ", 0, 0xFFFFFFFF, 0) + b"\0" * (4 * 39))


def npy_raw(header):
    """A format 1.0 member with this header text padded so the data is 64-byte aligned."""
    header += " " * (-(10 + len(header)) % 64)
    return b"\x93NUMPY\x01\x00" + struct.pack("<H", len(header)) + header.encode()


# npz: a shape field not starting with '(' sliced [1..0]; a shape whose element count
# times the element size overflowed usize.
put("npz", "regress-shape-paren", npy_raw("{'descr': '<f4', 'fortran_order': False, 'shape': )"))
put("npz", "regress-shape-overflow",
    npy_raw("{'descr': '<f4', 'fortran_order': False, 'shape': (4611686018427387904,), }"))


# node: event streams for the stateful harness (firmware/src/node/fuzzing.rs, Ev::parse):
# tag 0 Advance(u16 us), 3 Upload(k), 4 Send(n, deliver, drop, dup, rot, flip, bit),
# 7 Silence(b). A good upload over a clean channel, a snake one over a lossy channel, the
# modules silent, then back.
def node_events():
    b = bytearray()
    advance = lambda us: b.extend(b"\x00" + struct.pack("<H", us))
    upload = lambda k: b.extend(bytes([3, k]))
    send = lambda n, d, drop=0, dup=0: b.extend(bytes([4, n, d, drop, dup, 0, 0, 0]))
    silence = lambda on: b.extend(bytes([7, 1 if on else 0]))
    upload(0)
    for _ in range(60):
        send(40, 40)
        advance(5000)
    upload(2)
    for _ in range(40):
        send(40, 40, 1, 1)
        advance(5000)
    silence(True)
    for _ in range(10):
        advance(20000)
    silence(False)
    for _ in range(10):
        advance(20000)
    return bytes(b)


put("node", "upload-refuse-silence", node_events())
