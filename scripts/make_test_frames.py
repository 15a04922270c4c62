#!/usr/bin/env python3
"""The tiny camera frame set of host-tools/tests/frames (drive --images' tests): four 96 x 64
RGB PNGs, a seeded pattern each (a floor, a wall band, two rectangles), written with the
standard library only so the same seed gives the same bytes anywhere.

    python3 scripts/make_test_frames.py host-tools/tests/frames
"""
import random
import struct
import sys
import zlib
from pathlib import Path

W, H, FRAMES, SEED = 96, 64, 4, 24


def png(width, height, rows):
    def chunk(kind, data):
        body = kind + data
        return struct.pack(">I", len(data)) + body + struct.pack(">I", zlib.crc32(body))

    raw = b"".join(b"\x00" + bytes(r) for r in rows)
    header = struct.pack(">IIBBBBB", width, height, 8, 2, 0, 0, 0)
    return (b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", header)
            + chunk(b"IDAT", zlib.compress(raw, 9)) + chunk(b"IEND", b""))


def frame(rng):
    wall = [rng.randrange(256) for _ in range(3)]
    floor = [rng.randrange(256) for _ in range(3)]
    horizon = rng.randrange(H // 3, 2 * H // 3)
    boxes = []
    for _ in range(2):
        x0, y0 = rng.randrange(W - 8), rng.randrange(H - 8)
        boxes.append((x0, y0, x0 + rng.randrange(4, 24), y0 + rng.randrange(4, 24),
                      [rng.randrange(256) for _ in range(3)]))
    rows = []
    for y in range(H):
        row = []
        for x in range(W):
            c = wall if y < horizon else [(v * (H - y + horizon)) // H % 256 for v in floor]
            for (x0, y0, x1, y1, colour) in boxes:
                if x0 <= x < x1 and y0 <= y < y1:
                    c = colour
            row.extend(c)
        rows.append(row)
    return png(W, H, rows)


def main():
    out = Path(sys.argv[1] if len(sys.argv) > 1 else "host-tools/tests/frames")
    out.mkdir(parents=True, exist_ok=True)
    rng = random.Random(SEED)
    for k in range(FRAMES):
        (out / f"frame_{k:02}.png").write_bytes(frame(rng))


if __name__ == "__main__":
    main()
