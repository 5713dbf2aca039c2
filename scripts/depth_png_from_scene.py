#!/usr/bin/env python3
"""Renders a bench scene's cloud as the 16-bit depth PNG its camera would have written.

    depth_png_from_scene.py SCENE_DIR OUT.png [--scale 1e-4]

Each point of SCENE_DIR/scene.ply lands on its pixel through the camera block of
SCENE_DIR/gt.json (the nearest return wins), as counts of --scale metres. Prints the
intrinsics as fx,fy,cx,cy for `focusreg register --encoding depth-png --intrinsics`.
Dependency-free (zlib and struct only), for BENCHMARKS section 14.
"""
import argparse
import json
import struct
import zlib


def read_ply_xyz(path):
    with open(path, "rb") as f:
        header = b""
        while not header.endswith(b"end_header\n"):
            line = f.readline()
            if not line:
                raise ValueError(f"{path}: no end_header")
            header += line
        data = f.read()
    lines = header.decode("ascii").splitlines()
    n = int(next(l for l in lines if l.startswith("element vertex")).split()[2])
    props = [l.split() for l in lines if l.startswith("property")]
    names = [p[-1] for p in props]
    codes = {"float": "f", "float32": "f", "double": "d", "uchar": "B", "uint8": "B", "int": "i",
             "int32": "i", "uint": "I", "short": "h", "ushort": "H"}
    ix = [names.index(c) for c in "xyz"]
    if "binary_little_endian" in header.decode("ascii"):
        row = struct.Struct("<" + "".join(codes[p[1]] for p in props))
        return [tuple(row.unpack_from(data, i * row.size)[k] for k in ix) for i in range(n)]
    return [tuple(float(v.split()[k]) for k in ix) for v in data.decode().splitlines()[:n]]


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("scene")
    ap.add_argument("out")
    ap.add_argument("--scale", type=float, default=1e-4, help="metres per count")
    a = ap.parse_args()
    cam = json.load(open(f"{a.scene}/gt.json"))["camera"]
    k, w, h = cam["K"], cam["width"], cam["height"]
    fx, cx, fy, cy = k[0], k[2], k[4], k[5]
    img = [0] * (w * h)
    for x, y, z in read_ply_xyz(f"{a.scene}/scene.ply"):
        if z <= 0:
            continue
        u, v = round(fx * x / z + cx), round(fy * y / z + cy)
        if 0 <= u < w and 0 <= v < h:
            c, i = min(65535, round(z / a.scale)), v * w + u
            if img[i] == 0 or c < img[i]:
                img[i] = c
    raw = b"".join(b"\x00" + struct.pack(f">{w}H", *img[r * w:(r + 1) * w]) for r in range(h))

    def chunk(kind, body):
        return struct.pack(">I", len(body)) + kind + body + struct.pack(">I", zlib.crc32(kind + body))

    png = (b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", w, h, 16, 0, 0, 0, 0))
           + chunk(b"IDAT", zlib.compress(raw, 6)) + chunk(b"IEND", b""))
    with open(a.out, "wb") as f:
        f.write(png)
    print(f"{fx},{fy},{cx},{cy}")


if __name__ == "__main__":
    main()
