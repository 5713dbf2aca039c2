#!/usr/bin/env python3
"""Writes the committed seed corpora of the fuzz targets (fuzz/corpus/<target>/): a few tiny
valid files of every format and encoding, and broken ones (truncated, lying counts, bad
headers, NaN). Deterministic; re-run after changing it and commit the result."""
import os
import shutil
import struct

HERE = os.path.dirname(os.path.abspath(__file__))
TRI = [(0, 0, 0), (1, 0, 0), (0, 1, 0), (0, 0, 1)]
FACES = [(0, 2, 1), (0, 1, 3), (0, 3, 2), (1, 2, 3)]


def ply_ascii():
    h = "ply\nformat ascii 1.0\nelement vertex 4\nproperty float x\nproperty float y\nproperty float z\n"
    h += "element face 4\nproperty list uchar int vertex_indices\nend_header\n"
    return (h + "".join(f"{x} {y} {z}\n" for x, y, z in TRI) + "".join(f"3 {a} {b} {c}\n" for a, b, c in FACES)).encode()


def ply_binary(endian):
    fmt = "binary_little_endian" if endian == "<" else "binary_big_endian"
    h = f"ply\nformat {fmt} 1.0\nelement vertex 4\nproperty float x\nproperty float y\nproperty float z\n"
    h += "property float nx\nproperty float ny\nproperty float nz\nend_header\n"
    body = b"".join(struct.pack(endian + "6f", x, y, z, 0, 0, 1) for x, y, z in TRI)
    return h.encode() + body


def stl_binary():
    out = b"\0" * 80 + struct.pack("<I", len(FACES))
    for f in FACES:
        out += struct.pack("<3f", 0, 0, 1) + b"".join(struct.pack("<3f", *TRI[i]) for i in f) + b"\0\0"
    return out


def stl_ascii():
    s = "solid t\n"
    for f in FACES:
        s += " facet normal 0 0 1\n  outer loop\n" + "".join("   vertex %g %g %g\n" % TRI[i] for i in f)
        s += "  endloop\n endfacet\n"
    return (s + "endsolid t\n").encode()


def obj():
    s = "# tetra\n" + "".join("v %g %g %g\n" % p for p in TRI) + "vn 0 0 1\n"
    s += "f 1//1 3//1 2//1\nf 1/1 2/1 4/1\nf 1 4 3\nf -3 -2 -1\n"
    return s.encode()


def pcd(data):
    h = "# .PCD v0.7\nVERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\nWIDTH 4\nHEIGHT 1\n"
    h += f"VIEWPOINT 0 0 0 1 0 0 0\nPOINTS 4\nDATA {data}\n"
    if data == "ascii":
        return (h + "".join("%g %g %g\n" % p for p in TRI)).encode()
    return h.encode() + b"".join(struct.pack("<3f", *p) for p in TRI)


def ply_wide(props):
    """A header of many properties (the probe's quadratic header) or many elements: the
    caps of cloud/text.rs refuse them with a typed error."""
    h = "ply\nformat binary_little_endian 1.0\nelement vertex 1\nproperty float x\nproperty float y\nproperty float z\n"
    h += "".join(f"property uchar p{i}\n" for i in range(props))
    return (h + "end_header\n").encode() + b"\0" * (12 + props)


def ply_many_elements(n):
    h = "ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float y\nproperty float z\n"
    h += "".join(f"element e{i} 0\n" for i in range(n))
    return (h + "end_header\n1 2 3\n").encode()


def pcd_wide(fields):
    names = " ".join(["x", "y", "z"] + [f"f{i}" for i in range(fields)])
    ones = " ".join(["1"] * (fields + 3))
    fours = " ".join(["4"] * (fields + 3))
    ts = " ".join(["F"] * (fields + 3))
    h = f"VERSION 0.7\nFIELDS {names}\nSIZE {fours}\nTYPE {ts}\nCOUNT {ones}\nWIDTH 1\nHEIGHT 1\nPOINTS 1\nDATA ascii\n"
    return (h + " ".join(["0"] * (fields + 3)) + "\n").encode()


HOSTILE = {
    "ply": [ply_wide(1000), ply_wide(1100), ply_many_elements(70)],
    "pcd": [pcd_wide(1000), pcd_wide(1100)],
}


def xyz():
    return "".join("%g %g %g 0 0 1\n" % p for p in TRI).encode() + b"0.5 0.5 0.5 0 0 1\n"


def xyz_f32(n=5):
    return b"".join(struct.pack("<3f", 0.1 * i, 0.2 * i, 1.0) for i in range(n))


VALID = {
    "ply": [ply_ascii(), ply_binary("<"), ply_binary(">")],
    "stl": [stl_binary(), stl_ascii()],
    "obj": [obj()],
    "pcd": [pcd("ascii"), pcd("binary")],
    "xyz": [xyz()],
}


def broken(b):
    """Truncated halves, a lying count, a NaN and garbage."""
    out = [b[: len(b) // 2], b[:-1]]
    out.append(b.replace(b"4", b"4000000000", 1))
    out.append(b.replace(b"1", b"nan", 1))
    return out


def write(target, files):
    d = os.path.join(HERE, "corpus", target)
    shutil.rmtree(d, ignore_errors=True)
    os.makedirs(d)
    for i, f in enumerate(files):
        with open(os.path.join(d, f"seed-{i:02d}"), "wb") as fh:
            fh.write(f)


def main():
    for fmt, valid in VALID.items():
        hostile = HOSTILE.get(fmt, [])
        write(f"read_{fmt}", valid + broken(valid[0]) + hostile + ([b""] if fmt == "xyz" else []))
    every = [v for vs in VALID.values() for v in vs]
    # read_any / model_upload: the first byte is the format hint (0 = none).
    hostile = [v for vs in HOSTILE.values() for v in vs]
    write("read_any", [bytes([i % 6]) + v for i, v in enumerate(every)] + [b"\0garbage\xff\xfe"]
          + [b"\0" + v for v in hostile])
    write("model_upload", [b"\0" + v for v in every] + [b"\x02" + stl_binary()[:90]])
    # scene_request: even first byte = packed float32 xyz, odd = a file.
    nan = xyz_f32()[:12] + struct.pack("<3f", float("nan"), 0, 0)
    write("scene_request", [b"\0" + xyz_f32(), b"\0" + xyz_f32()[:-1], b"\0" + nan, b"\0",
                            b"\1" + ply_binary("<"), b"\1" + pcd("binary"), b"\1" + xyz(), b"\1" + ply_ascii()[:60],
                            b"\1" + ply_wide(1100)])


if __name__ == "__main__":
    main()
