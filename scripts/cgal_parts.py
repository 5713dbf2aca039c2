#!/usr/bin/env python3
"""Real CAD-like meshes that no bench set uses, for the hard-case sets (issue 18).

Downloads CGAL's demo data from Debian (libcgal-demo 5.5.1, the package the bench generator took
fandisk and joint from), converts the chosen OFF meshes to OBJ in metres (largest extent scaled
to the size below, centred on the bounding-box centre) and writes them to OUT. Standard library
only; needs `apt-get download` and `dpkg-deb` (Debian).

    scripts/cgal_parts.py OUT          # writes OUT/<name>.obj for every part below
"""
import os
import subprocess
import sys
import tarfile
import tempfile

# name -> (OFF file in data/meshes, largest extent in metres). fandisk and joint are dev parts.
PARTS = {
    "pinion": ("pinion_small.off", 0.05),
    "rotor": ("rotor.off", 0.06),
    "anchor": ("anchor.off", 0.08),
    "coupling": ("couplingdown.off", 0.06),
    "dragknob": ("dragknob.off", 0.05),
    "spool": ("spool.off", 0.05),
    "cgal_part": ("part.off", 0.07),
    "mech_holes": ("mech-holes-shark.off", 0.08),
    "handle": ("handle.off", 0.08),
}


def read_off(text):
    """Vertices and triangles of an OFF file (one vertex or face per line; polygons
    fan-triangulated; colours after a face's indices ignored)."""
    lines = [l.split("#", 1)[0].split() for l in text.splitlines()]
    lines = [l for l in lines if l]
    if not lines or not lines[0][0].endswith("OFF"):
        raise ValueError("not an OFF file")
    head = lines[0][1:] if len(lines[0]) > 1 else lines[1]
    body = lines[1:] if len(lines[0]) > 1 else lines[2:]
    nv, nf = int(head[0]), int(head[1])
    verts = [tuple(float(t) for t in l[:3]) for l in body[:nv]]
    faces = []
    for l in body[nv:nv + nf]:
        k = int(l[0])
        idx = [int(t) for t in l[1:1 + k]]
        faces.extend((idx[0], idx[j], idx[j + 1]) for j in range(1, k - 1))
    return verts, faces


def write_obj(path, verts, faces, size):
    lo = [min(v[i] for v in verts) for i in range(3)]
    hi = [max(v[i] for v in verts) for i in range(3)]
    centre = [(a + b) / 2 for a, b in zip(lo, hi)]
    scale = size / max(b - a for a, b in zip(lo, hi))
    with open(path, "w") as f:
        f.write("# CGAL 5.5.1 demo data (Debian libcgal-demo 5.5.1-2), scaled to metres by focusreg\n")
        for v in verts:
            f.write("v %.7f %.7f %.7f\n" % tuple((v[i] - centre[i]) * scale for i in range(3)))
        for a, b, c in faces:
            f.write("f %d %d %d\n" % (a + 1, b + 1, c + 1))


def main():
    if len(sys.argv) != 2:
        sys.exit(__doc__)
    out = sys.argv[1]
    os.makedirs(out, exist_ok=True)
    if all(os.path.isfile(os.path.join(out, n + ".obj")) for n in PARTS):
        return
    with tempfile.TemporaryDirectory() as tmp:
        subprocess.run(["apt-get", "download", "libcgal-demo"], cwd=tmp, check=True,
                       stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        deb = next(f for f in os.listdir(tmp) if f.endswith(".deb"))
        subprocess.run(["dpkg-deb", "-x", deb, "x"], cwd=tmp, check=True)
        data = os.path.join(tmp, "x/usr/share/doc/libcgal-dev/data.tar.gz")
        with tarfile.open(data) as tar:
            for name, (off, size) in PARTS.items():
                member = tar.getmember("data/meshes/" + off)
                text = tar.extractfile(member).read().decode("latin-1")
                verts, faces = read_off(text)
                write_obj(os.path.join(out, name + ".obj"), verts, faces, size)
                print("cgal_parts: %s <- %s (%d vertices, %d triangles, %.0f mm)"
                      % (name, off, len(verts), len(faces), size * 1e3))


if __name__ == "__main__":
    main()
